"""Build the real-motion development set: real two-hand mocap carried by a real egocentric head
trajectory, observed through an estimator-noise model, in the StableHand release cache layout
(datasets.md §3: clips_gt/, wilor/, camera/), to be read by `ingest --release`.

Inputs are the shared CC BY-NC material, read at run time; the output goes to a directory you
name (out/ or a temp dir) and must never be committed, shipped or trained on.

usage: build.py MOCAP_CLIPS ARIA_CSV_GZ OUT [--seed S] [--frames T] [--max-clips N]
                [--without drift,depth,occlusion,orientation,fingers] [--model a|b]
  MOCAP_CLIPS  clip files of `stablehand realdev fit` (the open-skeleton fit of each take: GT)
  ARIA_CSV_GZ  closed_loop_trajectory.csv.gz (Project Aria MPS, z-up world, 1 kHz)
  --without    switch error sources off (the error budget: how much each costs a method), the
               random draws unchanged: `drift` (the camera is exact), `depth` (no error along the
               ray), `occlusion` (a hand is missed only outside the image), `orientation` (no
               global-orientation error), `fingers` (no under-articulation, frozen run or noise)

The world is Aria's (z up, gravity −z). Per clip:
- head: a 30 fps window of the real trajectory; camera = the device's forward axis pitched 25°
  down (OpenCV axes: x right, y down, z forward), focal 596 px on 1408×1408;
- hands: the take's two hands, centred, turned so that the mocap's up is world up and its
  left-to-right wrist direction is the body's right, carried 0.40 m ahead of and 0.40 m below the
  head along its heading smoothed over a second (the body follows the head);
- observations (NOT the synthetic corpus's model): a hand is missed when its wrist leaves the
  image (8 % margin) or in occlusion runs (a two-state Markov chain: start 3 % per frame, mean
  length 8 frames); per detection run a depth bias N(0, 3 %) of the distance and an AR(1) depth
  error (ρ 0.9, σ 4 %) along the ray, AR(1) lateral error (ρ 0.8, σ 6 mm) plus 3 mm white noise,
  an AR(1) global-orientation error (ρ 0.9, σ 6°), finger under-articulation θ·s with s ~ U(0.6,
  0.95), a frozen-finger run with probability 0.15 (θ held from the run's first frame), finger
  noise N(0, 0.06 rad); left/right swapped on 0.5 % of frames where both are seen; confidence
  0.35 + 0.6·exp(−error/40 mm)·U(0.6, 1), loosely tied to the error;
- estimated camera: the true one with a random-walk drift (2 mm and 0.04° of yaw per frame),
  written as VGGT-style world-to-camera extrinsics that the release's rebase / 90° roll / frame-0
  anchor (datasets.md §3.5) turn back into the drifted track.

`--model b` is a second, frozen estimator that no training run uses, for measuring transfer
(`graph/realdev.yaml --set GRAVITY=0,-1,0`): the world is y-up (gravity −y), turned by a random
heading and moved by up to 5 m per clip; misses start on 5 % of frames and last 15 frames on
average (8 % image margin as above, widened to 10 %); per detection run a depth bias N(0, 5 %)
and an AR(1) depth error (ρ 0.95, σ 2 %); AR(1) lateral error (ρ 0.9, σ 10 mm) with
heavy-tailed jumps (Student-t, 3 degrees of freedom, scale 4 mm); AR(1) orientation error
(ρ 0.8, σ 10°); finger under-articulation s ~ U(0.75, 1), a frozen run with probability 0.3,
finger noise N(0, 0.1 rad); swaps on 1 % of frames; a **flat** confidence (0.9 wherever a hand
is detected: it says nothing); camera drift 3 mm and 0.06° of yaw per frame.
"""


import argparse
import csv
import gzip
import os

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

FPS = 30.0
FOCAL, SIZE = 596.0, 1408.0
SOURCES = ("drift", "depth", "occlusion", "orientation", "fingers")
ROLL = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)

