//! Analytic matmul FLOP counts (2·m·n·k per product) of one forward pass, for benchmarks that
//! report achieved GFLOP/s. Elementwise work, norms and softmax are not counted.

use crate::denoiser::DenoiserConfig;
use crate::quality_net::QualityNetConfig;
use stablehand_geometry::state::{HAND_DIM, THETA};

fn mm(m: f64, n: f64, k: f64) -> f64 {
    2.0 * m * n * k
}

/// One DiT block on `n` tokens with `m` conditioning tokens (K/V included), batch `b`.
pub fn denoiser_block(cfg: &DenoiserConfig, b: usize, n: usize, m: usize) -> f64 {
    let (b, n, m, d) = (b as f64, n as f64, m as f64, cfg.hidden as f64);
    let f = (cfg.ffn_mult * cfg.hidden) as f64;
    let modulation = mm(b * n, 9.0 * d, d);
    let self_attn = mm(b * n, 4.0 * d, d) + 2.0 * mm(b * n, n, d);
    let cross = mm(b * n, 2.0 * d, d) + mm(b * m, 2.0 * d, d) + 2.0 * mm(b * n, m, d);
    let ffn = mm(b * n, 2.0 * f, d) + mm(b * n, d, f);
    modulation + self_attn + cross + ffn
}

/// One full denoiser forward at batch `b` and `t` frames.
pub fn denoiser_forward(cfg: &DenoiserConfig, b: usize, t: usize) -> f64 {
    let k = if cfg.scene_dim > 0 { 4 } else { 3 };
    let (n, m) = (4 * t, k * t);
    let (bf, tf, d) = (b as f64, t as f64, cfg.hidden as f64);
    let wrist = THETA.start as f64;
    let fingers = (HAND_DIM - THETA.start) as f64;
    let io = 2.0 * (mm(bf * tf, d, wrist) + mm(bf * tf, d, fingers)) * 2.0;
    let embed = mm(bf, d, cfg.time_embed_dim as f64)
        + mm(bf, d, d)
        + mm(bf * n as f64, d, 1.0)
        + mm(bf * n as f64, d, d);
    let cond = mm(bf * tf, d, 9.0)
        + mm(bf * 2.0 * tf, d, (HAND_DIM + cfg.visual_dim) as f64)
        + mm(bf * tf, d, cfg.scene_dim as f64)
        + (k as f64) * mm(bf * tf, d, d);
    let final_mod = mm(bf * n as f64, 2.0 * d, d);
    io + embed + cond + final_mod + cfg.depth as f64 * denoiser_block(cfg, b, n, m)
}

/// One quality-network forward at batch `b` (both hands) and `t` frames.
pub fn quality_forward(cfg: &QualityNetConfig, b: usize, t: usize) -> f64 {
    let (hb, s, tf, d, f) = (
        (2 * b) as f64,
        (t + 1) as f64,
        t as f64,
        cfg.hidden as f64,
        cfg.ffn as f64,
    );
    let input = mm(hb * tf, d, cfg.inputs.width() as f64)
        + mm(hb * tf, d, d)
        + mm(hb * tf, d, cfg.inputs.context() as f64)
        + mm(hb * tf, d, d);
    let per_layer =
        mm(hb * s, 4.0 * d, d) + 2.0 * mm(hb * s, s, d) + mm(hb * s, f, d) + mm(hb * s, d, f);
    let cross = mm(hb * s, 2.0 * d, d) + mm(hb * tf, 2.0 * d, d) + 2.0 * mm(hb * s, tf, d);
    let head = mm(hb * tf, cfg.head_hidden as f64, d) + mm(hb * tf, 2.0, cfg.head_hidden as f64);
    input + cfg.layers as f64 * per_layer + cfg.camera_cross_layers.len() as f64 * cross + head
}

/// One forward of the release DiT (`release::HandDit`) at batch `b` and `t` frames, the
/// cross-attention keys and values included (the official code recomputes them every step).
pub fn release_dit_forward(cfg: &crate::release::DitConfig, b: usize, t: usize) -> f64 {
    let (bf, tf, d) = (b as f64, t as f64, cfg.dim() as f64);
    let n = 4.0 * tf;
    let f = cfg.ff_inner as f64;
    let ctx = |c: crate::release::Cross| match c {
        crate::release::Cross::Obs => 2.0 * tf,
        _ => tf,
    };
    let block = mm(bf * n, 4.0 * d, d)
        + 2.0 * mm(bf * n, n, d)
        + cfg
            .cross
            .iter()
            .map(|&c| {
                mm(bf * n, 2.0 * d, d) + mm(bf * ctx(c), 2.0 * d, d) + 2.0 * mm(bf * n, ctx(c), d)
            })
            .sum::<f64>()
        + mm(bf * n, 2.0 * f, d)
        + mm(bf * n, d, f);
    let io = 2.0 * (mm(bf * tf, d, 10.0) + mm(bf * tf, d, 46.0))
        + 2.0 * (mm(bf * tf, 9.0, d) + mm(bf * tf, 45.0, d));
    let adaln = mm(bf * tf, 3.0 * cfg.stages() as f64 * d, d)
        + mm(bf * tf, d, cfg.q_adaln_dim as f64)
        + mm(bf * tf, d, d);
    let cond = mm(bf * tf, d, 9.0)
        + mm(bf * tf, d, d)
        + mm(bf * tf, d, cfg.scene_dim as f64)
        + mm(bf * tf, d, d);
    io + adaln + cond + cfg.layers as f64 * block
}

/// One forward of the release QN at batch `b` (both hands) and `t` frames.
pub fn release_qn_forward(cfg: &crate::release::QnConfig, b: usize, t: usize) -> f64 {
    let (hb, s, tf, d, f) = (
        (2 * b) as f64,
        (t + 1) as f64,
        t as f64,
        cfg.d_model as f64,
        cfg.ff as f64,
    );
    let input = mm(hb * tf, d, cfg.input() as f64) + mm(hb * tf, d, d);
    let per_layer =
        mm(hb * s, 4.0 * d, d) + 2.0 * mm(hb * s, s, d) + mm(hb * s, f, d) + mm(hb * s, d, f);
    let head = mm(hb * tf, d / 2.0, d) + mm(hb * tf, 2.0, d / 2.0);
    input + cfg.layers as f64 * per_layer + head
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_block_is_in_the_expected_range() {
        // candle.md §7: one block at 600 tokens, 512 wide, FFN 4× ≈ 8.5 GFLOP (with 150 cond
        // tokens); ours cross-attends to 600 conditioning tokens, so it is somewhat larger.
        let g = denoiser_block(&DenoiserConfig::paper(), 1, 600, 600) / 1e9;
        assert!((6.0..14.0).contains(&g), "{g}");
        let total = denoiser_forward(&DenoiserConfig::paper(), 1, 150) / 1e9;
        assert!(total > 8.0 * g && total < 8.0 * g * 1.2, "{total}");
    }
}
