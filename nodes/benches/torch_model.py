"""The PyTorch side of `stablehand bench model --torch`: the paper-size DiT and quality network
of `core/nets` written in PyTorch, layer for layer and FLOP for FLOP (same widths, token counts,
RoPE, adaLN with per-token modulation, cross-attention keys/values computed once per clip,
GeGLU), timed on inputs of the same shapes with the same repetition rule as the Rust bench.

Takes one JSON object as its argument ({"frames", "steps", "batches", "threads"}, and optionally
"only": the parts to time, of "block", "solve", "qn"; the 1024³ matmul always runs) and prints
one JSON list of {"name", "ms"} records on stdout (names as the Rust bench's rows). Weights are
random: this measures speed only.
"""

import json
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def rope_tables(pos, head_dim, base=10000.0):
    half = head_dim // 2
    inv = base ** (-2.0 * torch.arange(half, dtype=torch.float64) / head_dim)
    ang = (torch.tensor(pos, dtype=torch.float64)[:, None] * inv[None, :]).float()
    return ang.cos(), ang.sin()


def rope(x, cos, sin):
    """Rotate-half RoPE on [B, H, N, d]."""
    half = x.shape[-1] // 2
    a, b = x[..., :half], x[..., half:]
    return torch.cat([a * cos - b * sin, a * sin + b * cos], dim=-1)


class Attention(nn.Module):
    def __init__(self, d, heads, bias):
        super().__init__()
        self.heads = heads
        self.to_q, self.to_k, self.to_v, self.to_out = (nn.Linear(d, d, bias=bias) for _ in range(4))

    def split(self, x):
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def key_value(self, ctx, rope_k):
        k = self.split(self.to_k(ctx))
        if rope_k is not None:
            k = rope(k, *rope_k)
        return k, self.split(self.to_v(ctx))

    def attend(self, x, kv, rope_q):
        b, n, d = x.shape
        q = self.split(self.to_q(x))
        if rope_q is not None:
            q = rope(q, *rope_q)
        o = F.scaled_dot_product_attention(q, kv[0], kv[1])
        return self.to_out(o.transpose(1, 2).reshape(b, n, d))


def mlp(i, h, o, act):
    return nn.Sequential(nn.Linear(i, h), act(), nn.Linear(h, o))


class GeGlu(nn.Module):
    def __init__(self, d, inner):
        super().__init__()
        self.proj, self.out = nn.Linear(d, 2 * inner), nn.Linear(inner, d)

    def forward(self, x):
        a, b = self.proj(x).chunk(2, dim=-1)
        return self.out(a * F.gelu(b))


class Block(nn.Module):
    def __init__(self, d, heads, ffn_mult):
        super().__init__()
        self.norm = nn.LayerNorm(d, eps=1e-6, elementwise_affine=False)
        self.modulation = nn.Linear(d, 9 * d)
        self.attn, self.cross = Attention(d, heads, False), Attention(d, heads, False)
        self.ff = GeGlu(d, ffn_mult * d)

    def forward(self, x, m_act, kv, rq):
        mods = self.modulation(m_act).chunk(9, dim=-1)
        h = self.norm(x) * (1 + mods[1]) + mods[0]
        x = x + mods[2] * self.attn.attend(h, self.attn.key_value(h, rq), rq)
        h = self.norm(x) * (1 + mods[4]) + mods[3]
        x = x + mods[5] * self.cross.attend(h, kv, rq)
        h = self.norm(x) * (1 + mods[7]) + mods[6]
        return x + mods[8] * self.ff(h)