# The two observation models: `a` (the development set) and `b` (a second, frozen estimator).
MODELS = {
    "a": dict(occ_start=0.03, occ_len=8, margin=0.42, bias=0.03, depth_rho=0.9, depth_sd=0.04,
              lat_rho=0.8, lat_sd=0.006, white=0.003, jump=0.0, rot_rho=0.9, rot_deg=6.0,
              under=(0.6, 0.95), frozen=0.15, finger_sd=0.06, swap=0.005, flat_conf=None,
              drift_m=0.002, drift_deg=0.04, y_up=False),
    "b": dict(occ_start=0.05, occ_len=15, margin=0.40, bias=0.05, depth_rho=0.95, depth_sd=0.02,
              lat_rho=0.9, lat_sd=0.010, white=0.0, jump=0.004, rot_rho=0.8, rot_deg=10.0,
              under=(0.75, 1.0), frozen=0.3, finger_sd=0.1, swap=0.01, flat_conf=0.9,
              drift_m=0.003, drift_deg=0.06, y_up=True),
}
# z-up → y-up: x stays, z becomes y, y becomes −z.
Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def rot_from_state(v):
    """[r6 columns] → R (Gram–Schmidt)."""
    a, b = v[:3], v[3:6]
    x = a / np.linalg.norm(a)
    y = b - x * (x @ b)
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def aa_to_matrix(aa):
    return Rotation.from_rotvec(aa.reshape(-1, 3)).as_matrix()


def head_track(path):
    rows = list(csv.DictReader(gzip.open(path, "rt")))
    t = np.array([float(r["tracking_timestamp_us"]) for r in rows]) * 1e-6
    p = np.array([[float(r[f"t{k}_world_device"]) for k in "xyz"] for r in rows])
    q = np.array([[float(r[f"q{k}_world_device"]) for k in "xyzw"] for r in rows])
    grid = np.arange(t[0], t[-1], 1.0 / FPS)
    pos = np.stack([np.interp(grid, t, p[:, k]) for k in range(3)], axis=1)
    rot = Slerp(t, Rotation.from_quat(q))(grid).as_matrix()
    return pos, rot


def camera_from_device(rot, pitch_deg=25.0):
    """World-from-camera rotations (OpenCV axes) looking along the device's z, pitched down."""
    out = []
    for r in rot:
        fwd, up = r[:, 2], -r[:, 0]
        fwd = fwd - up * (up @ fwd)
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, up)
        a = np.radians(pitch_deg)
        z = np.cos(a) * fwd - np.sin(a) * up
        y = np.cross(z, right)
        out.append(np.stack([right, y, z], axis=1))
    return np.array(out)


