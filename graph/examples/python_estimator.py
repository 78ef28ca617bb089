#!/usr/bin/env python3
"""An upstream hand estimator as a Python graph node (SDK: graph/python). It publishes the
`landmarks` stream (per frame and hand: 21 camera-frame keypoints, a score), here read from
landmarks JSON files as MediaPipe Hands and similar estimators write them (data/src/landmarks.rs):
put your estimator's per-frame call there. The built-in `fit` node fits the open skeleton."""

import json, pathlib, sys
from stablehand_node import Node, RowError

IDENTITY = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]  # camera-to-world: the camera is the world

with Node() as node:
    for path in sorted(pathlib.Path(sys.argv[1]).glob("*.json")):
        take, clip = json.loads(path.read_text()), path.stem
        cameras, rows = take.get("camera") or [IDENTITY] * len(take["frames"]), []
        for t, frame in enumerate(take["frames"]):
            row = {"clip_id": clip, "frame": t, "timestamp_ns": round(t * 1e9 / take["fps"]),
                   "camera_pose": cameras[t]}
            for side in ("left", "right"):
                hand = next((h for h in frame["hands"] if h["handedness"].lower() == side), None)
                row[f"{side}_detected"] = hand is not None
                row[f"{side}_score"] = hand["score"] if hand else 0.0
                row[f"{side}_keypoints"] = [v for p in hand["keypoints"] for v in p] if hand else [0.0] * 63
            rows.append(row)
        try:
            node.send("landmarks", rows)
        except RowError as e:  # a bad take is reported and skipped; the others go on
            node.skip(clip, e)
            continue
        node.end_clip("landmarks", clip)
        node.log(f"{clip}: {len(rows)} frame(s) of landmarks")
