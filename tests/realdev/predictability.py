"""How far the true wrist error can be ranked from what an estimator's output shows: a reference
for a quality network on one observation model (docs/results.md, "The quality network on real
motion").

usage: predictability.py FIT.mcap TEST.mcap

Both are recordings with topics `ingest/obs` and `world/world`: `tests/realdev/record.yaml` on
a development set (two seeds of one noise model: how far the cues rank its errors at all), or
FIT from `tests/realdev/record-synth.yaml` on a training family (how far a reader fitted there
ranks the development set's errors: what a network trained on that family can learn from
them). The true error is the quality signal's wrist error e_W = ‖ȳ_p − p‖ + 85 mm · geodesic
angle (the fingers' needs the hand model's forward kinematics, which this script does not
have). Per detected hand-frame it builds the cues a
quality network could read — the confidence, √(frames since the camera track's anchor / 150),
the depth along the ray and its deviation from the clip's median and from a ±15-frame median,
the frame-to-frame jump of the camera-frame wrist, ‖θ‖ and its step, the detection run's age and
length, the distance to the nearest gap, the off-axis angle — and fits a quadratic ridge
regression of log(1 + e_W) on them on FIT (both hands pooled). It prints Spearman's ρ of the
fit's prediction with the true error on TEST, per cue set. The fit has seen the noise model it
is tested on (another seed of it), which no quality network trained on the project's own
estimator family has: a network far below these values leaves evidence unread. Fitted on a
family instead, it says what that family teaches about the set's errors.
"""

import sys

import numpy as np
from scipy.stats import spearmanr

from build import rot_from_state  # the dev-set builder beside this script
from what_if import read

RIDGE = 1e-2
SETS = {
    "confidence": ["conf"],
    "confidence, time since anchor": ["conf", "anchor"],
    "all cues": None,
}


def cues(path):
    """Per detected hand-frame: {cue: value} with the true wrist error e_W (mm)."""
    rec = read(path)
    w, o = rec["world/world"], rec["ingest/obs"]
    orow = {k: i for i, k in enumerate(zip(o["clip_id"], o["frame"]))}
    wrow = {k: i for i, k in enumerate(zip(w["clip_id"], w["frame"]))}
    frames = {}
    for c, f in zip(w["clip_id"], w["frame"]):
        frames.setdefault(c, []).append(f)
    rows = []
    for c, fs in sorted(frames.items()):
        fs = sorted(fs)
        for h, side in enumerate(("left", "right")):
            oi = [orow[(c, f)] for f in fs]
            det = np.array([o[f"{side}_detected"][i] for i in oi], bool)
            if det.sum() < 3:
                continue
            pose = np.array([o[f"{side}_pose_cam"][i][:54] for i in oi], float)
            conf = np.array([o[f"{side}_confidence"][i] for i in oi], float)
            err = np.array([wrist_error(w, wrow[(c, f)], h) for f in fs])
            depth = np.linalg.norm(pose[:, :3], axis=1)
            seen = np.flatnonzero(det)
            gaps = np.flatnonzero(~det)
            dmed = np.median(depth[det])
            run_start, run_len = np.zeros(len(fs), int), np.zeros(len(fs), int)
            start = 0
            for t in range(len(fs)):
                if det[t] and (t == 0 or not det[t - 1]):
                    start = t
                run_start[t] = start
            for t in seen:
                end = t
                while end + 1 < len(fs) and det[end + 1]:
                    end += 1
                run_len[t] = end - run_start[t] + 1
            for k, t in enumerate(seen):
                if not np.isfinite(err[t]):
                    continue
                prev = seen[k - 1] if k > 0 else None
                lo, hi = max(0, t - 15), min(len(fs), t + 16)
                near = depth[lo:hi][det[lo:hi]]
                rows.append(
                    dict(
                        e_wrist=err[t],
                        conf=conf[t],
                        anchor=np.sqrt(t / 150.0),
                        depth=depth[t],
                        depth_clip=abs(depth[t] - dmed),
                        depth_near=abs(depth[t] - np.median(near)),
                        jump=0.0 if prev is None else np.linalg.norm(pose[t, :3] - pose[prev, :3]) / (t - prev),
                        theta=np.linalg.norm(pose[t, 9:]),
                        theta_step=0.0 if prev is None else np.linalg.norm(pose[t, 9:] - pose[prev, 9:]),
                        run_age=t - run_start[t],
                        run_len=run_len[t],
                        to_gap=np.min(np.abs(gaps - t)) if len(gaps) else len(fs),
                        off_axis=np.linalg.norm(pose[t, :2]) / max(pose[t, 2], 1e-3),
                    )
                )
    return rows


def wrist_error(world, i, h):
    """e_W (mm) of hand `h` at row `i` of the world stream; NaN where it has no GT."""
    y = np.asarray(world["y_bar"][i][54 * h : 54 * h + 54], float)
    g = np.asarray(world["gt_state"][i][54 * h : 54 * h + 54], float)
    if not np.any(y) or not np.any(g):
        return np.nan
    ry, rg = rot_from_state(y[3:9]), rot_from_state(g[3:9])
    angle = np.arccos(np.clip((np.trace(ry.T @ rg) - 1) / 2, -1, 1))
    return 1000 * np.linalg.norm(y[:3] - g[:3]) + 85 * angle


def design(rows, names, stats=None):
    """Standardised cues, their squares and pairwise products, and a constant."""
    x = np.array([[r[n] for n in names] for r in rows], float)
    if stats is None:
        stats = (x.mean(0), x.std(0) + 1e-9)
    z = (x - stats[0]) / stats[1]
    cols = [np.ones(len(z))] + [z[:, i] for i in range(z.shape[1])]
    cols += [z[:, i] * z[:, j] for i in range(z.shape[1]) for j in range(i, z.shape[1])]
    return np.stack(cols, 1), stats


def ceiling(fit, test, names):
    a, stats = design(fit, names)
    y = np.log1p([r["e_wrist"] for r in fit])
    coef = np.linalg.solve(a.T @ a + RIDGE * len(a) * np.eye(a.shape[1]), a.T @ y)
    b, _ = design(test, names, stats)
    truth = [r["e_wrist"] for r in test]
    pred = b @ coef
    return spearmanr(pred, truth)[0] if np.std(pred) > 0 else float("nan")


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    fit, test = cues(sys.argv[1]), cues(sys.argv[2])
    every = [k for k in fit[0] if not k.startswith("e_")]
    print(f"{len(fit)} hand-frames fitted, {len(test)} tested")
    for label, names in SETS.items():
        names = names or every
        if all(np.std([r[n] for r in fit]) == 0 for n in names):
            print(f"{label:34} (constant: nothing to read)")
            continue
        print(f"{label:34} wrist ρ {ceiling(fit, test, names):+.2f}")


if __name__ == "__main__":
    main()
