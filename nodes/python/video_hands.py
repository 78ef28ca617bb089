#!/usr/bin/env python3
"""Video → hand landmarks: a real upstream estimator as a graph node (SDK: graph/python).

Each video (a file, or every *.mp4 / *.mov / *.mkv / *.avi in a directory) is one clip. Every
frame goes through MediaPipe Hands (`mediapipe==0.10.21`, whose wheel carries the hand models and
runs offline); each hand found is lifted to the camera frame — MediaPipe's metric hand landmarks
placed by the translation that best reprojects them onto its 2D landmarks through the camera
intrinsics (linear least squares) — and published on the `landmarks` stream, every frame a row
(a hand not found is a gap). The built-in `fit` node fits the open skeleton to them.

Handedness: MediaPipe labels hands as if the image were mirrored (a selfie camera); egocentric
video is not, so its labels are swapped (`--mirrored` keeps them). Two hands given one label are
told apart by their place in the image (the left one is the left hand).

Intrinsics: `--intrinsics FILE` (JSON `{"fx", "fy", "cx", "cy"}` in pixels), or a pinhole of
`--fov-deg` horizontal field of view centred in the image (default 100°, stated in the log).
Camera track: `<video stem>.camera.json` beside a video (`{"camera": [[r00, r10, r20, r01, r11,
r21, cx, cy, cz], …], "intrinsics": {…}}`, camera-to-world per frame, the layout of data/README.md;
`stablehand aria camera-track` writes one from Project Aria MPS output); its intrinsics, scaled to
the video's width, are used unless `--intrinsics` is given. Without one the camera is the world,
which the log says. `--landmarks-out DIR` also writes each
clip's landmarks as a landmarks JSON file (`ingest --landmarks` reads it back) with MediaPipe's 2D
points beside it (`2d/<clip>.json`).

A video that cannot be opened or decoded, or has no frames, is reported and skipped; the others go
on. Usage (graph/video.yaml): video_hands.py VIDEO [--fov-deg D] [--intrinsics F] [--landmarks-out D]
"""

import argparse
import json
import math
import pathlib
import sys
import time

from stablehand_node import Node, RowError

IDENTITY = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]  # camera-to-world: the camera is the world
SUFFIXES = {".mp4", ".mov", ".mkv", ".avi"}
SIDES = ("left", "right")


def mediapipe_hands():
    """MediaPipe's legacy Hands solution, or a message saying which version is needed."""
    try:
        import mediapipe as mp
    except ImportError as e:
        sys.exit(f"video_hands: MediaPipe is not installed ({e}): pip install -r nodes/python/requirements-video.txt")
    if not hasattr(mp, "solutions") or not hasattr(mp.solutions, "hands"):
        sys.exit(
            f"video_hands: mediapipe {mp.__version__} has no bundled hand model (mp.solutions.hands); "
            "install mediapipe==0.10.21, whose wheel carries it (later ones fetch a model file at run time)"
        )
    return mp.solutions.hands


def videos(path):
    p = pathlib.Path(path)
    if p.is_dir():
        return sorted(q for q in p.iterdir() if q.suffix.lower() in SUFFIXES)
    return [p]


def intrinsics(args, width, height, track=None):
    """`--intrinsics`, else the camera file's (scaled to the video's size), else a pinhole of
    `--fov-deg`; and where they came from."""
    if args.intrinsics:
        k = json.loads(pathlib.Path(args.intrinsics).read_text())
        return (float(k["fx"]), float(k["fy"]), float(k["cx"]), float(k["cy"])), "from --intrinsics"
    if track and "intrinsics" in track:
        k = track["intrinsics"]
        s = width / float(k.get("width", width))
        return (s * k["fx"], s * k["fy"], s * k["cx"], s * k["cy"]), "from the camera file"
    f = (width / 2) / math.tan(math.radians(args.fov_deg) / 2)
    return (f, f, width / 2, height / 2), f"a {args.fov_deg:g}° horizontal field of view"


def lift(world, image, k, width, height):
    """Camera-frame keypoints (metres): the metric landmarks W_i plus the translation t that best
    reprojects them onto the 2D landmarks (u_i, v_i): first the linear least-squares t of
    fx (W_x + t_x) = (u − c_x)(W_z + t_z) (and likewise in y) over the 21 points, then a few
    Gauss–Newton steps on the reprojection error in pixels itself."""
    import numpy as np

    fx, fy, cx, cy = k
    w = np.array([[p.x, p.y, p.z] for p in world.landmark])
    uv = np.array([[p.x * width, p.y * height] for p in image.landmark])
    du, dv = uv[:, 0] - cx, uv[:, 1] - cy
    zeros = np.zeros(len(w))
    a = np.concatenate([np.stack([np.full(len(w), fx), zeros, -du], 1), np.stack([zeros, np.full(len(w), fy), -dv], 1)])
    b = np.concatenate([du * w[:, 2] - fx * w[:, 0], dv * w[:, 2] - fy * w[:, 1]])
    t, *_ = np.linalg.lstsq(a, b, rcond=None)
    for _ in range(5):
        p = w + t
        if (p[:, 2] <= 1e-3).any():
            break  # behind the camera: keep the linear solution
        z = p[:, 2]
        r = np.concatenate([fx * p[:, 0] / z + cx - uv[:, 0], fy * p[:, 1] / z + cy - uv[:, 1]])
        j = np.concatenate([np.stack([fx / z, zeros, -fx * p[:, 0] / z**2], 1), np.stack([zeros, fy / z, -fy * p[:, 1] / z**2], 1)])
        step, *_ = np.linalg.lstsq(j, -r, rcond=None)
        t = t + step
    return w + t, uv


