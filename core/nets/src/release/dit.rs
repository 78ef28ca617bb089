//! `HandDiTModel` of the official release (spec §3.2–3.4), loadable by name from its
//! state_dict: four tokens per frame (wrist and fingers of each hand, with the per-hand
//! effective time appended), a global conditioning vector (time, pooled head motion, betas,
//! crop), per-token AdaLN from `q_embed` of the frame's four qualities through one shared
//! projection plus each block's table, RoPE on the first 32 channels of each head in
//! self-attention, one cross-attention stage per entry of `cross_attn_order`, SwiGLU, and
//! bias-free output heads. No final norm.

use super::config::{Cross, DitConfig, HEAD_DIM, ROTARY_DIM};
use crate::fused;
use crate::layers::{
    Attention, InitKind, KeyValue, LayerNorm, LayerNormNoAffine, Linear, Mlp, Rope, Stacked,
    gated_residual, linear, norm_modulate,
};
use candle_core::{D, Result, Tensor};
use candle_nn::VarBuilder;

/// Hand state width per hand: [r 6, θ 45, transl 3] (spec §6.1).
const HAND: usize = stablehand_geometry::state::HAND_DIM;
const TIME_DIM: usize = 256;
const CROP_DIM: usize = 64;
const LN_EPS: f64 = 1e-5;

/// The release's sinusoidal embedding of `t` [B] (spec §3.3): [cos, sin] of 1000t·f_k with
/// f_k = exp(−ln(10⁴)·k/half), every step rounded in f32 as torch computes it (an ulp of a
/// frequency moves an angle of ~1000 rad by 6e-5).
fn sinusoid(t: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let c = -(10000f64.ln()) as f32;
    let freqs: Vec<f32> = (0..half)
        .map(|k| (c * k as f32 / half as f32).exp())
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), t.device())?.to_dtype(t.dtype())?;
    let args = (t.unsqueeze(1)? * 1000.0)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.cos()?, args.sin()?], 1)
}

/// The step-invariant inputs of the DiT. Shapes: `crop_info` [B,3], `head_motion` [B,T,9]
/// (window-relative, spec §8), `obs_tokens` [B,2T,D] (the quality gate's output), `scene`
/// [B,T,S], `betas` [B,20], `q_per_frame` [B,T,4] = [q_wL, q_fL, q_wR, q_fR].
#[derive(Clone, Debug)]
pub struct DitInputs {
    pub crop_info: Tensor,
    pub head_motion: Tensor,
    pub obs_tokens: Tensor,
    pub scene: Option<Tensor>,
    pub betas: Tensor,
    pub q_per_frame: Tensor,
}

/// SwiGLU feed-forward w3(silu(w1 h) ⊙ w2 h), three Linears with biases.
#[derive(Clone, Debug)]
struct SwiGlu {
    w1: Linear,
    w2: Linear,
    w3: Linear,
}

impl SwiGlu {
    fn new(dim: usize, inner: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            w1: linear(dim, inner, true, InitKind::Xavier, vb.pp("w1"))?,
            w2: linear(dim, inner, true, InitKind::Xavier, vb.pp("w2"))?,
            w3: linear(inner, dim, true, InitKind::Xavier, vb.pp("w3"))?,
        })
    }

    /// On the fused path one gemm of the stacked [w1; w2] (`w12`, from [`Self::stacked`]) and
    /// one SiLU-gate pass.
    fn forward(&self, h: &Tensor, w12: Option<&Stacked>) -> Result<Tensor> {
        if let Some(w12) = w12.filter(|_| fused::applies(h, false)) {
            return self.w3.forward_t(&fused::swiglu(&w12.forward(h)?)?, false);
        }
        let a = candle_nn::ops::silu(&self.w1.forward_t(h, false)?)?;
        self.w3
            .forward_t(&(a * self.w2.forward_t(h, false)?)?, false)
    }

    fn stacked(&self) -> Result<Stacked> {
        Stacked::new(&[&self.w1, &self.w2])
    }
}

#[derive(Clone, Debug)]
struct Block {
    table: Tensor,
    attn1: Attention,
    cross: Vec<(Cross, Attention)>,
    ff: SwiGlu,
}

impl Block {
    fn new(cfg: &DitConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.dim();
        let cross = cfg
            .cross
            .iter()
            .map(|&c| {
                let name = format!("cross_attn_{}", c.name());
                Ok((c, Attention::new(d, d, cfg.heads, false, vb.pp(name))?))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            table: vb.get((1, 1, 3 * cfg.stages(), d), "scale_shift_table")?,
            attn1: Attention::new(d, d, cfg.heads, false, vb.pp("attn1"))?,
            cross,
            ff: SwiGlu::new(d, cfg.ff_inner, vb.pp("ff"))?,
        })
    }
}

