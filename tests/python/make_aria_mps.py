"""Write a Project Aria MPS recording folder in the real formats (Project Aria's documentation,
"MPS Output": hand tracking, trajectory, online calibration) from a known motion, and print what a
reader must recover, computed here independently with scipy (JSON on stdout).

The folder holds:
- hand_tracking/hand_tracking_results.csv: the 155-column layout (landmarks, wrist transforms,
  normals), 30 Hz; the left hand untracked (confidence -1, zeros) on frames 10-14, the right on
  frame 30, and no rows at all for frames 40-42 (a tracking dropout);
- hand_tracking/wrist_and_palm_poses.csv (27 columns), with --wrists-only instead of the above;
- slam/closed_loop_trajectory.csv: T_world_device at 1 kHz (28 columns, with the geo ones), a
  device that walks and turns;
- slam/online_calibration.jsonl: a record every 100 ms, the three cameras, ImageSizes; the RGB
  camera turned and offset from the device frame.

Expected: per frame (60, the dropout included), each hand's wrist in the world (or null), and the
RGB camera's centre and rotation in the world.

usage: make_aria_mps.py OUT_DIR [--wrists-only]
"""

import json
import os
import sys

import numpy as np
from scipy.spatial.transform import Rotation

FRAMES, PERIOD_US, T0_US = 60, 33_333, 5_000_000
DROPOUT = range(40, 43)

# A hand in its own frame (metres): wrist at the origin, fingers along +y, the palm's normal
# along +z for the right hand. Aria's landmark order: fingertips 0-4 (thumb..pinky), wrist 5,
# thumb intermediate 6 and distal 7, then proximal/intermediate/distal of index 8-10, middle
# 11-13, ring 14-16, pinky 17-19, palm centre 20.
def hand_shape(side):
    x = {"thumb": 0.035, "index": 0.022, "middle": 0.0, "ring": -0.02, "pinky": -0.038}
    if side == "left":
        x = {k: -v for k, v in x.items()}
    pts = np.zeros((21, 3))
    tips = [0, 1, 2, 3, 4]
    for i, f in enumerate(["thumb", "index", "middle", "ring", "pinky"]):
        base = 0.02 if f == "thumb" else 0.09
        pts[tips[i]] = [x[f] * (1.6 if f == "thumb" else 1.0), base + 0.07, 0.0]
    pts[6] = [x["thumb"] * 1.1, 0.03, 0.0]
    pts[7] = [x["thumb"] * 1.4, 0.06, 0.0]
    for k, f in enumerate(["index", "middle", "ring", "pinky"]):
        for j in range(3):
            pts[8 + 3 * k + j] = [x[f], 0.09 + 0.025 * j, 0.0]
    pts[20] = [0.0, 0.05, 0.0]
    return pts


def device_pose(t_us):
    """T_world_device: the device walks along x and turns about the world's z (up)."""
    s = (t_us - T0_US) / 1e6
    rot = Rotation.from_euler("zyx", [0.6 * s + 0.3, 0.1, -0.2])
    return rot, np.array([1.0 + 0.4 * s, -0.5 + 0.1 * np.sin(s), 1.5])


def hand_pose(side, s):
    """Hand frame → world: in front of the device, moving."""
    off = -0.15 if side == "left" else 0.15
    rot = Rotation.from_euler("xyz", [0.5 * np.sin(s), 0.3 * s, off])
    return rot, np.array([1.4 + 0.4 * s + 0.1 * np.cos(2 * s), -0.45 + off, 1.2 + 0.05 * s])


