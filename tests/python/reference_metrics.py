"""Independent numpy transcriptions of the three metric protocols (shared/specs/metrics.md),
written in the style of the reference code they describe, to cross-check the Rust metrics.

- `release`: the authors' eval/metrics.py — W unaligned, WA wrist-relative, PA in the release
  form (Frobenius-normalised SVD with 1e-8 regularisers), AccEr on contiguous valid triples.
- `hawor`: HaWoR/WHAM eval_utils — batch similarity transform (SPIN form), runs >= 16, W on the
  first two frames of each 100-frame window, WA per window, AccEr per run with [1:-1].
- `paper`: the appendix — Umeyama on the first valid frame (W) and on all valid frames (WA).

usage: reference_metrics.py PROTOCOL CASE.json  -> prints the same JSON as `stablehand metrics`
"""

import json
import sys

import numpy as np


def similarity_spin(S1, S2):
    """SPIN/WHAM `compute_similarity_transform`: S1 (N,3) -> S2 (N,3), returns aligned S1."""
    X1, X2 = S1.T, S2.T
    mu1, mu2 = X1.mean(axis=1, keepdims=True), X2.mean(axis=1, keepdims=True)
    X1, X2 = X1 - mu1, X2 - mu2
    var1 = np.sum(X1 ** 2)
    K = X1 @ X2.T
    U, s, Vh = np.linalg.svd(K)
    V = Vh.T
    Z = np.eye(3)
    Z[-1, -1] *= np.sign(np.linalg.det(U @ V.T))
    R = V @ Z @ U.T
    scale = np.trace(R @ K) / var1
    t = mu2 - scale * (R @ mu1)
    return lambda P: (scale * (R @ P.T) + t).T


def release_pa(P, Q):
    """The release's PA: normalise by Frobenius norms, SVD of P^T Q, s = sum of singular values."""
    mp, mq = P.mean(0), Q.mean(0)
    Pc, Qc = P - mp, Q - mq
    npn, nqn = np.linalg.norm(Pc) + 1e-8, np.linalg.norm(Qc) + 1e-8
    Ph, Qh = Pc / npn, Qc / nqn
    U, S, Vt = np.linalg.svd(Ph.T @ Qh)
    d = np.sign(np.linalg.det(U @ Vt))
    R = U @ np.diag([1, 1, d]) @ Vt
    s = S[0] + S[1] + d * S[2]
    aligned = Ph @ R * s * nqn + mq
    return np.linalg.norm(aligned - Q, axis=-1).mean()


def mpjpe(P, G):
    return np.linalg.norm(P - G, axis=-1).mean(-1)


def accel(P, G):
    aP = P[2:] - 2 * P[1:-1] + P[:-2]
    aG = G[2:] - 2 * G[1:-1] + G[:-2]
    return np.linalg.norm(aP - aG, axis=-1).mean(-1)


def runs(valid):
    out, start = [], None
    for t, v in enumerate(list(valid) + [False]):
        if v and start is None:
            start = t
        elif not v and start is not None:
            out.append((start, t))
            start = None
    return out


def triples(valid):
    return [t for t in range(1, len(valid) - 1) if valid[t - 1] and valid[t] and valid[t + 1]]


def score(protocol, P, G, valid, fps):
    V = np.flatnonzero(valid)
    none = dict(pa=None, w=None, wa=None, acc=None, n=0)
    if protocol in ("paper", "release"):
        if len(V) < 2:
            return none
        if protocol == "release":
            w = mpjpe(P[V], G[V]).mean()
            wa = mpjpe(P[V] - P[V][:, :1], G[V] - G[V][:, :1]).mean()
            pa = np.mean([release_pa(P[t], G[t]) for t in V])
        else:
            f_w = similarity_spin(P[V[0]], G[V[0]])
            f_wa = similarity_spin(P[V].reshape(-1, 3), G[V].reshape(-1, 3))
            w = np.mean([mpjpe(f_w(P[t]), G[t]) for t in V])
            wa = np.mean([mpjpe(f_wa(P[t]), G[t]) for t in V])
            pa = np.mean([mpjpe(similarity_spin(P[t], G[t])(P[t]), G[t]) for t in V])
        A = triples(valid)
        acc = np.mean([accel(P[t - 1:t + 2], G[t - 1:t + 2])[0] for t in A]) * fps * fps if A else None
        return dict(pa=pa * 1000, w=w * 1000, wa=wa * 1000, acc=acc, n=len(V))
    # hawor: frame-weighted pooling of per-frame values over runs >= 16.
    pa, w, wa, acc, n = [], [], [], [], 0
    for a, b in runs(valid):
        if b - a < 16:
            continue
        Pr, Gr = P[a:b], G[a:b]
        pa += [mpjpe(similarity_spin(p, g)(p), g) for p, g in zip(Pr, Gr)]
        for s in range(0, b - a, 100):
            Pw, Gw = Pr[s:s + 100], Gr[s:s + 100]
            first = min(2, len(Pw))
            f_w = similarity_spin(Pw[:first].reshape(-1, 3), Gw[:first].reshape(-1, 3))
            f_wa = similarity_spin(Pw.reshape(-1, 3), Gw.reshape(-1, 3))
            w += [mpjpe(f_w(p), g) for p, g in zip(Pw, Gw)]
            wa += [mpjpe(f_wa(p), g) for p, g in zip(Pw, Gw)]
            n += len(Pw)
        acc += list(accel(Pr, Gr)[1:-1] * fps * fps)
    if n == 0:
        return none
    mean = lambda v: float(np.mean(v)) if v else None
    return dict(pa=mean(pa) * 1000, w=mean(w) * 1000, wa=mean(wa) * 1000, acc=mean(acc), n=n)


def main():
    protocol, path = sys.argv[1], sys.argv[2]
    case = json.load(open(path))
    P = np.asarray(case["pred_joints_mm"], dtype=np.float64) / 1000.0
    G = np.asarray(case["gt_joints_mm"], dtype=np.float64) / 1000.0
    valid = np.asarray(case["valid"], dtype=bool)
    r = score(protocol, P, G, valid, float(case.get("fps", 30.0)))
    f = lambda x: None if x is None else float(x)
    print(json.dumps({"protocol": protocol, "pa_mpjpe_mm": f(r["pa"]), "w_mpjpe_mm": f(r["w"]),
                      "wa_mpjpe_mm": f(r["wa"]), "accel_err_m_s2": f(r["acc"]), "n_frames_scored": r["n"]}))


if __name__ == "__main__":
    main()
