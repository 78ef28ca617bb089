#!/usr/bin/env python3
"""An upstream hand estimator as a graph node in Python, on the node SDK (graph/python). It
publishes the `landmarks` stream: per frame, per hand, 21 camera-frame 3D keypoints with a score.
Here the keypoints come from landmarks files in the common JSON layout (data/src/landmarks.rs), as
MediaPipe Hands and similar estimators write them; put your estimator's per-frame call in their
place. The built-in `fit` node fits the open skeleton to them; the rest of the graph is unchanged."""

import json, pathlib, sys
from stablehand_node import Node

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
        node.send("landmarks", rows)
        node.end_clip("landmarks", clip)
        node.log(f"{clip}: {len(rows)} frame(s) of landmarks")