def main():
    out, wrists_only = sys.argv[1], "--wrists-only" in sys.argv
    os.makedirs(os.path.join(out, "hand_tracking"), exist_ok=True)
    os.makedirs(os.path.join(out, "slam"), exist_ok=True)

    rgb_q = np.array([0.94116, 0.33357, 0.03399, 0.04234])
    rgb_q /= np.linalg.norm(rgb_q)
    rgb_rot = Rotation.from_quat([rgb_q[1], rgb_q[2], rgb_q[3], rgb_q[0]])
    rgb_t = np.array([-0.00442, -0.01319, -0.00389])

    # The trajectory, 1 kHz, 100 ms either side of the hand frames.
    cols = ["graph_uid", "tracking_timestamp_us", "utc_timestamp_ns"]
    cols += [f"t{a}_world_device" for a in "xyz"] + [f"q{a}_world_device" for a in "xyzw"]
    cols += [f"device_linear_velocity_{a}_device" for a in "xyz"]
    cols += [f"angular_velocity_{a}_device" for a in "xyz"]
    cols += [f"gravity_{a}_world" for a in "xyz"] + ["quality_score", "geo_available"]
    cols += [f"t{a}_ecef_device" for a in "xyz"] + [f"q{a}_ecef_device" for a in "xyzw"]
    with open(os.path.join(out, "slam", "closed_loop_trajectory.csv"), "w") as f:
        f.write(",".join(cols) + "\n")
        end = T0_US + FRAMES * PERIOD_US + 100_000
        for t in range(T0_US - 100_000, end, 1000):
            rot, pos = device_pose(t)
            q = rot.as_quat()  # x, y, z, w
            row = ["a1b2c3", t, -1, *pos, *q, 0, 0, 0, 0, 0, 0, 0, 0, -9.81, 0.5, 0]
            row += [0, 0, 0, 0, 0, 0, 1]
            f.write(",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in row) + "\n")

    def camera(label, t, q, params):
        return {"Calibrated": True,
                "Projection": {"Params": params, "Description": "see FisheyeRadTanThinPrism.h",
                               "Name": "FisheyeRadTanThinPrism"},
                "T_Device_Camera": {"Translation": list(t), "UnitQuaternion": [q[0], list(q[1:])]},
                "SerialNumber": "0", "Label": label}

    dist = [0.4, -0.4, 0.04, 1.3, -1.7, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    with open(os.path.join(out, "slam", "online_calibration.jsonl"), "w") as f:
        for t in range(T0_US - 100_000, T0_US + FRAMES * PERIOD_US + 100_000, 100_000):
            line = {"utc_timestamp_ns": -1, "tracking_timestamp_us": t,
                    "ReadoutTimesSec": [[2, 0.005]], "ImuCalibrations": [],
                    "ImageSizes": [[640, 480], [640, 480], [1408, 1408]],
                    "CameraCalibrations": [
                        camera("camera-slam-left", [0, 0, 0], [1, 0, 0, 0], [242.1, 320.1, 241.9] + dist),
                        camera("camera-slam-right", [0.0, -0.1, -0.05], [0.9, 0.43, 0.0, 0.0], [242.0, 320.0, 240.0] + dist),
                        camera("camera-rgb", rgb_t, rgb_q, [609.1, 714.5, 705.4] + dist)]}
            f.write(json.dumps(line) + "\n")

    expect = {"frames": FRAMES, "fps": 1e6 / PERIOD_US, "wrists": [], "camera_centre": [],
              "camera_rotation": [], "detected": []}
    rows = []
    for k in range(FRAMES):
        t = T0_US + k * PERIOD_US
        s = k / 30.0
        dev_rot, dev_pos = device_pose(t)
        cam_rot = dev_rot * rgb_rot
        expect["camera_centre"].append(list(dev_pos + dev_rot.apply(rgb_t)))
        expect["camera_rotation"].append(cam_rot.as_matrix().tolist())
        wrists, seen, row = [], [], {"tracking_timestamp_us": t}
        for side in ["left", "right"]:
            missing = k in DROPOUT or (side == "left" and 10 <= k < 15) or (side == "right" and k == 30)
            rot, pos = hand_pose(side, s)
            world = rot.apply(hand_shape(side)) + pos
            device = dev_rot.inv().apply(world - dev_pos)
            wrists.append(None if missing else list(world[5]))
            seen.append(not missing)
            normal = dev_rot.inv().apply(rot.apply([0.0, 0.0, 1.0]))  # out of the palm, either hand
            row[side] = None if missing else (0.9 - 0.005 * k, device, normal)
        expect["wrists"].append(wrists)
        expect["detected"].append(seen)
        if k not in DROPOUT:
            rows.append(row)

    def fmt(vals):
        return ",".join(f"{v:.9g}" if isinstance(v, float) else str(v) for v in vals)

    if wrists_only:
        head = ["tracking_timestamp_us"]
        for side in ["left", "right"]:
            head += [f"{side}_tracking_confidence"]
            head += [f"t{a}_{side}_wrist_device" for a in "xyz"] + [f"t{a}_{side}_palm_device" for a in "xyz"]
        for side in ["left", "right"]:
            for part in ["palm", "wrist"]:
                head += [f"n{a}_{side}_{part}_device" for a in "xyz"]
        with open(os.path.join(out, "hand_tracking", "wrist_and_palm_poses.csv"), "w") as f:
            f.write(",".join(head) + "\n")
            for r in rows:
                vals, normals = [r["tracking_timestamp_us"]], []
                for side in ["left", "right"]:
                    h = r[side]
                    vals += [h[0], *h[1][5], *h[1][20]] if h else [-1.0] + [0.0] * 6
                    normals += [*h[2], *h[2]] if h else [0.0] * 6
                f.write(fmt(vals + normals) + "\n")
    else:
        head = ["tracking_timestamp_us"]
        for side in ["left", "right"]:
            head += [f"{side}_tracking_confidence"]
            for i in range(21):
                head += [f"t{a}_{side}_landmark_{i}_device" for a in "xyz"]
        for side in ["left", "right"]:
            head += [f"t{a}_{side}_device_wrist" for a in "xyz"] + [f"q{a}_{side}_device_wrist" for a in "xyzw"]
        for side in ["left", "right"]:
            for part in ["palm", "wrist"]:
                head += [f"n{a}_{side}_{part}_device" for a in "xyz"]
        assert len(head) == 155
        with open(os.path.join(out, "hand_tracking", "hand_tracking_results.csv"), "w") as f:
            f.write(",".join(head) + "\n")
            for r in rows:
                vals, poses, normals = [r["tracking_timestamp_us"]], [], []
                for side in ["left", "right"]:
                    h = r[side]
                    vals += [h[0], *h[1].reshape(-1)] if h else [-1.0] + [0.0] * 63
                    poses += [*h[1][5], 0.0, 0.0, 0.0, 1.0] if h else [0.0] * 6 + [1.0]
                    normals += [*h[2], *h[2]] if h else [0.0] * 6
                f.write(fmt(vals + poses + normals) + "\n")
    json.dump(expect, sys.stdout)


if __name__ == "__main__":
    main()
