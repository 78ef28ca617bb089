"""Write a StableHand release-format clip (clips_gt + wilor + VGGT-Omega camera NPZ, keys as in
shared/specs/datasets.md §3) from random but valid values, and the values a reader must recover,
computed independently with scipy/numpy: world wrist, rotation columns, θ, camera features,
detection, and the estimated camera of §3.5 (rebase, invert, 90° roll, anchor at GT frame 0).

usage: make_release_clip.py OUT_DIR CLIP_ID T SEED [SCENE_WIDTH VISUAL_WIDTH]
(defaults 7 and 5; a depth-signal cache [T+2,2,3] is written too)
"""

import json
import os
import sys

import numpy as np
from scipy.spatial.transform import Rotation


def main():
    out, clip, t, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    scene_w, visual_w = (int(sys.argv[5]), int(sys.argv[6])) if len(sys.argv) > 6 else (7, 5)
    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(out, "clips_gt"), exist_ok=True)
    os.makedirs(os.path.join(out, "wilor"), exist_ok=True)
    gt, expect = {}, {"frames": t}
    for side in ["left", "right"]:
        r = Rotation.random(t, random_state=rng.integers(1 << 31)).as_matrix()
        rot6 = r[:, :2, :].reshape(t, 6)  # first two ROWS
        valid = rng.random(t) > 0.2
        absent = rng.random(t) < 0.1
        rot6[absent] = 0.0
        gt[f"{side}_rot_6d"] = rot6
        gt[f"{side}_aa"] = rng.normal(0, 0.3, (t, 45))
        gt[f"{side}_trans"] = rng.normal(0, 0.3, (t, 3))
        gt[f"{side}_betas"] = rng.normal(0, 1, 10)
        gt[f"{side}_valid"] = valid.astype(np.int64)
        expect[side] = {
            "rot_columns": [r[f][:, :2].T.reshape(6).tolist() for f in range(t)],  # [col0, col1]
            "wrist": gt[f"{side}_trans"].tolist(),
            "theta": gt[f"{side}_aa"].tolist(),
            "valid": (valid & ~absent).tolist(),
        }
    rc = Rotation.random(t, random_state=rng.integers(1 << 31)).as_matrix()
    gt["cam_rot_6d"] = rc[:, :2, :].reshape(t, 6)
    gt["cam_trans"] = rng.normal(0, 1, (t, 3))
    gt["image_intrinsics"] = np.array([600.0, 600.0, 320.0, 240.0])
    expect["camera"] = [rc[f][:, :2].T.reshape(6).tolist() + gt["cam_trans"][f].tolist() for f in range(t)]
    expect["betas"] = np.concatenate([gt["left_betas"], gt["right_betas"]]).tolist()
    np.savez(os.path.join(out, "clips_gt", f"{clip}.npz"), **gt)

    wilor = {}
    for side, s in [("left", "L"), ("right", "R")]:
        q = rng.normal(0, 1, (t, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        present = (rng.random(t) > 0.3).astype(np.float32)
        wilor[f"{s}_present"] = present
        wilor[f"{s}_t"] = rng.normal(0, 0.2, (t, 3)).astype(np.float32)
        wilor[f"{s}_q"] = q.astype(np.float32)
        wilor[f"{s}_poses"] = rng.normal(0, 0.3, (t, 15, 3)).astype(np.float32)
        wilor[f"{s}_conf"] = rng.random(t).astype(np.float32)
        rcam = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy is scalar-last
        expect[side]["obs_rot_columns"] = [rcam[f][:, :2].T.reshape(6).tolist() for f in range(t)]
        expect[side]["obs_t"] = wilor[f"{s}_t"].astype(np.float64).tolist()
        expect[side]["detected"] = (present > 0.5).tolist()
        # The release zeroes the confidence where the hand is not detected.
        expect[side]["conf"] = np.where(present > 0.5, wilor[f"{s}_conf"], 0.0).astype(np.float64).tolist()
    np.savez(os.path.join(out, "wilor", f"{clip}.npz"), **wilor)

    # VGGT-Omega world-to-camera extrinsics [T,3,4], frame 0 not the identity.
    os.makedirs(os.path.join(out, "camera"), exist_ok=True)
    w2c = np.tile(np.eye(4), (t, 1, 1))
    w2c[:, :3, :3] = Rotation.random(t, random_state=rng.integers(1 << 31)).as_matrix()
    w2c[:, :3, 3] = rng.normal(0, 1, (t, 3))
    np.savez(os.path.join(out, "camera", f"{clip}.npz"), camera_extrinsics=w2c[:, :3, :])
    c2w = np.linalg.inv(w2c @ np.linalg.inv(w2c[0]))
    roll = np.eye(4)
    roll[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    g0 = np.eye(4)
    g0[:3, :3], g0[:3, 3] = rc[0], gt["cam_trans"][0]
    est = g0 @ roll.T @ c2w @ roll
    expect["camera_est"] = [est[f][:3, :2].T.reshape(6).tolist() + est[f][:3, 3].tolist() for f in range(t)]

    # Learned features (datasets.md §3.2): a scene cache shorter than the clip (zero-padded by
    # the reader) and per-hand visual features, float32 as the release stores them.
    for d in ("scene", "visual", "depth_signal"):
        os.makedirs(os.path.join(out, d), exist_ok=True)
    scene = rng.normal(0, 1, (max(t - 3, 1), scene_w)).astype(np.float32)
    np.savez(os.path.join(out, "scene", f"{clip}.npz"), scene_pooled=scene)
    padded = np.zeros((t, scene_w), np.float32)
    padded[: len(scene)] = scene
    expect["scene"] = padded.astype(np.float64).tolist()
    vis = {f"{s}_visual": rng.normal(0, 1, (t, visual_w)).astype(np.float32) for s in "LR"}
    np.savez(os.path.join(out, "visual", f"{clip}.npz"), **vis)
    expect["visual"] = [[vis["L_visual"][f].astype(np.float64).tolist(), vis["R_visual"][f].astype(np.float64).tolist()] for f in range(t)]
    # The release's depth cues: [≥T, 2, 3] (hand 0 = left), longer than the clip.
    depth = rng.normal(0, 0.5, (t + 2, 2, 3)).astype(np.float32)
    np.savez(os.path.join(out, "depth_signal", f"{clip}.npz"), depth_signal=depth)
    expect["depth"] = depth[:t].astype(np.float64).tolist()
    print(json.dumps(expect))


if __name__ == "__main__":
    main()
