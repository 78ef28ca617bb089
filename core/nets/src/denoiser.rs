//! The quality-aware flow-matching denoiser v_θ(x_τ, τ; c) (paper Sec. 3.3, "Denoiser
//! architecture"; supplement A): a DiT over four tokens per frame — left wrist (p, r), left
//! fingers θ, right wrist, right fingers — with RoPE self-attention over all 4T tokens (frame
//! index as position), cross-attention to the per-frame conditioning bundle
//! c_t = [s_t, g_t, z^L_t, z^R_t], a 4× GeGLU feed-forward, and AdaLN driven per token by
//! m = MLP_τ(τ) + MLP_q(q̃ of that token's channel).
//!
//! Everything that does not change with τ — the conditioning tokens, every block's
//! cross-attention keys and values, MLP_q(q̃), the RoPE tables — is computed once by
//! [`Denoiser::prepare`] and reused for every ODE step.

use crate::flow::{broadcast_quality, euler_solve, quality_aware_init};
use crate::fused;
use crate::layers::{
    Attention, FeedForward, InitKind, KeyValue, LayerNormNoAffine, Linear, Mlp, Rope, Stacked,
    gated_residual, linear, norm_modulate, timestep_embedding,
};
use crate::parts::Parts;
use candle_core::{DType, Result, Tensor};
use candle_nn::VarBuilder;
use stablehand_geometry::state::{HAND_DIM, STATE_DIM, THETA};

/// Wrist channels of one hand (p 3 + r 6) and finger channels (θ 45).
const WRIST: usize = THETA.start;
const FINGERS: usize = HAND_DIM - WRIST;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserConfig {
    pub hidden: usize,
    pub depth: usize,
    pub heads: usize,
    /// GeGLU inner width = `ffn_mult · hidden`.
    pub ffn_mult: usize,
    /// Scene-geometry token width S (paper 3072, Depth Anything 3); 0 = no scene token.
    pub scene_dim: usize,
    /// Per-hand visual feature width (paper 1280, WiLoR); 0 = none.
    pub visual_dim: usize,
    pub time_embed_dim: usize,
    pub rope_base: f64,
    /// Output v = (1 − q̃) ⊙ f_θ: the quality factor of the target u = (1 − q̃) ⊙ (x₁ − ε) is
    /// applied analytically, so channels with q̃ = 1 are frozen exactly. `false` gives the
    /// release's ungated head.
    pub gate_velocity: bool,
}

impl DenoiserConfig {
    /// Paper sizes (supplement A): 8 blocks, width 512, 8 heads, 4× GeGLU, S = 3072, f = 1280.
    pub fn paper() -> Self {
        Self {
            hidden: 512,
            depth: 8,
            heads: 8,
            ffn_mult: 4,
            scene_dim: 3072,
            visual_dim: 1280,
            time_embed_dim: 256,
            rope_base: 10000.0,
            gate_velocity: true,
        }
    }

    /// A CPU-trainable size for tests and the embedded default (no scene token or visual
    /// feature: the synthetic corpus has neither).
    pub fn small() -> Self {
        Self {
            hidden: 96,
            depth: 3,
            heads: 4,
            ffn_mult: 4,
            scene_dim: 0,
            visual_dim: 0,
            time_embed_dim: 64,
            rope_base: 10000.0,
            gate_velocity: true,
        }
    }

    fn head_dim(&self) -> usize {
        self.hidden / self.heads
    }
}

/// Per-frame conditioning inputs. Shapes: `camera` [B,T,9]; `obs` (ȳ, world frame) [B,T,108];
/// `scene` [B,T,S]; `visual` [B,T,2,V].
#[derive(Clone, Debug)]
pub struct Conditioning {
    pub camera: Tensor,
    pub obs: Tensor,
    pub scene: Option<Tensor>,
    pub visual: Option<Tensor>,
}