def smooth_heading(rot, window):
    f = rot[:, :, 2].copy()
    f[:, 2] = 0
    k = np.ones(window) / window
    f = np.stack([np.convolve(np.pad(f[:, i], window // 2, mode="edge"), k, "valid")[: len(f)] for i in range(3)], 1)
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def ar1(rng, n, rho, sigma, dims=1):
    x = np.zeros((n, dims))
    x[0] = rng.normal(0, sigma, dims)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + np.sqrt(1 - rho**2) * rng.normal(0, sigma, dims)
    return x


def runs(mask):
    """(start, end) of the True runs of a boolean array."""
    out, start = [], None
    for i, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = i
        if not m and start is not None:
            out.append((start, i))
            start = None
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mocap")
    ap.add_argument("aria")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--max-clips", type=int, default=0, help="stop after this many clips (0: all)")
    ap.add_argument("--without", default="", help="comma-separated: " + ", ".join(SOURCES))
    ap.add_argument("--model", default="a", choices=sorted(MODELS), help="observation model")
    a = ap.parse_args()
    M = MODELS[a.model]
    without = {w for w in a.without.split(",") if w}
    unknown = without - set(SOURCES)
    if unknown:
        ap.error(f"--without: unknown error source(s) {sorted(unknown)} ({', '.join(SOURCES)})")
    rng = np.random.default_rng(a.seed)
    head_pos, head_rot = head_track(a.aria)
    cam_rot_all = camera_from_device(head_rot)
    heading_all = smooth_heading(head_rot, int(FPS))
    for d in ("clips_gt", "wilor", "camera"):
        os.makedirs(os.path.join(a.out, d), exist_ok=True)
    T = a.frames
    n_clips = 0
    for name in sorted(os.listdir(a.mocap)):
        if not name.endswith(".npz"):
            continue
        z = np.load(os.path.join(a.mocap, name))
        gt = z["gt_state"]  # [N,108], project layout per hand [p, r6 cols, θ]
        for c0 in range(0, len(gt) - T + 1, T):
            if a.max_clips and n_clips >= a.max_clips:
                break
            clip = f"clip-{n_clips:06d}"
            seg = gt[c0:c0 + T]
            h0 = (n_clips * 47) % (len(head_pos) - T)
            hp, cr, hd = head_pos[h0:h0 + T], cam_rot_all[h0:h0 + T], heading_all[h0:h0 + T]
            # Body frame of the mocap: up = +y (Unity), right = mean left→right wrist direction.
            wl, wr = seg[:, 0:3], seg[:, 54:57]
            right_m = (wr - wl).mean(0)
            right_m[1] = 0
            right_m /= np.linalg.norm(right_m)
            up_m = np.array([0.0, 1.0, 0.0])
            fwd_m = np.cross(up_m, right_m)
            centre = 0.5 * (wl + wr).mean(0)
            hands_R, hands_p, hands_theta = [], [], []
            for f in range(T):
                up_w = np.array([0.0, 0.0, 1.0])
                fwd_w = hd[f]
                right_w = np.cross(fwd_w, up_w)
                m = np.stack([right_w, up_w, fwd_w], 1) @ np.stack([right_m, up_m, fwd_m], 1).T
                anchor = hp[f] + 0.40 * fwd_w - 0.40 * up_w
                Rs, ps, ths = [], [], []
                for h in range(2):
                    b = seg[f, 54 * h:54 * (h + 1)]
                    Rs.append(m @ rot_from_state(b[3:9]))
                    ps.append(anchor + m @ (b[0:3] - centre))
                    ths.append(b[9:54])
                hands_R.append(Rs)
                hands_p.append(ps)
                hands_theta.append(ths)
            hands_R, hands_p, hands_theta = np.array(hands_R), np.array(hands_p), np.array(hands_theta)
            if M["y_up"]:
                # Another world convention: y up, a random heading, metres of offset.
                yaw = Rotation.from_rotvec([0, rng.uniform(-np.pi, np.pi), 0]).as_matrix()
                W, off = yaw @ Z_TO_Y, rng.uniform(-5, 5, 3)
                hands_R = np.einsum("ij,thjk->thik", W, hands_R)
                hands_p = np.einsum("ij,thj->thi", W, hands_p) + off
                cr = np.einsum("ij,tjk->tik", W, cr)
                hp = hp @ W.T + off
            # GT in the release layout.
            g = {}
            for h, side in enumerate(["left", "right"]):
                g[f"{side}_rot_6d"] = hands_R[:, h, :2, :].reshape(T, 6)  # first two ROWS
                g[f"{side}_aa"] = hands_theta[:, h]
                g[f"{side}_trans"] = hands_p[:, h]
                g[f"{side}_betas"] = np.zeros(10)
                g[f"{side}_valid"] = np.ones(T, dtype=np.int64)
            g["cam_rot_6d"] = cr[:, :2, :].reshape(T, 6)
            g["cam_trans"] = hp
            g["image_intrinsics"] = np.array([FOCAL, FOCAL, SIZE / 2, SIZE / 2])
            np.savez(os.path.join(a.out, "clips_gt", f"{clip}.npz"), **g)
            # Observations.
            w = {}
            obs = []
            for h in range(2):
                pc = np.einsum("tji,tj->ti", cr, hands_p[:, h] - hp)  # camera frame
                in_img = (pc[:, 2] > 0.1) & (np.abs(FOCAL * pc[:, 0] / np.maximum(pc[:, 2], 1e-3)) < M["margin"] * SIZE) \
                    & (np.abs(FOCAL * pc[:, 1] / np.maximum(pc[:, 2], 1e-3)) < M["margin"] * SIZE)
                occ = np.zeros(T, bool)
                state = False
                for f in range(T):
                    state = (rng.random() < 1 / M["occ_len"]) != state if state else rng.random() < M["occ_start"]
                    occ[f] = state and "occlusion" not in without
                det = in_img & ~occ
                t_cam = pc.copy()
                r_cam = np.einsum("tji,tjk->tik", cr, hands_R[:, h])
                theta = hands_theta[:, h].copy()
                err_mm = np.zeros(T)
                for s, e in runs(det):
                    n = e - s
                    dist = np.linalg.norm(pc[s:e], axis=1, keepdims=True)
                    ray = pc[s:e] / dist
                    depth = dist[:, 0] * (rng.normal(0, M["bias"]) + ar1(rng, n, M["depth_rho"], M["depth_sd"])[:, 0])
                    if "depth" in without:
                        depth[:] = 0.0
                    lateral = ar1(rng, n, M["lat_rho"], M["lat_sd"], 3) + rng.normal(0, M["white"] or 1e-12, (n, 3))
                    if M["jump"]:
                        lateral += M["jump"] * rng.standard_t(3, (n, 3))
                    lateral -= ray * np.sum(lateral * ray, axis=1, keepdims=True)
                    t_cam[s:e] += ray * depth[:, None] + lateral
                    rot_err = Rotation.from_rotvec(ar1(rng, n, M["rot_rho"], np.radians(M["rot_deg"]), 3)).as_matrix()
                    if "orientation" not in without:
                        r_cam[s:e] = rot_err @ r_cam[s:e]
                    # The draws come first, so that switching a source off leaves the rest alike.
                    under, frozen = rng.uniform(*M["under"]), rng.random() < M["frozen"]
                    noise = rng.normal(0, M["finger_sd"], (n, 45))
                    if "fingers" not in without:
                        theta[s:e] *= under
                        if frozen:
                            theta[s:e] = theta[s]
                        theta[s:e] += noise
                    err_mm[s:e] = 1e3 * np.linalg.norm(t_cam[s:e] - pc[s:e], axis=1)
                if M["flat_conf"] is None:
                    conf = np.where(det, np.clip(0.35 + 0.6 * np.exp(-err_mm / 40.0) * rng.uniform(0.6, 1, T), 0, 1), 0)
                else:
                    conf = np.where(det, M["flat_conf"], 0.0)
                obs.append(dict(det=det, t=t_cam, r=r_cam, theta=theta, conf=conf))
            swap = obs[0]["det"] & obs[1]["det"] & (rng.random(T) < M["swap"])
            for key in ("det", "t", "r", "theta", "conf"):
                a0, a1 = obs[0][key].copy(), obs[1][key].copy()
                obs[0][key][swap], obs[1][key][swap] = a1[swap], a0[swap]
            for h, s in enumerate("LR"):
                o = obs[h]
                w[f"{s}_present"] = o["det"].astype(np.float32)
                w[f"{s}_t"] = np.where(o["det"][:, None], o["t"], 0).astype(np.float32)
                q = Rotation.from_matrix(o["r"]).as_quat()[:, [3, 0, 1, 2]]  # w, x, y, z
                w[f"{s}_q"] = np.where(o["det"][:, None], q, 0).astype(np.float32)
                w[f"{s}_poses"] = np.where(o["det"][:, None], o["theta"], 0).reshape(T, 15, 3).astype(np.float32)
                w[f"{s}_conf"] = o["conf"].astype(np.float32)
            np.savez(os.path.join(a.out, "wilor", f"{clip}.npz"), **w)
            # Estimated camera: drifted, then encoded so that §3.5 recovers the drifted track.
            g0 = np.eye(4)
            g0[:3, :3], g0[:3, 3] = cr[0], hp[0]
            drift_t = np.cumsum(rng.normal(0, M["drift_m"], (T, 3)), axis=0)
            drift_t -= drift_t[0]
            yaw = np.cumsum(rng.normal(0, np.radians(M["drift_deg"]), T))
            yaw -= yaw[0]
            if "drift" in without:
                drift_t[:], yaw[:] = 0.0, 0.0
            w2c = []
            for f in range(T):
                d = np.eye(4)
                rz = Rotation.from_rotvec([0, 0, yaw[f]]).as_matrix()
                d[:3, :3] = rz @ cr[f]
                d[:3, 3] = hp[f] + drift_t[f]
                x = np.eye(4)
                x[:3, :3] = ROLL
                m = x @ np.linalg.inv(d) @ g0 @ x.T  # W2C with W2C[0] = I
                w2c.append(m[:3, :])
            np.savez(os.path.join(a.out, "camera", f"{clip}.npz"), camera_extrinsics=np.array(w2c))
            n_clips += 1
    print(f"{n_clips} clips of {T} frames in {a.out}")


if __name__ == "__main__":
    main()