class Denoiser(nn.Module):
    """`DenoiserConfig::paper()`: 8 blocks, width 512, 8 heads, GeGLU 4×, S 3072, V 1280."""

    def __init__(self, d=512, depth=8, heads=8, ffn_mult=4, scene=3072, visual=1280, temb=256):
        super().__init__()
        self.d, self.heads, self.temb = d, heads, temb
        self.wrist_in, self.fingers_in = nn.Linear(9, d), nn.Linear(45, d)
        self.token_embed = nn.Parameter(torch.randn(4, d) * 0.02)
        self.time_mlp = mlp(temb, d, d, nn.SiLU)
        self.q_embed = mlp(1, d, d, nn.SiLU)
        self.camera_enc = mlp(9, d, d, nn.GELU)
        self.obs_enc = mlp(54 + visual, d, d, nn.GELU)
        self.scene_enc = mlp(scene, d, d, nn.GELU)
        self.cond_embed = nn.Parameter(torch.randn(4, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, heads, ffn_mult) for _ in range(depth))
        self.final_norm = nn.LayerNorm(d, eps=1e-6, elementwise_affine=False)
        self.final_mod = nn.Linear(d, 2 * d)
        self.wrist_out, self.fingers_out = nn.Linear(d, 9), nn.Linear(d, 45)

    def prepare(self, q, camera, obs, scene, visual):
        b, t, _ = q.shape
        qe = self.q_embed(q.reshape(b, 4 * t, 1))
        hand = lambda h: self.obs_enc(torch.cat([obs[..., 54 * h : 54 * (h + 1)], visual[:, :, h]], -1))
        parts = [self.camera_enc(camera), hand(0), hand(1), self.scene_enc(scene)]
        tokens = torch.stack([p + self.cond_embed[i] for i, p in enumerate(parts)], 2).reshape(b, 4 * t, self.d)
        hd = self.d // self.heads
        pos = [float(f) for f in range(t) for _ in range(4)]
        r = rope_tables(pos, hd)
        kv = [blk.cross.key_value(tokens, r) for blk in self.blocks]
        idx = torch.tensor([0] * 9 + [1] * 45 + [2] * 9 + [3] * 45)
        gate = 1 - q[..., idx]
        return qe, kv, r, gate

    def velocity(self, x, tau, prep):
        qe, kv, r, gate = prep
        b, t, _ = x.shape
        tok = torch.stack(
            [self.wrist_in(x[..., 0:9]), self.fingers_in(x[..., 9:54]), self.wrist_in(x[..., 54:63]), self.fingers_in(x[..., 63:108])], 2
        )
        h = (tok + self.token_embed).reshape(b, 4 * t, self.d)
        half = self.temb // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
        args = (tau[:, None] * 1000.0) * freqs[None]
        m = self.time_mlp(torch.cat([args.cos(), args.sin()], 1))[:, None] + qe
        m_act = F.silu(m)
        for blk, kvb in zip(self.blocks, kv):
            h = blk(h, m_act, kvb, r)
        shift, scale = self.final_mod(m_act).chunk(2, dim=-1)
        h = (self.final_norm(h) * (1 + scale) + shift).reshape(b, t, 4, self.d)
        v = torch.cat([self.wrist_out(h[:, :, 0]), self.fingers_out(h[:, :, 1]), self.wrist_out(h[:, :, 2]), self.fingers_out(h[:, :, 3])], 2)
        return v * gate

    def sample(self, y, q, cond, eps, steps):
        prep = self.prepare(q, *cond)
        idx = torch.tensor([0] * 9 + [1] * 45 + [2] * 9 + [3] * 45)
        qt = q[..., idx]
        x = qt * y + (1 - qt) * eps
        dt = 1.0 / steps
        for i in range(steps):
            x = x + self.velocity(x, torch.full((x.shape[0],), i * dt), prep) * dt
        return x


class EncoderLayer(nn.Module):
    def __init__(self, d, heads, ffn, cross):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = Attention(d, heads, True)
        self.cross = (nn.LayerNorm(d), Attention(d, heads, True)) if cross else None
        if cross:
            self.norm_cam, self.cam_attn = self.cross
        self.ff = mlp(d, ffn, d, nn.GELU)

    def forward(self, x, cam, r, rc):
        h = self.norm1(x)
        x = x + self.self_attn.attend(h, self.self_attn.key_value(h, r), r)
        if self.cross is not None:
            x = x + self.cam_attn.attend(self.norm_cam(x), self.cam_attn.key_value(cam, rc), r)
        return x + self.ff(self.norm2(x))