impl Conditioning {
    pub fn to_dtype(&self, dtype: DType) -> Result<Self> {
        Ok(Self {
            camera: self.camera.to_dtype(dtype)?,
            obs: self.obs.to_dtype(dtype)?,
            scene: self.scene.as_ref().map(|t| t.to_dtype(dtype)).transpose()?,
            visual: self
                .visual
                .as_ref()
                .map(|t| t.to_dtype(dtype))
                .transpose()?,
        })
    }
}

/// Step-invariant state for one batch: see the module docs.
pub struct Prepared {
    quality_embedding: Tensor,
    /// 1 − q̃ [B,T,108], the velocity gate.
    gate: Tensor,
    blocks: Vec<BlockCache>,
    self_rope: Rope,
    frames: usize,
    /// The fused CPU path's split of the rows over the cores, with each part's RoPE table.
    parts: Option<(Parts, Vec<Rope>)>,
}

impl Prepared {
    /// How each forward's rows are split over the cores (`None`: the kernels' own threading).
    pub fn parts(&self) -> Option<&Parts> {
        self.parts.as_ref().map(|(p, _)| p)
    }
}

/// The adaLN stages of a block. Each owns three consecutive chunks of width D of the modulation
/// projection — shift, scale, gate — in this order, so the projection's 9·D outputs are
/// [shift, scale, gate] × [self-attention, cross-attention, feed-forward]; the final layer has one
/// stage of [shift, scale].
#[derive(Clone, Copy, Debug)]
enum Stage {
    SelfAttention = 0,
    CrossAttention = 1,
    FeedForward = 2,
}

impl Stage {
    fn shift(self) -> usize {
        3 * self as usize
    }
    fn gate(self) -> usize {
        3 * self as usize + 2
    }
}

/// What one block reuses across ODE steps: the cross-attention keys and values of the
/// conditioning, and on the fused path its q/k/v projections stacked for one gemm.
pub struct BlockCache {
    cross: KeyValue,
    qkv: Option<Stacked>,
}

impl BlockCache {
    /// The cache of sequences `start..start + len` of the batch (views).
    fn batch_part(&self, start: usize, len: usize) -> Result<Self> {
        let part = |t: &Tensor| t.narrow(0, start, len);
        Ok(Self {
            cross: match &self.cross {
                KeyValue::Packed(kv) => KeyValue::Packed(part(kv)?),
                KeyValue::Split { k, v } => KeyValue::Split {
                    k: part(k)?,
                    v: part(v)?,
                },
            },
            qkv: self.qkv.clone(),
        })
    }
}

/// One DiT block: adaLN-modulated RoPE self-attention, cross-attention, GeGLU.
pub struct Block {
    norm: LayerNormNoAffine,
    modulation: Linear,
    attn: Attention,
    cross: Attention,
    ff: FeedForward,
}

impl Block {
    pub fn new(cfg: &DenoiserConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden;
        Ok(Self {
            norm: LayerNormNoAffine::new(d, 1e-6, vb.device())?,
            // adaLN-Zero (Peebles & Xie 2023): the modulation starts at zero, so every gate is 0
            // and each block begins as the identity; the network grows from a residual stream
            // that carries the token embeddings unchanged.
            modulation: linear(d, 9 * d, true, InitKind::Zero, vb.pp("adaLN_modulation.1"))?,
            attn: Attention::new(d, d, cfg.heads, false, vb.pp("attn"))?,
            cross: Attention::new(d, d, cfg.heads, false, vb.pp("cross_attn"))?,
            ff: FeedForward::geglu(d, cfg.ffn_mult * d, vb.pp("ff"))?,
        })
    }

    /// The step-invariant part of this block for conditioning tokens `ctx` [B,M,D] at the
    /// frame positions `ctx_rope`.
    pub fn cache(&self, ctx: &Tensor, ctx_rope: &Rope, train: bool) -> Result<BlockCache> {
        Ok(BlockCache {
            cross: self.cross.key_value(ctx, Some(ctx_rope), train)?,
            qkv: fused::applies(ctx, train)
                .then(|| self.attn.stacked_qkv())
                .transpose()?,
        })
    }