/// Step-invariant state of one batch (computed once per solve by [`HandDit::prepare`]).
pub struct Prepared {
    /// head_global + betas + crop [B,1,D] and q_embed(q) [B,T,D] (or none).
    cond: Tensor,
    q_embed: Option<Tensor>,
    /// Per block, per cross stage: keys and values of the stage's tokens.
    kv: Vec<Vec<KeyValue>>,
    /// Per block on the fused path: stacked q/k/v and the FFN's stacked [w1; w2].
    qkv: Vec<Option<Stacked>>,
    w12: Vec<Option<Stacked>>,
    rope: Rope,
    frames: usize,
}

#[derive(Clone, Debug)]
pub struct HandDit {
    cfg: DitConfig,
    time_embed: Mlp,
    betas_ln: Option<LayerNorm>,
    betas_embed: Mlp,
    per_frame_proj: Mlp,
    global_pool: Mlp,
    scene_ln: Option<LayerNorm>,
    scene_proj: Option<Mlp>,
    crop_proj: Mlp,
    adaln_proj: Linear,
    q_embed: Option<Mlp>,
    wrist_in: Linear,
    fingers_in: Linear,
    modal_embed: Tensor,
    wrist_out: Linear,
    fingers_out: Linear,
    norm: LayerNormNoAffine,
    blocks: Vec<Block>,
}

/// The tensors of the single-token path (`proj_in`, the 1×1 convolutions, `proj_out`): stored
/// in every checkpoint, unused with modality tokens (spec §3.2).
pub const IGNORED: &[&str] = &["proj_in", "preprocess_conv", "proj_out", "postprocess_conv"];

