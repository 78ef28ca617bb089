"""Where hands are and how they leave the view, and two output-stage what-ifs, from a run's MCAP
recording (the README's "Why the held-out synthetic clips cannot choose what is left").

usage: what_if.py RUN.mcap [RUN.mcap ...]

The recording must hold the topics `world/world` (ground truth, camera, detections) and
`sampler/motion` (the method); add to a copy of the graph file:
  record: { path: "OUT/run.mcap", topics: [world/world, sampler/motion] }

Per recording it prints:
- the wrist's distance to the camera on detected frames (p5, p50, p95), and its standard
  deviation within a hand-clip (median over hand-clips: what the depth prior can take);
- the hands unseen at a clip's start or end, and the head-relative wrist speed at the nearest
  detection (median);
- the change of the wrist error (mean over hand-clips of the mean per-frame error, mm) from
  `momentum`: before the first and after the last detection, the hand keeps the velocity it had
  relative to the head at that detection (over 6 frames), decaying over 5 frames;
- and from `hermite`: gaps of at least 6 frames bridged by a cubic Hermite curve whose edge
  velocities (over 6 frames, at half weight) replace the straight line.
Both what-ifs act on the method's output, relative to the camera centre, on the wrist only.

If the recording also holds `quality/q` (and `ingest/obs`), it prints how well the quality
network's predicted wrist error ê_W (and the estimator's confidence) tell the true one on detected
frames: e_W = ‖ȳ_p − p‖ + 85 mm · geodesic angle, as the quality signal defines it.
"""

import sys

import numpy as np
import pyarrow as pa
from mcap.reader import make_reader

from build import rot_from_state  # the dev-set builder beside this script

K, TAU, MIN_GAP, HALF = 6, 5.0, 6, 0.5


def read(path):
    """{topic: {column: list}} of the Arrow tables of a recording."""
    parts = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema is None or schema.encoding == "jsonschema":
                continue  # Foxglove pose channels
            table = pa.ipc.open_stream(schema.data + message.data).read_all()
            parts.setdefault(channel.topic, []).append(table)
    return {t: pa.concat_tables(v).to_pydict() for t, v in parts.items()}


def hand_clips(rec):
    """Per (clip, hand), frame-ordered arrays: truth, method and camera centre (m), detected."""
    world, motion = rec["world/world"], rec["sampler/motion"]
    out_of = {(c, f): s for c, f, s in zip(motion["clip_id"], motion["frame"], motion["state"])}
    clips = {}
    for i, (c, f) in enumerate(zip(world["clip_id"], world["frame"])):
        clips.setdefault(c, []).append((f, i))
    for c, frames in sorted(clips.items()):
        rows = [i for _, i in sorted(frames)]
        gt = np.array([world["gt_state"][i] for i in rows])
        pred = np.array([out_of[(c, world["frame"][i])] for i in rows])
        centre = np.array([world["camera_pose"][i][6:9] for i in rows])
        for h, side in enumerate(("left", "right")):
            seen = np.array([world[f"{side}_detected"][i] for i in rows])
            wrist = slice(54 * h, 54 * h + 3)
            yield gt[:, wrist], pred[:, wrist], centre, seen


def wrist_error(pred, gt):
    """Mean per-frame wrist error, mm."""
    return 1000.0 * np.linalg.norm(pred - gt, axis=1).mean()


def momentum(pred, centre, seen):
    out = pred.copy()
    idx = np.flatnonzero(seen)
    rel = pred - centre
    ends = ((idx[0], 1, range(idx[0])), (idx[-1], -1, range(idx[-1] + 1, len(seen))))
    for edge, step, frames in ends:
        back = edge + step * K
        if 0 <= back < len(seen):
            v = (rel[edge] - rel[back]) / K  # per frame, pointing away from the detections
            for t in frames:
                out[t] += v * TAU * (1 - np.exp(-abs(t - edge) / TAU))
    return out