def sides(result, mirrored):
    """(side, index) of each hand MediaPipe found, its labels made egocentric."""
    found = []
    for i, h in enumerate(result.multi_handedness or []):
        label = h.classification[0].label.lower()
        if not mirrored:
            label = "right" if label == "left" else "left"
        found.append([label, i, h.classification[0].score])
    if len(found) == 2 and found[0][0] == found[1][0]:
        # One label for both: the hand further left in the image is the left hand.
        xs = [result.multi_hand_landmarks[i].landmark[0].x for _, i, _ in found]
        left = 0 if xs[0] < xs[1] else 1
        found[left][0], found[1 - left][0] = "left", "right"
    return found


def clip_rows(path, hands_model, args, node):
    import cv2

    video = cv2.VideoCapture(str(path))
    if not video.isOpened():
        raise ValueError(f"{path}: cannot be opened as a video")
    fps = video.get(cv2.CAP_PROP_FPS) or 30.0
    cams, doc = None, None
    track = pathlib.Path(args.camera) if args.camera else path.with_suffix(".camera.json")
    if args.camera and not track.is_file():
        raise ValueError(f"--camera {track}: no such file")
    if track.exists():
        doc = json.loads(track.read_text())
        cams = doc["camera"]
    clip, rows, flat, planar, k = path.stem, [], [], [], None
    started = time.process_time()
    while True:
        ok, bgr = video.read()
        if not ok:
            break
        t = len(rows)
        height, width = bgr.shape[:2]
        if k is None:
            k, fov = intrinsics(args, width, height, doc)
        result = hands_model.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if cams is not None and t >= len(cams):
            raise ValueError(f"{track}: {len(cams)} camera(s) for a video of more frames")
        row = {"clip_id": clip, "frame": t, "timestamp_ns": round(t * 1e9 / fps),
               "camera_pose": cams[t] if cams is not None else IDENTITY}
        for side in SIDES:
            row[f"{side}_detected"], row[f"{side}_score"], row[f"{side}_keypoints"] = False, 0.0, [0.0] * 63
        hands, points = [], []
        for side, i, score in sides(result, args.mirrored):
            if row[f"{side}_detected"]:
                continue  # a third hand, or a second of one side: the first is kept
            kp, uv = lift(result.multi_hand_world_landmarks[i], result.multi_hand_landmarks[i], k, width, height)
            row[f"{side}_detected"], row[f"{side}_score"] = True, float(score)
            row[f"{side}_keypoints"] = [float(v) for v in kp.reshape(-1)]
            hands.append({"handedness": side, "score": float(score), "keypoints": kp.tolist()})
            points.append({"handedness": side, "points": uv.tolist()})
        rows.append(row)
        flat.append({"hands": hands})
        planar.append({"hands": points})
    video.release()
    if not rows:
        raise ValueError(f"{path}: no frame could be decoded (empty, truncated or not a video)")
    cpu = time.process_time() - started
    found = sum(r["left_detected"] or r["right_detected"] for r in rows)
    both = sum(r["left_detected"] and r["right_detected"] for r in rows)
    node.log(
        f"{clip}: {len(rows)} frame(s), a hand on {found}, both on {both}; intrinsics fx {k[0]:.1f} "
        f"({fov}); {'camera track ' + track.name if cams is not None else 'no camera track: the camera is the world'}; "
        f"{len(rows) / max(cpu, 1e-9):.1f} frames per CPU-second"
    )
    if args.landmarks_out:
        out = pathlib.Path(args.landmarks_out)
        out.mkdir(parents=True, exist_ok=True)
        doc = {"fps": fps, "intrinsics": {"fx": k[0], "fy": k[1], "cx": k[2], "cy": k[3], "width": width, "height": height},
               "frames": flat}
        if cams is not None:
            doc["camera"] = cams[: len(rows)]
        (out / f"{clip}.json").write_text(json.dumps(doc))
        (out / "2d").mkdir(exist_ok=True)
        (out / "2d" / f"{clip}.json").write_text(json.dumps({"intrinsics": dict(zip(("fx", "fy", "cx", "cy"), k)), "frames": planar}))
    return clip, rows


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("video", help="a video file, or a directory of them")
    p.add_argument("--fov-deg", type=float, default=100.0, help="horizontal field of view without --intrinsics")
    p.add_argument("--intrinsics", help='JSON {"fx", "fy", "cx", "cy"} in pixels')
    p.add_argument("--mirrored", action="store_true", help="the video is mirrored (a selfie camera)")
    p.add_argument("--camera", default="", help="the camera file of a single video (default: <video stem>.camera.json beside it)")
    p.add_argument("--complexity", type=int, default=1, choices=(0, 1), help="MediaPipe model complexity")
    p.add_argument("--landmarks-out", help="also write each clip's landmarks JSON (and 2D points) here")
    args = p.parse_args()
    paths = videos(args.video)
    if args.camera and len(paths) > 1:
        sys.exit(f"video_hands: --camera {args.camera} is one video's camera file; {args.video} holds {len(paths)} "
                 "videos (put each one's beside it as <video stem>.camera.json)")
    if not paths:
        sys.exit(f"video_hands: {args.video}: no video files ({', '.join(sorted(SUFFIXES))})")
    hands = mediapipe_hands()
    with Node() as node:
        for path in paths:
            model = hands.Hands(static_image_mode=False, max_num_hands=2, model_complexity=args.complexity,
                                min_detection_confidence=0.5, min_tracking_confidence=0.5)
            try:
                clip, rows = clip_rows(path, model, args, node)
                node.send("landmarks", rows)
            except (ValueError, OSError, RowError, KeyError) as e:
                node.skip(path.stem, e)  # reported; the other videos go on
                continue
            finally:
                model.close()
            node.end_clip("landmarks", clip)


if __name__ == "__main__":
    main()