    /// `x` [B,4T,D]; `m_act` = SiLU(m) [B,4T,D], the activated modulation input (the same for
    /// every block, so computed once per step); `rope` holds the frame positions of the 4T
    /// tokens: it rotates self-attention q and k and the cross-attention queries (the
    /// conditioning keys carry their own frame positions).
    pub fn forward(
        &self,
        x: &Tensor,
        m_act: &Tensor,
        cache: &BlockCache,
        rope: &Rope,
        train: bool,
    ) -> Result<Tensor> {
        let mods = self.modulation.forward_t(m_act, train)?; // [B,4T,9D]
        let stage = |x: &Tensor, s: Stage, f: &dyn Fn(&Tensor) -> Result<Tensor>| {
            let h = norm_modulate(&self.norm, x, &mods, s.shift(), train)?;
            gated_residual(x, &mods, s.gate(), &f(&h)?, train)
        };
        let x = stage(x, Stage::SelfAttention, &|h| {
            self.attn
                .self_attend(h, Some(rope), cache.qkv.as_ref(), train)
        })?;
        let x = stage(&x, Stage::CrossAttention, &|h| {
            self.cross.attend(h, &cache.cross, Some(rope), train)
        })?;
        stage(&x, Stage::FeedForward, &|h| self.ff.forward_t(h, train))
    }

    /// [`Self::forward`] on the fused CPU path with the rows split into `parts` (see
    /// [`crate::parts`]): `xs` and `ropes` hold each part's rows and positions, `m_act` is
    /// whole. Token parts meet once, for self-attention's keys and values; batch parts never.
    /// With token parts the modulation, which reads `m_act` alone, runs before the split as one
    /// gemm on all cores: each part would otherwise pack its 9·D × D weight itself.
    pub fn forward_parts(
        &self,
        xs: &[Tensor],
        m_act: &Tensor,
        cache: &BlockCache,
        ropes: &[Rope],
        parts: &Parts,
    ) -> Result<Vec<Tensor>> {
        if parts.whole_sequences() {
            let m_acts = parts.views(m_act)?;
            return parts.run(|i| {
                let (start, len) = parts.ranges[i];
                let cache = cache.batch_part(start, len)?;
                self.forward(&xs[i], &m_acts[i], &cache, &ropes[i], false)
            });
        }
        let mods = parts.views(&self.modulation.forward_t(m_act, false)?)?;
        let qkvs = parts.run(|i| {
            let h = norm_modulate(
                &self.norm,
                &xs[i],
                &mods[i],
                Stage::SelfAttention.shift(),
                false,
            )?;
            self.attn
                .packed_qkv(&h, Some(&ropes[i]), cache.qkv.as_ref())
        })?;
        let all = parts.join(&qkvs)?;
        parts.run(|i| {
            let (mods, qkv) = (&mods[i], &qkvs[i]);
            let stage = |x: &Tensor, s: Stage, f: &dyn Fn(&Tensor) -> Result<Tensor>| {
                let h = norm_modulate(&self.norm, x, mods, s.shift(), false)?;
                gated_residual(x, mods, s.gate(), &f(&h)?, false)
            };
            let y = self.attn.attend_packed(qkv, &all)?;
            let x = gated_residual(&xs[i], mods, Stage::SelfAttention.gate(), &y, false)?;
            let x = stage(&x, Stage::CrossAttention, &|h| {
                self.cross.attend(h, &cache.cross, Some(&ropes[i]), false)
            })?;
            stage(&x, Stage::FeedForward, &|h| self.ff.forward_t(h, false))
        })
    }
}

pub struct Denoiser {
    cfg: DenoiserConfig,
    /// f32, or bf16 on CUDA: parameters stay f32 Vars and are cast on use; norms, softmax and
    /// the returned velocity are f32.
    compute_dtype: DType,
    wrist_in: Linear,
    fingers_in: Linear,
    token_embed: Tensor,
    time_mlp: Mlp,
    quality_mlp: Mlp,
    camera_enc: Mlp,
    obs_enc: Mlp,
    scene_enc: Option<Mlp>,
    cond_embed: Tensor,
    blocks: Vec<Block>,
    final_norm: LayerNormNoAffine,
    final_modulation: Linear,
    wrist_out: Linear,
    fingers_out: Linear,
}