def hermite(pred, centre, seen):
    out, rel, n = pred.copy(), pred - centre, len(seen)
    t = 0
    while t < n:
        if seen[t]:
            t += 1
            continue
        end = t
        while end < n and not seen[end]:
            end += 1
        a, b = t - 1, end
        if end - t >= MIN_GAP and a - K >= 0 and b + K < n:
            span = b - a
            va = HALF * span * (rel[a] - rel[a - K]) / K
            vb = HALF * span * (rel[b + K] - rel[b]) / K
            for f in range(t, end):
                u = (f - a) / span
                line = (1 - u) * rel[a] + u * rel[b]
                curve = ((2 * u**3 - 3 * u**2 + 1) * rel[a] + (u**3 - 2 * u**2 + u) * va
                         + (-2 * u**3 + 3 * u**2) * rel[b] + (u**3 - u**2) * vb)
                out[f] += curve - line
        t = end
    return out


def quality_report(rec):
    """Predicted ê_W (and the confidence) against the true e_W on detected frames."""
    world, q = rec["world/world"], rec["quality/q"]
    obs = rec.get("ingest/obs")
    row = {(c, f): i for i, (c, f) in enumerate(zip(q["clip_id"], q["frame"]))}
    obs_row = obs and {(c, f): i for i, (c, f) in enumerate(zip(obs["clip_id"], obs["frame"]))}
    predicted, true, confidence = [], [], []
    for i, key in enumerate(zip(world["clip_id"], world["frame"])):
        for h, side in enumerate(("left", "right")):
            if not world[f"{side}_detected"][i]:
                continue
            y, g = world["y_bar"][i][54 * h:54 * h + 9], world["gt_state"][i][54 * h:54 * h + 9]
            ry, rg = rot_from_state(np.asarray(y[3:])), rot_from_state(np.asarray(g[3:]))
            cos = (np.trace(ry.T @ rg) - 1) / 2
            true.append(1000 * np.linalg.norm(np.subtract(y[:3], g[:3])) + 85 * np.arccos(np.clip(cos, -1, 1)))
            predicted.append(q["error_mm"][row[key]][2 * h])
            if obs_row:
                confidence.append(obs[f"{side}_confidence"][obs_row[key]])
    rank = lambda v: np.argsort(np.argsort(v))
    for name, v in (("predicted ê_W", predicted), ("true e_W", true)):
        p20, p50, p80 = np.percentile(v, [20, 50, 80])
        print(f"  {name}: median {p50:.1f} mm (p20–p80 {p20:.1f}–{p80:.1f}) on {len(v)} hand-frames")
    for name, v in (("predicted ê_W", predicted), ("confidence", confidence)):
        if v:
            print(f"  {name} vs true e_W: Pearson {np.corrcoef(v, true)[0, 1]:+.2f}, "
                  f"Spearman {np.corrcoef(rank(v), rank(true))[0, 1]:+.2f}")


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for path in sys.argv[1:]:
        rec = read(path)
        if "quality/q" in rec:
            print(f"{path}: the quality network against the truth")
            quality_report(rec)
        if "sampler/motion" not in rec:
            continue
        dist, spread, exits, base = [], [], [], []
        changed = {"momentum": [], "hermite": []}
        for gt, pred, centre, seen in hand_clips(rec):
            if not seen.any():
                continue
            d = np.linalg.norm(gt - centre, axis=1)[seen]
            dist += list(d)
            spread.append(d.std())
            speed = np.linalg.norm(np.diff(gt - centre, axis=0), axis=1) * 30.0
            idx = np.flatnonzero(seen)
            if idx[0] > 0:
                exits.append(speed[idx[0]])
            if idx[-1] < len(seen) - 1:
                exits.append(speed[idx[-1] - 1])
            base.append(wrist_error(pred, gt))
            for name, what_if in (("momentum", momentum), ("hermite", hermite)):
                changed[name].append(wrist_error(what_if(pred, centre, seen), gt))
        p5, p50, p95 = np.percentile(dist, [5, 50, 95])
        print(f"{path}: {len(base)} hand-clips")
        print(f"  wrist to camera (detected): p5 {p5:.2f} p50 {p50:.2f} p95 {p95:.2f} m, "
              f"within a hand-clip sd {1000 * np.median(spread):.0f} mm (median)")
        print(f"  unseen at a clip's start or end: {len(exits)}, head-relative speed at the "
              f"nearest detection: median {np.median(exits) if exits else float('nan'):.2f} m/s")
        delta = {k: np.mean(v) - np.mean(base) for k, v in changed.items()}
        print(f"  wrist error: {np.mean(base):.2f} mm; momentum {delta['momentum']:+.2f}, "
              f"hermite {delta['hermite']:+.2f}")


if __name__ == "__main__":
    main()
