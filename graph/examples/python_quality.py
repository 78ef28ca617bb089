#!/usr/bin/env python3
"""An external node in Python on the stablehand node SDK (graph/python): it reads the
`world_observations` stream and publishes a `quality` stream — here a trivial estimator (q = the
detection flag, ê = 0), standing in for your own quality model or upstream hand estimator."""

from stablehand_node import Node

with Node() as node:
    frames = 0
    for clip, batches in node.clips("world"):
        for b in batches:
            left, right = b.column("left_detected").to_pylist(), b.column("right_detected").to_pylist()
            node.send("q", {
                "clip_id": b.column("clip_id").to_pylist(),
                "frame": b.column("frame").to_pylist(),
                "error_mm": [[0.0] * 4] * b.num_rows,
                "quality": [[float(l), float(l), float(r), float(r)] for l, r in zip(left, right)],
            })
            frames += b.num_rows
        node.end_clip("q", clip)
    node.log(f"published quality for {frames} frame(s)")
