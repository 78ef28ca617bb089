#!/usr/bin/env python3
"""A Rerun recording of a run: a sink node on the SDK (graph/python) that writes one `.rrd` per
clip (`rerun-sdk`, read back by the Rerun viewer or `rerun rrd print`).

Inputs: `world` (the camera per frame), `q` (the per-channel quality) and one motion stream per
other input (each method's 3D joints). Per clip, on the `frame` timeline:

- `world/camera`: the camera pose (camera-to-world) and, with `--intrinsics-dir`, its pinhole;
- `world/camera/video`: the video's frames, read from the video file itself (`--video`: the file or
  the directory of videos the estimator read; a clip's video is `<clip>.<ext>` there) as a video
  asset with a frame reference per frame, so no pixels travel through the graph;
- `world/camera/video/landmarks/{left,right}`: the estimator's 2D landmarks, from the
  `2d/<clip>.json` files of `video_hands.py --landmarks-out` (`--intrinsics-dir`, which also gives
  the pinhole);
- `world/<method>/{left,right}`: both hands' 16 joints and bones in the world;
- `quality/{left_wrist,left_fingers,right_wrist,right_fingers}`: q̂ per frame.

Usage (graph/video.yaml): rerun_sink.py --out DIR [--video PATH] [--intrinsics-dir DIR]
"""

import argparse
import json
import pathlib

import numpy as np
import rerun as rr

from stablehand_node import Node

CHANNELS = ("left_wrist", "left_fingers", "right_wrist", "right_fingers")
# The 16 MANO joints (wrist, then index, middle, pinky, ring, thumb, three each): parent of each.
PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi")


def rotation(g):
    """Camera-to-world rotation from g = [R columns 0–1, centre] (Gram–Schmidt, then the cross)."""
    a, b = np.array(g[0:3]), np.array(g[3:6])
    a = a / np.linalg.norm(a)
    b = b - a * a.dot(b)
    b = b / np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], 1)


def column(batches, name):
    return [v for b in batches for v in b.column(name).to_pylist()]


def video_of(clip, video):
    if not video:
        return None
    p = pathlib.Path(video)
    if p.is_file():
        return p if p.stem == clip else None
    return next((p / f"{clip}{s}" for s in VIDEO_SUFFIXES if (p / f"{clip}{s}").is_file()), None)


def record(clip, streams, args, node):
    path = pathlib.Path(args.out) / f"{clip}.rrd"
    rec = rr.RecordingStream("stablehand", recording_id=clip)
    rec.save(str(path))
    world, quality = streams.pop("world"), streams.pop("q", [])
    frames = column(world, "frame")
    planar = None
    if args.intrinsics_dir and (pathlib.Path(args.intrinsics_dir) / "2d" / f"{clip}.json").is_file():
        planar = json.loads((pathlib.Path(args.intrinsics_dir) / "2d" / f"{clip}.json").read_text())
        k = planar["intrinsics"]
        rec.log("world/camera", rr.Pinhole(focal_length=[k["fx"], k["fy"]], principal_point=[k["cx"], k["cy"]],
                                           width=2 * k["cx"], height=2 * k["cy"]), static=True)
    video = video_of(clip, args.video)
    stamps = None
    if video is not None:
        asset = rr.AssetVideo(path=str(video))
        rec.log("world/camera/video", asset, static=True)
        stamps = asset.read_frame_timestamps_nanos()
    for t, g in zip(frames, column(world, "camera_pose")):
        rec.set_time("frame", sequence=t)
        rec.log("world/camera", rr.Transform3D(translation=g[6:9], mat3x3=rotation(g)))
        if stamps is not None and t < len(stamps):
            rec.log("world/camera/video", rr.VideoFrameReference(nanoseconds=int(stamps[t])))
        if planar is not None and t < len(planar["frames"]):
            for h in planar["frames"][t]["hands"]:
                rec.log(f"world/camera/video/landmarks/{h['handedness']}", rr.Points2D(h["points"], radii=2.0))
    for t, q in zip(column(quality, "frame"), column(quality, "quality")):
        rec.set_time("frame", sequence=t)
        for name, v in zip(CHANNELS, q):
            rec.log(f"quality/{name}", rr.Scalars(v))
    for method, batches in streams.items():
        for t, joints in zip(column(batches, "frame"), column(batches, "joints")):
            rec.set_time("frame", sequence=t)
            j = np.array(joints).reshape(2, 16, 3)
            for side, hand in zip(("left", "right"), j):
                bones = [[hand[p], hand[i]] for i, p in enumerate(PARENTS) if p >= 0]
                rec.log(f"world/{method}/{side}", rr.Points3D(hand, radii=0.004))
                rec.log(f"world/{method}/{side}/bones", rr.LineStrips3D(bones, radii=0.002))
    rec.flush()
    node.log(f"{clip}: wrote {path} ({len(frames)} frame(s){'' if video is None else ', video ' + video.name})")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="directory for one <clip>.rrd per clip")
    p.add_argument("--video", help="the video file, or directory of videos, the estimator read")
    p.add_argument("--intrinsics-dir", help="video_hands.py's --landmarks-out directory (2D landmarks, pinhole)")
    args = p.parse_args()
    pathlib.Path(args.out).mkdir(parents=True, exist_ok=True)
    with Node() as node:
        names = [w["name"] for w in node.wiring["inputs"]]
        streams = {n: iter(node.clips(n)) for n in names}
        # Inputs deliver clips in the same order (the graph's sources send them in order).
        for clip, world in streams["world"]:
            got = {"world": world}
            for n in names:
                if n != "world":
                    other, got[n] = next(streams[n], (None, []))
                    if other != clip:
                        raise RuntimeError(f"input '{n}' sent clip {other!r} where '{clip}' was due")
            record(clip, got, args, node)
        for n in names:  # the ends of the other streams
            if n != "world":
                for _ in streams[n]:
                    pass


if __name__ == "__main__":
    main()