impl Denoiser {
    pub fn new(cfg: &DenoiserConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden;
        if !d.is_multiple_of(cfg.heads) || !cfg.head_dim().is_multiple_of(2) {
            candle_core::bail!(
                "hidden {d} must split into {} heads of even width",
                cfg.heads
            );
        }
        let blocks = (0..cfg.depth)
            .map(|i| Block::new(cfg, vb.pp(format!("blocks.{i}"))))
            .collect::<Result<_>>()?;
        let embed = candle_nn::Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            wrist_in: linear(WRIST, d, true, InitKind::Xavier, vb.pp("wrist_proj_in"))?,
            fingers_in: linear(FINGERS, d, true, InitKind::Xavier, vb.pp("fingers_proj_in"))?,
            token_embed: vb.get_with_hints((4, d), "modal_embed", embed)?,
            time_mlp: Mlp::new(
                cfg.time_embed_dim,
                d,
                d,
                true,
                InitKind::Normal(0.02),
                vb.pp("time_embed"),
            )?,
            quality_mlp: Mlp::new(1, d, d, true, InitKind::Normal(0.02), vb.pp("q_embed"))?,
            camera_enc: Mlp::new(9, d, d, false, InitKind::Xavier, vb.pp("camera_encoder"))?,
            obs_enc: Mlp::new(
                HAND_DIM + cfg.visual_dim,
                d,
                d,
                false,
                InitKind::Xavier,
                vb.pp("obs_encoder"),
            )?,
            scene_enc: if cfg.scene_dim > 0 {
                Some(Mlp::new(
                    cfg.scene_dim,
                    d,
                    d,
                    false,
                    InitKind::Xavier,
                    vb.pp("scene_encoder"),
                )?)
            } else {
                None
            },
            cond_embed: vb.get_with_hints((4, d), "cond_embed", embed)?,
            blocks,
            final_norm: LayerNormNoAffine::new(d, 1e-6, vb.device())?,
            final_modulation: linear(
                d,
                2 * d,
                true,
                InitKind::Zero,
                vb.pp("final.adaLN_modulation.1"),
            )?,
            wrist_out: linear(d, WRIST, true, InitKind::Zero, vb.pp("wrist_proj_out"))?,
            fingers_out: linear(d, FINGERS, true, InitKind::Zero, vb.pp("fingers_proj_out"))?,
            cfg: cfg.clone(),
            compute_dtype: DType::F32,
        })
    }

    pub fn config(&self) -> &DenoiserConfig {
        &self.cfg
    }

    /// Compute in `dtype` (bf16 for CUDA; f32 is the default and the only sensible CPU choice).
    pub fn with_compute_dtype(mut self, dtype: DType) -> Self {
        self.compute_dtype = dtype;
        self
    }

    /// Conditioning tokens per frame: camera, observed left hand, observed right hand, and the
    /// scene token when configured, each plus a learned type embedding → [B, k·T, D] with the
    /// frame index as RoPE position.
    fn condition_tokens(&self, c: &Conditioning, train: bool) -> Result<(Tensor, Rope)> {
        let (b, t, _) = c.camera.dims3()?;
        let hand = |h: usize| -> Result<Tensor> {
            let y = c.obs.narrow(2, h * HAND_DIM, HAND_DIM)?;
            let z = match &c.visual {
                Some(v) => Tensor::cat(&[&y, &v.narrow(2, h, 1)?.squeeze(2)?], 2)?,
                None => y,
            };
            self.obs_enc.forward_t(&z, train)
        };
        let mut parts = vec![
            self.camera_enc.forward_t(&c.camera, train)?,
            hand(0)?,
            hand(1)?,
        ];
        if let (Some(enc), Some(s)) = (&self.scene_enc, &c.scene) {
            parts.push(enc.forward_t(s, train)?);
        }
        let k = parts.len();
        let parts: Vec<Tensor> = parts
            .iter()
            .enumerate()
            .map(|(i, p)| p.broadcast_add(&self.cond_embed.get(i)?.to_dtype(p.dtype())?))
            .collect::<Result<_>>()?;
        let tokens = Tensor::stack(&parts, 2)?.reshape((b, k * t, self.cfg.hidden))?;
        let pos: Vec<f32> = (0..t)
            .flat_map(|f| std::iter::repeat_n(f as f32, k))
            .collect();
        let rope = Rope::new(
            &pos,
            self.cfg.head_dim(),
            self.cfg.rope_base,
            tokens.device(),
        )?;
        Ok((tokens, rope))
    }

    /// Everything that stays fixed while τ runs: MLP_q(q) per token, cross-attention K/V per
    /// block, RoPE tables. `quality` is q [B,T,4] = [q^L_W, q^L_F, q^R_W, q^R_F], which is exactly
    /// the q̃ of each token's channels in token order.
    pub fn prepare(&self, quality: &Tensor, cond: &Conditioning, train: bool) -> Result<Prepared> {
        let (b, t, four) = quality.dims3()?;
        if four != 4 {
            candle_core::bail!("quality must be [B, T, 4], got {:?}", quality.shape());
        }
        let quality = &quality.to_dtype(self.compute_dtype)?;
        let quality_embedding = self
            .quality_mlp
            .forward_t(&quality.reshape((b, 4 * t, 1))?, train)?;
        let (tokens, cross_rope) =
            self.condition_tokens(&cond.to_dtype(self.compute_dtype)?, train)?;
        let blocks = self
            .blocks
            .iter()
            .map(|blk| blk.cache(&tokens, &cross_rope, train))
            .collect::<Result<_>>()?;
        let pos: Vec<f32> = (0..t)
            .flat_map(|f| std::iter::repeat_n(f as f32, 4))
            .collect();
        let self_rope = Rope::new(
            &pos,
            self.cfg.head_dim(),
            self.cfg.rope_base,
            quality.device(),
        )?;
        let gate = broadcast_quality(quality)?.affine(-1.0, 1.0)?;
        let parts = match Parts::plan(b, 4 * t, rayon::current_num_threads()) {
            Some(parts) if fused::applies(&quality_embedding, train) => {
                let ropes = if parts.whole_sequences() {
                    vec![self_rope.clone(); parts.ranges.len()]
                } else {
                    parts
                        .ranges
                        .iter()
                        .map(|&(start, len)| {
                            Rope::new(
                                &pos[start..start + len],
                                self.cfg.head_dim(),
                                self.cfg.rope_base,
                                quality.device(),
                            )
                        })
                        .collect::<Result<_>>()?
                };
                Some((parts, ropes))
            }
            _ => None,
        };
        Ok(Prepared {
            quality_embedding,
            gate,
            blocks,
            self_rope,
            frames: t,
            parts,
        })
    }

    /// v_θ(x_τ, τ; c) for `x` [B,T,108] and `tau` [B] → velocity [B,T,108].
    pub fn forward_prepared(
        &self,
        x: &Tensor,
        tau: &Tensor,
        p: &Prepared,
        train: bool,
    ) -> Result<Tensor> {
        let (b, t, c) = x.dims3()?;
        if c != STATE_DIM || t != p.frames || b != p.quality_embedding.dim(0)? {
            candle_core::bail!(
                "x must be [{}, {}, {STATE_DIM}] as prepared, got {:?}",
                p.quality_embedding.dim(0)?,
                p.frames,
                x.shape()
            );
        }
        let d = self.cfg.hidden;
        let x = &x.to_dtype(self.compute_dtype)?;
        let wrist = |h: usize| {
            self.wrist_in
                .forward_t(&x.narrow(2, h * HAND_DIM, WRIST)?, train)
        };
        let fingers = |h: usize| {
            self.fingers_in
                .forward_t(&x.narrow(2, h * HAND_DIM + WRIST, FINGERS)?, train)
        };
        let tokens = Tensor::stack(&[wrist(0)?, fingers(0)?, wrist(1)?, fingers(1)?], 2)?; // [B,T,4,D]
        let time = self
            .time_mlp
            .forward_t(
                &timestep_embedding(tau, self.cfg.time_embed_dim)?.to_dtype(self.compute_dtype)?,
                train,
            )?
            .unsqueeze(1)?; // [B,1,D]
        // On the fused path one pass each, not candle's elementwise ops (which above 64 K
        // elements hand the work to a pool of their own that then spins beside the gemm's).
        let (tokens, m_act) = if fused::applies(&tokens, train) {
            (
                fused::add_cycle(&tokens.reshape((b, 4 * t, d))?, &self.token_embed)?,
                fused::silu_of_sum(&p.quality_embedding, &time)?,
            )
        } else {
            let tokens = tokens
                .broadcast_add(&self.token_embed.to_dtype(self.compute_dtype)?)?
                .reshape((b, 4 * t, d))?;
            let m = time.broadcast_add(&p.quality_embedding)?; // [B,4T,D]
            (tokens, candle_nn::ops::silu(&m)?)
        };
        let mut h = tokens;
        match &p.parts {
            Some((parts, ropes)) if !train => {
                let mut hs = parts.views(&h)?;
                for (blk, cache) in self.blocks.iter().zip(&p.blocks) {
                    hs = blk.forward_parts(&hs, &m_act, cache, ropes, parts)?;
                }
                h = parts.join(&hs)?;
            }
            _ => {
                for (blk, cache) in self.blocks.iter().zip(&p.blocks) {
                    h = blk.forward(&h, &m_act, cache, &p.self_rope, train)?;
                }
            }
        }
        let mods = self.final_modulation.forward_t(&m_act, train)?; // [B,4T,2D]: shift, scale
        let h = norm_modulate(&self.final_norm, &h, &mods, 0, train)?.reshape((b, t, 4, d))?;
        let token = |k: usize| h.narrow(2, k, 1)?.squeeze(2);
        let v = Tensor::cat(
            &[
                self.wrist_out.forward_t(&token(0)?, train)?,
                self.fingers_out.forward_t(&token(1)?, train)?,
                self.wrist_out.forward_t(&token(2)?, train)?,
                self.fingers_out.forward_t(&token(3)?, train)?,
            ],
            2,
        )?;
        let v = if self.cfg.gate_velocity {
            (v * &p.gate)?
        } else {
            v
        };
        v.to_dtype(DType::F32)
    }

    /// Quality-aware sampling (paper Sec. 3.3, "Quality-aware inference initialization"):
    /// x₀ = q̃ ⊙ ȳ + (1 − q̃) ⊙ ε (eq. qs_init), then deterministic Euler over τ ∈ [0, 1] in
    /// `steps` steps, with all step-invariant work prepared once.
    pub fn sample(
        &self,
        y_bar: &Tensor,
        quality: &Tensor,
        cond: &Conditioning,
        eps: &Tensor,
        steps: usize,
    ) -> Result<Tensor> {
        let p = self.prepare(quality, cond, false)?;
        let x0 = quality_aware_init(y_bar, eps, &broadcast_quality(quality)?)?;
        let (b, dev) = (y_bar.dim(0)?, y_bar.device().clone());
        euler_solve(&x0, steps, |x, tau| {
            self.forward_prepared(x, &Tensor::full(tau as f32, b, &dev)?, &p, false)
        })
    }

    /// One-shot forward (training): `prepare` then `forward_prepared`.
    pub fn forward(
        &self,
        x: &Tensor,
        tau: &Tensor,
        quality: &Tensor,
        cond: &Conditioning,
        train: bool,
    ) -> Result<Tensor> {
        let p = self.prepare(quality, cond, train)?;
        self.forward_prepared(x, tau, &p, train)
    }
}