impl HandDit {
    pub fn new(cfg: &DitConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.dim();
        let x = InitKind::Xavier;
        let (betas_ln, betas_embed) = if cfg.betas_ln {
            let ln = LayerNorm::new(20, vb.pp("betas_embed.0"))?;
            let fc1 = linear(20, d, true, x, vb.pp("betas_embed.1"))?;
            let fc2 = linear(d, d, true, x, vb.pp("betas_embed.3"))?;
            (Some(ln), Mlp::from_parts(fc1, fc2, false))
        } else {
            (None, Mlp::new(20, d, d, false, x, vb.pp("betas_embed"))?)
        };
        let (scene_ln, scene_proj) = if cfg.scene_dim > 0 {
            let s = cfg.scene_dim;
            let fc1 = linear(s, d, true, x, vb.pp("scene_encoder.1"))?;
            let fc2 = linear(d, d, true, x, vb.pp("scene_encoder.3"))?;
            (
                Some(LayerNorm::new(s, vb.pp("scene_encoder.0"))?),
                Some(Mlp::from_parts(fc1, fc2, false)),
            )
        } else {
            (None, None)
        };
        let eff = usize::from(cfg.eff_t);
        Ok(Self {
            time_embed: Mlp::new(TIME_DIM, d, d, true, x, vb.pp("time_embed.mlp"))?,
            betas_ln,
            betas_embed,
            per_frame_proj: Mlp::new(9, d, d, false, x, vb.pp("head_encoder.per_frame_proj"))?,
            global_pool: Mlp::new(d, d, d, false, x, vb.pp("head_encoder.global_pool"))?,
            scene_ln,
            scene_proj,
            // Stored (and so loaded) even when `no_crop_embed` leaves it unused.
            crop_proj: Mlp::new(2 * CROP_DIM, d, d, false, x, vb.pp("crop_proj"))?,
            adaln_proj: linear(d, 3 * cfg.stages() * d, true, x, vb.pp("adaln_proj.1"))?,
            q_embed: (cfg.q_adaln_dim > 0)
                .then(|| Mlp::new(cfg.q_adaln_dim, d, d, true, x, vb.pp("q_embed")))
                .transpose()?,
            wrist_in: linear(9 + eff, d, false, x, vb.pp("wrist_proj_in"))?,
            fingers_in: linear(45 + eff, d, false, x, vb.pp("fingers_proj_in"))?,
            modal_embed: vb.get((4, d), "modal_embed")?,
            wrist_out: linear(d, 9, false, x, vb.pp("wrist_proj_out"))?,
            fingers_out: linear(d, 45, false, x, vb.pp("fingers_proj_out"))?,
            norm: LayerNormNoAffine::new(d, LN_EPS, vb.device())?,
            blocks: (0..cfg.layers)
                .map(|i| Block::new(cfg, vb.pp(format!("transformer_blocks.{i}"))))
                .collect::<Result<_>>()?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &DitConfig {
        &self.cfg
    }

    /// Everything that does not depend on the ODE time: the conditioning vector's static part,
    /// q_embed, each block's cross-attention keys/values, the RoPE table.
    pub fn prepare(&self, inp: &DitInputs) -> Result<Prepared> {
        let (b, t, _) = inp.head_motion.dims3()?;
        let head_tokens = self.per_frame_proj.forward_t(&inp.head_motion, false)?;
        let head_global = self.global_pool.forward_t(&head_tokens.mean(1)?, false)?;
        let betas = match &self.betas_ln {
            Some(ln) => ln.forward(&inp.betas, false)?,
            None => inp.betas.clone(),
        };
        let mut cond = (head_global + self.betas_embed.forward_t(&betas, false)?)?;
        if self.cfg.crop_embed {
            let emb = Tensor::cat(
                &[
                    sinusoid(&inp.crop_info.narrow(1, 0, 1)?.squeeze(1)?, CROP_DIM)?,
                    sinusoid(&inp.crop_info.narrow(1, 1, 1)?.squeeze(1)?, CROP_DIM)?,
                ],
                1,
            )?;
            cond = (cond + self.crop_proj.forward_t(&emb, false)?)?;
        }
        let q_embed = match &self.q_embed {
            // `from_weights` admits only the four-quality input (q_adaln_dim 4).
            Some(mlp) => Some(mlp.forward_t(&inp.q_per_frame, false)?),
            None => None,
        };
        let scene = match (&self.scene_ln, &self.scene_proj, &inp.scene) {
            (Some(ln), Some(mlp), Some(s)) => Some(mlp.forward_t(&ln.forward(s, false)?, false)?),
            (Some(_), _, None) => candle_core::bail!(
                "this checkpoint has a scene encoder (S = {}): scene features are required",
                self.cfg.scene_dim
            ),
            _ => None,
        };
        let mut kv = Vec::with_capacity(self.blocks.len());
        for block in &self.blocks {
            let mut stages = Vec::with_capacity(block.cross.len());
            for (stage, attn) in &block.cross {
                let ctx = match stage {
                    Cross::Scene => scene.as_ref().unwrap_or(&head_tokens),
                    Cross::Head => &head_tokens,
                    Cross::Obs => &inp.obs_tokens,
                };
                stages.push(attn.key_value(ctx, None, false)?);
            }
            kv.push(stages);
        }
        let fast = fused::applies(&inp.head_motion, false);
        let qkv = self
            .blocks
            .iter()
            .map(|blk| fast.then(|| blk.attn1.stacked_qkv()).transpose())
            .collect::<Result<_>>()?;
        let w12 = self
            .blocks
            .iter()
            .map(|blk| fast.then(|| blk.ff.stacked()).transpose())
            .collect::<Result<_>>()?;
        // All four tokens of frame f share position f (+ the crop offset of batch element 0,
        // unless `no_tarope`), spec §3.3.
        let offset = if self.cfg.rope_offset {
            inp.crop_info
                .get(0)?
                .get(2)?
                .to_dtype(candle_core::DType::F32)?
                .to_scalar::<f32>()?
                .trunc()
        } else {
            0.0
        };
        let positions: Vec<f32> = (0..4 * t).map(|i| (i / 4) as f32 + offset).collect();
        // θ_i = 1 / 10000^(2i/32), rounded step by step in f32 as the release computes it.
        let inv_freq: Vec<f32> = (0..ROTARY_DIM / 2)
            .map(|i| 1.0 / 10000f32.powf((2 * i) as f32 / ROTARY_DIM as f32))
            .collect();
        let rope =
            Rope::with_frequencies(&positions, &inv_freq, HEAD_DIM, inp.head_motion.device())?;
        Ok(Prepared {
            cond: cond.reshape((b, 1, self.cfg.dim()))?,
            q_embed,
            kv,
            qkv,
            w12,
            rope,
            frames: t,
        })
    }

    /// The velocity in normalised space [B,108,T] of state `x` [B,108,T] at time `timestep`
    /// [B] with per-hand effective time `eff_t` [B,2,T].
    pub fn velocity(
        &self,
        p: &Prepared,
        x: &Tensor,
        timestep: &Tensor,
        eff_t: &Tensor,
    ) -> Result<Tensor> {
        let (b, _, t) = x.dims3()?;
        if t != p.frames {
            candle_core::bail!("x has {t} frames, the conditioning {}", p.frames);
        }
        let d = self.cfg.dim();
        let n = 3 * self.cfg.stages() * d;
        let temb = self
            .time_embed
            .forward_t(&sinusoid(timestep, TIME_DIM)?, false)?;
        let fast = fused::applies(x, false);
        let c = p.cond.broadcast_add(&temb.unsqueeze(1)?)?; // [B,1,D]
        // SiLU(c + q_embed) [B,T,D]; on the fused path, as the blocks' table rows below, one
        // pass rather than candle's elementwise ops (which above 64 K elements hand the work to
        // a pool of their own that then spins beside the gemm's threads).
        let c_act = match &p.q_embed {
            Some(q) if fast => fused::silu_of_sum(q, &c)?,
            Some(q) => candle_nn::ops::silu(&c.broadcast_add(q)?)?,
            None => candle_nn::ops::silu(&c)?,
        };
        // One modulation row per frame (or per clip without q_embed), shared by the frame's
        // four tokens: the fused kernels read it in place, the composed ops need it per token.
        let m = self
            .adaln_proj
            .forward_t(&c_act, false)?
            .broadcast_as((b, t, n))?;
        let m_rows = if fast { Some(m.contiguous()?) } else { None };
        let mut h = self.tokens(x, eff_t)?;
        for (i, block) in self.blocks.iter().enumerate() {
            let table = block.table.reshape((1, n))?;
            let mods = if let Some(m) = &m_rows {
                fused::add_cycle(m, &table)?
            } else {
                let mods = m.broadcast_add(&table.reshape(n)?)?;
                mods.unsqueeze(2)?
                    .broadcast_as((b, t, 4, n))?
                    .reshape((b, 4 * t, n))?
            };
            let s = norm_modulate(&self.norm, &h, &mods, 0, false)?;
            let a = block
                .attn1
                .self_attend(&s, Some(&p.rope), p.qkv[i].as_ref(), false)?;
            h = gated_residual(&h, &mods, 2, &a, false)?;
            for (j, ((_, attn), kv)) in block.cross.iter().zip(&p.kv[i]).enumerate() {
                let slot = 1 + j;
                let s = norm_modulate(&self.norm, &h, &mods, 3 * slot, false)?;
                let a = attn.attend(&s, kv, None, false)?;
                h = gated_residual(&h, &mods, 3 * slot + 2, &a, false)?;
            }
            let last = self.cfg.stages() - 1;
            let s = norm_modulate(&self.norm, &h, &mods, 3 * last, false)?;
            h = gated_residual(
                &h,
                &mods,
                3 * last + 2,
                &block.ff.forward(&s, p.w12[i].as_ref())?,
                false,
            )?;
        }
        self.readout(&h, b, t)
    }

    /// One forward pass (the `dit` harness): [`Self::prepare`] then [`Self::velocity`].
    pub fn forward(
        &self,
        x: &Tensor,
        timestep: &Tensor,
        eff_t: &Tensor,
        inp: &DitInputs,
    ) -> Result<Tensor> {
        self.velocity(&self.prepare(inp)?, x, timestep, eff_t)
    }

    /// Tokens [B,4T,D] in frame-major order wL, fL, wR, fR (spec §3.4).
    fn tokens(&self, x: &Tensor, eff_t: &Tensor) -> Result<Tensor> {
        let (b, _, t) = x.dims3()?;
        let xt = x.transpose(1, 2)?.contiguous()?; // [B,T,108]
        let mut tokens = Vec::with_capacity(4);
        for hand in 0..2 {
            let o = hand * HAND;
            let mut wrist = vec![xt.narrow(2, o, 6)?, xt.narrow(2, o + 51, 3)?];
            let mut fingers = vec![xt.narrow(2, o + 6, 45)?];
            if self.cfg.eff_t {
                let e = eff_t.narrow(1, hand, 1)?.transpose(1, 2)?; // [B,T,1]
                wrist.push(e.clone());
                fingers.push(e);
            }
            tokens.push(self.wrist_in.forward_t(&Tensor::cat(&wrist, 2)?, false)?);
            tokens.push(
                self.fingers_in
                    .forward_t(&Tensor::cat(&fingers, 2)?, false)?,
            );
        }
        let d = self.cfg.dim();
        Tensor::stack(&tokens, 2)? // [B,T,4,D]
            .broadcast_add(&self.modal_embed)?
            .reshape((b, 4 * t, d))
    }

    /// Output heads and reassembly into [B,108,T] (each hand [w 0:6, f 45, w 6:9]).
    fn readout(&self, h: &Tensor, b: usize, t: usize) -> Result<Tensor> {
        let h = h.reshape((b, t, 4, self.cfg.dim()))?;
        let mut parts = Vec::with_capacity(6);
        for hand in 0..2 {
            let w = self
                .wrist_out
                .forward_t(&h.narrow(2, 2 * hand, 1)?.squeeze(2)?.contiguous()?, false)?;
            let f = self.fingers_out.forward_t(
                &h.narrow(2, 2 * hand + 1, 1)?.squeeze(2)?.contiguous()?,
                false,
            )?;
            parts.extend([w.narrow(2, 0, 6)?, f, w.narrow(2, 6, 3)?]);
        }
        Tensor::cat(&parts, D::Minus1)?
            .transpose(1, 2)?
            .contiguous()
    }
}
