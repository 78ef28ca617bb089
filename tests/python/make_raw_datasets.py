"""Write raw-dataset fixtures in the real formats (shared/specs/datasets.md §1.1, §2.2) from
random but valid values, and print the values a reader must recover, computed independently with
scipy (JSON on stdout):

- ARCTIC: raw_seqs/s05/box_grab_01.mano.npy and .egocam.dist.npy, written with np.save of
  pickled dicts exactly as ARCTIC ships them;
- HOT3D-Clips: clip-000123.tar with per-frame <f>.cameras.json / <f>.hands.json (some hands
  null, one without mano_pose), images as dummy bytes, and __hand_shapes.json__.

usage: make_raw_datasets.py OUT_DIR SEED [--nan]
"""

import io
import json
import os
import sys
import tarfile

import numpy as np
from scipy.spatial.transform import Rotation

SKIP = 10


def arctic(out, rng, nan):
    d = os.path.join(out, "arctic", "raw_seqs", "s05")
    os.makedirs(d, exist_ok=True)
    f = 40
    mano, expect = {}, {"frames": f - 2 * SKIP, "clip_id": "s05_box_grab_01"}
    for side in ["right", "left"]:
        rot = Rotation.random(f, random_state=rng.integers(1 << 31)).as_rotvec()
        hand = {
            "rot": rot.astype(np.float32),
            "pose": rng.normal(0, 0.2, (f, 45)).astype(np.float32),
            "trans": (rng.normal(0, 0.2, (f, 3)) + [0, 0, 0.5]).astype(np.float32),
            "shape": rng.normal(0, 1, 10).astype(np.float32),
            "fitting_err": rng.random(f).astype(np.float32),
        }
        mano[side] = hand
        keep = slice(SKIP, f - SKIP)
        m = Rotation.from_rotvec(hand["rot"][keep].astype(np.float64)).as_matrix()
        expect[side] = {
            "wrist": hand["trans"][keep].astype(np.float64).tolist(),
            "rot_cols": m[:, :, :2].transpose(0, 2, 1).reshape(-1, 6).tolist(),
            "theta": hand["pose"][keep].astype(np.float64).tolist(),
        }
        if nan and side == "right":
            hand["trans"][17, 1] = np.nan
    np.save(os.path.join(d, "box_grab_01.mano.npy"), mano, allow_pickle=True)
    r_cw = Rotation.random(f, random_state=rng.integers(1 << 31)).as_matrix()
    t_cw = rng.normal(0, 0.5, (f, 3, 1))
    k = np.array([[1500.0, 0, 1400.0], [0, 1510.0, 1000.0], [0, 0, 1]])
    egocam = {
        "R_k_cam_np": r_cw.astype(np.float32),
        "T_k_cam_np": t_cw.astype(np.float32),
        "intrinsics": k.astype(np.float32),
        "dist8": np.zeros(8, np.float32),
        "ego_markers.ref": np.zeros((4, 3), np.float32),
        "ego_markers.label": ["a", "b", "c", "d"],
        "R0": np.eye(3, dtype=np.float32),
        "T0": np.zeros((3, 1), np.float32),
    }
    np.save(os.path.join(d, "box_grab_01.egocam.dist.npy"), egocam, allow_pickle=True)
    keep = slice(SKIP, f - SKIP)
    r = egocam["R_k_cam_np"][keep].astype(np.float64)
    t = egocam["T_k_cam_np"][keep].astype(np.float64)
    r_wc = r.transpose(0, 2, 1)
    centre = -(r_wc @ t)[:, :, 0]
    expect["camera"] = np.concatenate(
        [r_wc[:, :, 0], r_wc[:, :, 1], centre], axis=1
    ).tolist()
    in_view = []
    for i in range(f - 2 * SKIP):
        row = []
        for side in ["left", "right"]:
            x = r[i] @ np.array(expect[side]["wrist"][i]) + t[i, :, 0]
            ok = x[2] > 0.01
            if ok:
                u, v = k[0, 0] * x[0] / x[2] + k[0, 2], k[1, 1] * x[1] / x[2] + k[1, 2]
                ok = 0 <= u < 2800 and 0 <= v < 2000
            row.append(bool(ok))
        in_view.append(row)
    expect["in_view"] = in_view
    return expect


def hot3d(out, rng):
    d = os.path.join(out, "hot3d")
    os.makedirs(d, exist_ok=True)
    t = 6
    expect = {"frames": t, "clip_id": "clip-000123", "frames_out": []}
    members = []
    for f in range(t):
        q = Rotation.random(random_state=rng.integers(1 << 31))
        x, y, z, w = q.as_quat()
        cam_t = rng.normal(0, 1, 3)
        cameras = {
            "214-1": {
                "calibration": {
                    "label": "camera-rgb",
                    "stream_id": "214-1",
                    "image_width": 1408,
                    "image_height": 1408,
                    "projection_model_type": "CameraModelType.FISHEYE624",
                    "projection_params": [608.9, 704.1, 703.2] + [0.01] * 12,
                    "T_device_from_camera": {
                        "translation_xyz": [0.0, 0.0, 0.0],
                        "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
                    },
                },
                "T_world_from_camera": {
                    "translation_xyz": cam_t.tolist(),
                    "quaternion_wxyz": [w, x, y, z],
                },
            },
            "1201-1": {"calibration": {"label": "camera-slam-left"}},
        }
        r_wc = q.as_matrix()
        frame = {
            "camera": r_wc[:, 0].tolist() + r_wc[:, 1].tolist() + cam_t.tolist(),
            "hands": {},
        }
        hands = {}
        for side in ["left", "right"]:
            kind = rng.choice(["ok", "ok", "null", "no_mano"]) if f > 0 else "ok"
            if kind == "null":
                hands[side] = None
                frame["hands"][side] = None
                continue
            vis = float(rng.random())
            hand = {
                "umetrack_pose": {"joint_angles": [0.0] * 20},
                "boxes_amodal": {"214-1": [10, 20, 30, 40]},
                "visibilities_modeled": {"214-1": vis},
            }
            if kind == "ok":
                aa = Rotation.random(random_state=rng.integers(1 << 31)).as_rotvec()
                tr = rng.normal(0, 0.3, 3)
                hand["mano_pose"] = {
                    "thetas": rng.normal(0, 1, 15).tolist(),
                    "wrist_xform": aa.tolist() + tr.tolist(),
                }
                m = Rotation.from_rotvec(aa).as_matrix()
                frame["hands"][side] = {
                    "wrist": tr.tolist(),
                    "rot_cols": m[:, 0].tolist() + m[:, 1].tolist(),
                    "visible": vis > 0.1,
                }
            else:
                frame["hands"][side] = {"no_mano": True, "visible": vis > 0.1}
            hands[side] = hand
        expect["frames_out"].append(frame)
        members.append((f"{f:06d}.cameras.json", json.dumps(cameras).encode()))
        members.append((f"{f:06d}.hands.json", json.dumps(hands).encode()))
        members.append((f"{f:06d}.image_214-1.jpg", b"\xff\xd8 not a real jpeg"))
    shapes = {"mano": rng.normal(0, 1, 10).tolist(), "umetrack": {"joint_rest": []}}
    members.append(("__hand_shapes.json__", json.dumps(shapes).encode()))
    with tarfile.open(os.path.join(d, "clip-000123.tar"), "w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return expect


def main():
    out, seed = sys.argv[1], int(sys.argv[2])
    nan = "--nan" in sys.argv[3:]
    rng = np.random.default_rng(seed)
    json.dump({"arctic": arctic(out, rng, nan), "hot3d": hot3d(out, rng)}, sys.stdout)


main()