class QualityNet(nn.Module):
    """`QualityNetConfig::paper()`: 4 layers, width 256, 4 heads, FFN 1024, camera cross-attention in layer 0."""

    def __init__(self, d=256, layers=4, heads=4, ffn=1024, head_hidden=128):
        super().__init__()
        self.d, self.heads = d, heads
        self.input_proj, self.camera_proj = mlp(64, d, d, nn.GELU), mlp(9, d, d, nn.GELU)
        self.geo = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.layers = nn.ModuleList(EncoderLayer(d, heads, ffn, i == 0) for i in range(layers))
        self.head = mlp(d, head_hidden, 2, nn.GELU)

    def forward(self, obs, detected, camera):
        b, t, _ = obs.shape
        hand = lambda h: torch.cat([obs[..., 54 * h : 54 * (h + 1)], detected[..., h : h + 1], camera], -1)
        x = self.input_proj(torch.cat([hand(0), hand(1)], 0))
        cam = self.camera_proj(torch.cat([camera, camera], 0))
        h = torch.cat([self.geo.expand(2 * b, 1, self.d), x], 1)
        hd = self.d // self.heads
        pos = [float(i) for i in range(t + 1)]
        r, rc = rope_tables(pos, hd), rope_tables(pos[1:], hd)
        for layer in self.layers:
            h = layer(h, cam, r, rc)
        o = self.head(h[:, 1:] + h[:, :1])
        return torch.cat([o[:b], o[b:]], 2)


def timed(reps, f):
    """Median of `reps` runs after one warm-up; `reps == 0`: one cold run (as the Rust bench)."""
    if reps == 0:
        s = time.perf_counter()
        f()
        return time.perf_counter() - s
    f()
    ts = []
    for _ in range(reps):
        s = time.perf_counter()
        f()
        ts.append(time.perf_counter() - s)
    return sorted(ts)[len(ts) // 2]


def main():
    cfg = json.loads(sys.argv[1])
    t, steps = cfg["frames"], cfg["steps"]
    torch.set_num_threads(cfg["threads"])
    torch.manual_seed(0)
    only = set(cfg.get("only", ["block", "solve", "qn"]))
    rows = []
    with torch.inference_mode():
        a, b_ = torch.randn(1024, 1024), torch.randn(1024, 1024)
        rows.append({"name": "f32 matmul 1024^3", "ms": 1e3 * timed(5, lambda: a @ b_)})
        dit = Denoiser().eval()
        blk = dit.blocks[0]
        n = 4 * t
        x, m, ctx = (torch.randn(1, n, 512) for _ in range(3))
        r = rope_tables([float(i // 4) for i in range(n)], 64)
        kv = blk.cross.key_value(ctx, r)
        if "block" in only:
            rows.append({"name": f"DiT block (1, {n}, 512)", "ms": 1e3 * timed(3, lambda: blk(x, m, kv, r))})
        for b in cfg["batches"] if "solve" in only else []:
            cond = (torch.randn(b, t, 9), torch.randn(b, t, 108), torch.randn(b, t, 3072), torch.randn(b, t, 2, 1280))
            y, q, eps = torch.randn(b, t, 108), torch.rand(b, t, 4), torch.randn(b, t, 108)
            s = timed(0, lambda: dit.sample(y, q, cond, eps, steps))
            rows.append({"name": f"{steps}-step solve, batch {b}", "ms": 1e3 * s})
        qn = QualityNet().eval()
        obs, det, cam = torch.randn(1, t, 108), torch.ones(1, t, 2), torch.randn(1, t, 9)
        if "qn" in only:
            rows.append({"name": f"quality network, T = {t}", "ms": 1e3 * timed(5, lambda: qn(obs, det, cam))})
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
