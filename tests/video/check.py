#!/usr/bin/env python3
"""Checks of graph/video.yaml's output on real video, independent of the node under test: MediaPipe
Hands run here on its own (the same model and settings) gives the frames where it finds a hand;
the graph must find a hand on at least 90 % of them, write a row for every frame of every clip,
lift each hand so that its 3D keypoints reproject onto MediaPipe's 2D points (median within 8 px),
and place the wrists at a plausible distance from the camera; and each clip's Rerun recording must
load (`rerun rrd verify`) and hold the video, the 2D landmarks, both hands of every method, the
camera and the four quality channels (`rerun rrd print`).

    check.py OUT_DIR VIDEO...  → one JSON line per video; exit 1 naming every failed check"""

import json, pathlib, subprocess, sys

import cv2
import mediapipe as mp
import numpy as np
import pyarrow.parquet as pq


def alone(path):
    """Frames on which MediaPipe alone finds at least one hand."""
    found, video = [], cv2.VideoCapture(str(path))
    with mp.solutions.hands.Hands(max_num_hands=2, model_complexity=1) as hands:
        while True:
            ok, bgr = video.read()
            if not ok:
                return found
            r = hands.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            found.append(bool(r.multi_hand_landmarks))


RERUN = pathlib.Path(sys.executable).parent / "rerun"
ENTITIES = ["/world/camera", "/world/camera/video", "/world/camera/video/landmarks/left",
            "/world/camera/video/landmarks/right", "/quality/left_wrist", "/quality/left_fingers",
            "/quality/right_wrist", "/quality/right_fingers"] + [
    f"/world/{m}/{s}" for m in ("stablehand", "no_learning") for s in ("left", "right", "left/bones", "right/bones")]


def recording(path):
    """Whether the .rrd loads, and the entity paths it holds."""
    ok = subprocess.run([RERUN, "rrd", "verify", path], capture_output=True).returncode == 0
    text = subprocess.run([RERUN, "rrd", "print", path], capture_output=True, text=True).stdout
    return ok, {e for e in ENTITIES if f" - {e} - " in text}


def main(out, videos):
    failed = []
    for path in map(pathlib.Path, videos):
        clip = path.stem
        mine = alone(path)
        rows = pq.read_table(out / "dataset" / "no_learning" / f"{clip}.parquet").to_pylist()
        seen = {}
        for r in rows:
            seen.setdefault(r["frame"], []).append(r["detected"])
        frames = len(mine)
        graph_found = [any(seen.get(t, [])) for t in range(frames)]
        both = sum(mine)
        kept = sum(g for g, m in zip(graph_found, mine) if m)
        lm = json.loads((out / "landmarks" / f"{clip}.json").read_text())
        planar = json.loads((out / "landmarks" / "2d" / f"{clip}.json").read_text())
        k = planar["intrinsics"]
        reproj, depth = [], []
        for f3, f2 in zip(lm["frames"], planar["frames"]):
            for h3, h2 in zip(f3["hands"], f2["hands"]):
                p = np.array(h3["keypoints"])
                uv = np.stack([k["fx"] * p[:, 0] / p[:, 2] + k["cx"], k["fy"] * p[:, 1] / p[:, 2] + k["cy"]], 1)
                reproj.append(float(np.sqrt(((uv - np.array(h2["points"])) ** 2).sum(1).mean())))
                depth.append(float(np.linalg.norm(p[0])))
        report = {
            "clip": clip, "frames": frames, "rows_per_method": len(rows), "mediapipe_frames": both,
            "graph_frames_of_those": kept, "reprojection_px_median": float(np.median(reproj)),
            "reprojection_px_p95": float(np.percentile(reproj, 95)), "wrist_distance_m_median": float(np.median(depth)),
        }
        loads, held = recording(out / "rerun" / f"{clip}.rrd")
        report["rerun_entities"] = len(held)
        print(json.dumps(report), flush=True)
        checks = [
            (len(seen) == frames and len(rows) == 2 * frames, "a row for every frame and hand"),
            (kept >= 0.9 * both, "a hand on ≥ 90 % of the frames MediaPipe alone finds one"),
            (report["reprojection_px_median"] < 8.0 and report["reprojection_px_p95"] < 30.0,
             "3D reprojects within 8 px (median) and 30 px (p95)"),
            (0.15 < report["wrist_distance_m_median"] < 1.2, "wrists 0.15–1.2 m from the camera"),
            (loads, "the Rerun recording loads"),
            (held == set(ENTITIES), f"the recording lacks {sorted(set(ENTITIES) - held)}"),
        ]
        failed += [f"{clip}: {what}" for ok, what in checks if not ok]
    if failed:
        sys.exit("failed: " + "; ".join(failed))


if __name__ == "__main__":
    main(pathlib.Path(sys.argv[1]), sys.argv[2:])
