//! Shared building blocks. Every layer takes `train`: the training path uses only composed,
//! differentiable ops; the inference path uses candle's fused kernels, which have **no
//! backward** (`softmax_last_dim`, `ops::layer_norm`, `rotary_emb::rope` — see
//! `shared/specs/candle.md` §1) and, on CPU f32, the one-pass kernels of [`crate::fused`]. Guard
//! tests check that both paths agree to 1e-5.

use crate::fused::{self, RopeTable};
use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use std::borrow::Cow;
use std::sync::Arc;

/// How a Linear's weight starts.
#[derive(Clone, Copy, Debug)]
pub enum InitKind {
    /// Xavier/Glorot uniform with zero bias (DiT's `initialize_weights`).
    Xavier,
    /// N(0, std²) weight, zero bias (DiT's timestep MLP uses std 0.02).
    Normal(f64),
    /// All zeros: adaLN-Zero modulation and output layers.
    Zero,
}

/// A Linear whose parameters stay f32 Vars and are cast to the input's dtype on use, so the
/// same model computes in f32 or, on CUDA, in bf16 (`to_dtype` is differentiable; there is no
/// autocast in candle, `shared/specs/candle.md` §4).
#[derive(Clone, Debug)]
pub struct Linear {
    inner: candle_nn::Linear,
}

/// Weights that cannot change — they track no gradient, being neither Vars nor computed from
/// one, as when loaded for inference ([`frozen`]) — are stored transposed: the weight is a view
/// of a contiguous Wᵀ [in, out], the layout the gemm reads in place
/// ([`fused::linear_transposed`]) instead of repacking W on every call. A model built on Vars
/// (training) keeps W as it is, so nothing goes stale when an optimiser steps. (A `detach()`ed
/// Var shares its storage: never build layers on one.)
fn inference_layout(w: Tensor) -> Result<Tensor> {
    if w.track_op() || w.dtype() != DType::F32 || w.rank() != 2 {
        return Ok(w);
    }
    w.t()?.contiguous()?.t()
}

/// Wᵀ, contiguous, when `w` is stored in the inference layout.
fn stored_transposed(w: &Tensor) -> Result<Option<Tensor>> {
    if w.rank() != 2 || w.is_contiguous() {
        return Ok(None);
    }
    let wt = w.t()?;
    Ok(wt.is_contiguous().then_some(wt))
}

/// x·Wᵀ + b by the fused kernel, reading `w` in whichever layout it is stored.
fn fused_linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    match stored_transposed(w)? {
        Some(wt) => fused::linear_transposed(x, &wt, b),
        None => fused::linear(x, w, b),
    }
}

/// A VarBuilder over copies of `vm`'s variables that track no gradient: layers built on it are
/// for inference only and store their weights in the inference layout.
pub fn frozen(vm: &candle_nn::VarMap, dev: &Device) -> Result<VarBuilder<'static>> {
    let data = vm
        .data()
        .lock()
        .expect("a VarMap's lock is never poisoned here");
    let tensors = data
        .iter()
        .map(|(name, var)| Ok((name.clone(), var.as_tensor().copy()?.detach())))
        .collect::<Result<std::collections::HashMap<_, _>>>()?;
    Ok(VarBuilder::from_tensors(tensors, DType::F32, dev))
}

impl Linear {
    fn new(weight: Tensor, bias: Option<Tensor>) -> Result<Self> {
        Ok(Self {
            inner: candle_nn::Linear::new(inference_layout(weight)?, bias),
        })
    }

    /// From stored tensors whose names are not `weight`/`bias` (PyTorch's fused attention
    /// `in_proj_weight`/`in_proj_bias`).
    pub fn from_parts(weight: Tensor, bias: Option<Tensor>) -> Result<Self> {
        Self::new(weight, bias)
    }

    fn is_frozen(&self) -> bool {
        !self.inner.weight().track_op()
    }

    /// x·Wᵀ + b; at inference on CPU f32 one gemm into the bias ([`fused::linear`]).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if fused::applies(x, train) && self.inner.weight().dtype() == DType::F32 {
            return fused_linear(x, self.inner.weight(), self.inner.bias());
        }
        self.forward(x)
    }
}

/// The composed, differentiable path (training, CUDA, bf16).
impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.inner.weight().dtype() == x.dtype() {
            return self.inner.forward(x);
        }
        let w = self.inner.weight().to_dtype(x.dtype())?;
        let b = self
            .inner
            .bias()
            .map(|b| b.to_dtype(x.dtype()))
            .transpose()?;
        candle_nn::Linear::new(w, b).forward(x)
    }
}

/// A Linear under PyTorch names (`weight` [out, in], `bias` [out]) with an explicit init.
pub fn linear(
    in_dim: usize,
    out_dim: usize,
    bias: bool,
    init: InitKind,
    vb: VarBuilder,
) -> Result<Linear> {
    let winit = match init {
        InitKind::Xavier => {
            let bound = (6.0 / (in_dim + out_dim) as f64).sqrt();
            Init::Uniform {
                lo: -bound,
                up: bound,
            }
        }
        InitKind::Normal(std) => Init::Randn {
            mean: 0.0,
            stdev: std,
        },
        InitKind::Zero => Init::Const(0.0),
    };
    let w = vb.get_with_hints((out_dim, in_dim), "weight", winit)?;
    let b = if bias {
        Some(vb.get_with_hints(out_dim, "bias", Init::Const(0.0))?)
    } else {
        None
    };
    Linear::new(w, b)
}

/// LayerNorm without affine parameters (no Vars at all, unlike `candle_nn::layer_norm` with
/// `affine: false`, which still creates a trainable weight).
#[derive(Clone, Debug)]
pub struct LayerNormNoAffine {
    ones: Tensor,
    zeros: Tensor,
    eps: f64,
}

impl LayerNormNoAffine {
    pub fn new(dim: usize, eps: f64, device: &Device) -> Result<Self> {
        Ok(Self {
            ones: Tensor::ones(dim, DType::F32, device)?,
            zeros: Tensor::zeros(dim, DType::F32, device)?,
            eps,
        })
    }

    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// Normalises in f32 whatever the compute dtype (norms stay in full precision).
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let dtype = x.dtype();
        let x = &x.to_dtype(DType::F32)?;
        let y = if train {
            let mean = x.mean_keepdim(D::Minus1)?;
            let xc = x.broadcast_sub(&mean)?;
            let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
            xc.broadcast_div(&(var + self.eps)?.sqrt()?)?
        } else {
            candle_nn::ops::layer_norm(&x.contiguous()?, &self.ones, &self.zeros, self.eps as f32)?
        };
        y.to_dtype(dtype)
    }
}

/// A LayerNorm with a learned scale and shift (PyTorch `nn.LayerNorm`), composed on both paths
/// (the fused op would cut the gradient to its affine parameters).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    norm: LayerNormNoAffine,
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm: LayerNormNoAffine::new(dim, 1e-5, vb.device())?,
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
        })
    }

    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if fused::applies(x, train) {
            return fused::layer_norm(x, &self.weight, &self.bias, self.norm.eps);
        }
        self.norm
            .forward(x, true)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

/// adaLN modulation h·(1 + scale) + shift.
pub fn modulate(h: &Tensor, shift: &Tensor, scale: &Tensor) -> Result<Tensor> {
    h.broadcast_mul(&(scale + 1.0)?)?.broadcast_add(shift)
}

/// Chunk `i` (width `d`) of the last axis of `mods`.
pub fn chunk(mods: &Tensor, i: usize, d: usize) -> Result<Tensor> {
    mods.narrow(D::Minus1, i * d, d)
}

/// LayerNorm(x)·(1 + scale) + shift with shift = chunk `shift` of `mods`, scale the next chunk.
pub fn norm_modulate(
    norm: &LayerNormNoAffine,
    x: &Tensor,
    mods: &Tensor,
    shift: usize,
    train: bool,
) -> Result<Tensor> {
    if fused::applies(x, train) {
        return fused::norm_modulate(x, mods, shift, norm.eps());
    }
    let d = x.dim(D::Minus1)?;
    modulate(
        &norm.forward(x, train)?,
        &chunk(mods, shift, d)?,
        &chunk(mods, shift + 1, d)?,
    )
}

/// x + gate ⊙ y with gate = chunk `gate` of `mods` (adaLN-Zero residual).
pub fn gated_residual(
    x: &Tensor,
    mods: &Tensor,
    gate: usize,
    y: &Tensor,
    train: bool,
) -> Result<Tensor> {
    if fused::applies(x, train) {
        return fused::gated_residual(x, mods, gate, y);
    }
    x + chunk(mods, gate, x.dim(D::Minus1)?)?.mul(y)?
}

/// Sinusoidal embedding of τ ∈ [0, 1] (×1000, FLUX/DiT convention): [cos, sin] of
/// 1000τ·exp(−ln(10⁴)·k/half), k < half; `tau` [B] → [B, dim].
pub fn timestep_embedding(tau: &Tensor, dim: usize) -> Result<Tensor> {
    let half = dim / 2;
    let freqs: Vec<f32> = (0..half)
        .map(|k| (-(10000f64.ln()) * k as f64 / half as f64).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), tau.device())?;
    let args = (tau.unsqueeze(1)? * 1000.0)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.cos()?, args.sin()?], 1)
}

/// Precomputed rotary tables (half-split "rotate-half" convention) for a list of positions, as
/// tensors for the composed path and as rows for the fused kernels.
#[derive(Clone, Debug)]
pub struct Rope {
    cos: Tensor,
    sin: Tensor,
    table: Arc<RopeTable>,
}

impl Rope {
    /// `positions` (one per token) → cos/sin [N, head_dim/2] with θ_i = base^(−2i/head_dim).
    pub fn new(positions: &[f32], head_dim: usize, base: f64, device: &Device) -> Result<Self> {
        Self::partial(positions, head_dim, head_dim, base, device)
    }

    /// Rotary embedding of the first `rotary_dim` channels of each head of width `head_dim`
    /// (θ_i = base^(−2i/rotary_dim)); the other channels pass through.
    pub fn partial(
        positions: &[f32],
        rotary_dim: usize,
        head_dim: usize,
        base: f64,
        device: &Device,
    ) -> Result<Self> {
        let inv_freq: Vec<f32> = (0..rotary_dim / 2)
            .map(|i| base.powf(-2.0 * i as f64 / rotary_dim as f64) as f32)
            .collect();
        Self::with_frequencies(positions, &inv_freq, head_dim, device)
    }

    /// From the angular frequencies θ_i of the first `2·θ.len()` channels of each head (for a
    /// port that must round them as its reference does).
    pub fn with_frequencies(
        positions: &[f32],
        inv_freq: &[f32],
        head_dim: usize,
        device: &Device,
    ) -> Result<Self> {
        let half = inv_freq.len();
        let mut angles = Vec::with_capacity(positions.len() * half);
        for &p in positions {
            angles.extend(inv_freq.iter().map(|&f| p * f));
        }
        let table = RopeTable {
            cos: angles.iter().map(|a| a.cos()).collect(),
            sin: angles.iter().map(|a| a.sin()).collect(),
            half,
            head_dim,
        };
        let n = positions.len();
        Ok(Self {
            cos: Tensor::from_slice(&table.cos, (n, half), device)?,
            sin: Tensor::from_slice(&table.sin, (n, half), device)?,
            table: Arc::new(table),
        })
    }

    pub fn table(&self) -> &RopeTable {
        &self.table
    }

    /// Rotate q or k, [B, H, N, head_dim].
    pub fn apply(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let rotary = 2 * self.table.half;
        let head_dim = x.dim(D::Minus1)?;
        if rotary < head_dim {
            let rotated = self.apply(&x.narrow(D::Minus1, 0, rotary)?, train)?;
            let rest = x.narrow(D::Minus1, rotary, head_dim - rotary)?;
            return Tensor::cat(&[rotated, rest], D::Minus1);
        }
        let x = x.contiguous()?;
        let (cos, sin) = (self.cos.to_dtype(x.dtype())?, self.sin.to_dtype(x.dtype())?);
        if train {
            candle_nn::rotary_emb::rope_slow(&x, &cos, &sin)
        } else {
            candle_nn::rotary_emb::rope(&x, &cos, &sin)
        }
    }
}

/// Multi-head attention with bias-free `to_q/to_k/to_v/to_out` and optional RoPE on q and k.
/// Self-attention passes the same tokens as context; cross-attention passes the conditioning.
#[derive(Clone, Debug)]
pub struct Attention {
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    heads: usize,
    /// The stacked projections of frozen weights, made once (see `inference_layout`).
    qkv: std::sync::OnceLock<Stacked>,
    kv: std::sync::OnceLock<Stacked>,
}

/// Keys and values of a context, computed once and reused (hoisted out of the ODE loop): split
/// into heads [B, H, M, d] for the composed path, or packed rows [B, M, 2·H·d] = [k | v] for
/// the fused one.
#[derive(Clone, Debug)]
pub enum KeyValue {
    Split { k: Tensor, v: Tensor },
    Packed(Tensor),
}

/// Weights `[w_1; w_2; …]` stacked along the output axis, with their biases: one gemm computes
/// several projections of the same input ([`fused::linear`] then reads each part in place).
#[derive(Clone, Debug)]
pub struct Stacked {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Stacked {
    pub fn new(parts: &[&Linear]) -> Result<Self> {
        let biases: Option<Vec<&Tensor>> = parts.iter().map(|l| l.inner.bias()).collect();
        let mut wts = Vec::with_capacity(parts.len());
        for l in parts {
            match stored_transposed(l.inner.weight())? {
                Some(wt) => wts.push(wt),
                None => break,
            }
        }
        let weight = if wts.len() == parts.len() {
            // Stacked along the output axis in the inference layout as well.
            Tensor::cat(&wts, 1)?.t()?
        } else {
            let weights: Vec<&Tensor> = parts.iter().map(|l| l.inner.weight()).collect();
            Tensor::cat(&weights, 0)?
        };
        Ok(Self {
            weight,
            bias: biases.map(|b| Tensor::cat(&b, 0)).transpose()?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        fused_linear(x, &self.weight, self.bias.as_ref())
    }
}

impl Attention {
    pub fn new(
        dim: usize,
        ctx_dim: usize,
        heads: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            to_q: linear(dim, dim, bias, InitKind::Xavier, vb.pp("to_q"))?,
            to_k: linear(ctx_dim, dim, bias, InitKind::Xavier, vb.pp("to_k"))?,
            to_v: linear(ctx_dim, dim, bias, InitKind::Xavier, vb.pp("to_v"))?,
            to_out: linear(dim, dim, bias, InitKind::Xavier, vb.pp("to_out"))?,
            heads,
            qkv: Default::default(),
            kv: Default::default(),
        })
    }

    /// `parts` stacked: kept in `cache` when their weights are frozen, else built anew (a
    /// copy, so it never goes stale when training changes the weights).
    fn stacked<'a>(
        cache: &'a std::sync::OnceLock<Stacked>,
        parts: &[&Linear],
    ) -> Result<Cow<'a, Stacked>> {
        if let Some(s) = cache.get() {
            return Ok(Cow::Borrowed(s));
        }
        let s = Stacked::new(parts)?;
        if !parts.iter().all(|l| l.is_frozen()) {
            return Ok(Cow::Owned(s));
        }
        Ok(Cow::Borrowed(cache.get_or_init(|| s)))
    }

    /// [B, N, D] → [B, H, N, D/H].
    fn split(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        x.reshape((b, n, self.heads, d / self.heads))?
            .transpose(1, 2)?
            .contiguous()
    }

    /// The q, k and v projections stacked for one-gemm self-attention at inference. Build it
    /// once per solve ([`crate::Denoiser::prepare`]) or per forward: it copies the weights, so
    /// it never goes stale when training changes them (frozen weights: made once, kept).
    pub fn stacked_qkv(&self) -> Result<Stacked> {
        Ok(Self::stacked(&self.qkv, &[&self.to_q, &self.to_k, &self.to_v])?.into_owned())
    }

    pub fn key_value(&self, ctx: &Tensor, rope: Option<&Rope>, train: bool) -> Result<KeyValue> {
        if fused::applies(ctx, train) {
            let kv = Self::stacked(&self.kv, &[&self.to_k, &self.to_v])?.forward(ctx)?;
            return Ok(KeyValue::Packed(match rope {
                Some(r) => fused::rope_rows(&kv, r.table(), self.heads)?,
                None => kv,
            }));
        }
        let mut k = self.split(&self.to_k.forward(ctx)?)?;
        if let Some(r) = rope {
            k = r.apply(&k, train)?;
        }
        Ok(KeyValue::Split {
            k,
            v: self.split(&self.to_v.forward(ctx)?)?,
        })
    }

    /// softmax(q kᵀ/√d) v over precomputed keys and values.
    pub fn attend(
        &self,
        x: &Tensor,
        kv: &KeyValue,
        rope: Option<&Rope>,
        train: bool,
    ) -> Result<Tensor> {
        let (k, v) = match kv {
            KeyValue::Packed(kv) if fused::applies(x, train) => {
                let mut q = self.to_q.forward_t(x, false)?;
                if let Some(r) = rope {
                    q = fused::rope_rows(&q, r.table(), self.heads)?;
                }
                let out = fused::cross_attention(&q, kv, self.heads)?;
                return self.to_out.forward_t(&out, false);
            }
            KeyValue::Packed(_) => {
                candle_core::bail!("keys and values were prepared for the fused inference path")
            }
            KeyValue::Split { k, v } => (k, v),
        };
        let (b, n, d) = x.dims3()?;
        let mut q = self.split(&self.to_q.forward(x)?)?;
        if let Some(r) = rope {
            q = r.apply(&q, train)?;
        }
        let scale = 1.0 / ((d / self.heads) as f64).sqrt();
        // Scores and softmax in f32 whatever the compute dtype.
        let scores = (q.matmul(&k.t()?)? * scale)?.to_dtype(DType::F32)?;
        let p = if train {
            candle_nn::ops::softmax(&scores, D::Minus1)?
        } else {
            candle_nn::ops::softmax_last_dim(&scores)?
        }
        .to_dtype(q.dtype())?;
        let out = p.matmul(v)?.transpose(1, 2)?.reshape((b, n, d))?;
        self.to_out.forward(&out)
    }

    /// Self-attention of `x` with one RoPE table for q and k. At inference on CPU f32 it is one
    /// gemm for q, k, v (`qkv`, or stacked here when `None`), one RoPE pass and the fused kernel.
    pub fn self_attend(
        &self,
        x: &Tensor,
        rope: Option<&Rope>,
        qkv: Option<&Stacked>,
        train: bool,
    ) -> Result<Tensor> {
        if !fused::applies(x, train) {
            return self.forward(x, x, rope, rope, train);
        }
        let packed = self.packed_qkv(x, rope, qkv)?;
        self.attend_packed(&packed, &packed)
    }

    /// Fused path: the [q | k | v] rows [B, N, 3D] of `x` for self-attention, q and k rotated
    /// by `rope` (the positions of `x`'s rows), in one gemm (`qkv`, or stacked here when `None`)
    /// and one RoPE pass.
    pub fn packed_qkv(
        &self,
        x: &Tensor,
        rope: Option<&Rope>,
        qkv: Option<&Stacked>,
    ) -> Result<Tensor> {
        let qkv = match qkv {
            Some(s) => Cow::Borrowed(s),
            None => Self::stacked(&self.qkv, &[&self.to_q, &self.to_k, &self.to_v])?,
        };
        let packed = qkv.forward(x)?;
        match rope {
            Some(r) => fused::rope_rows(&packed, r.table(), 2 * self.heads),
            None => Ok(packed),
        }
    }

    /// Fused path: the queries of `rows` against the keys and values of `all` (both from
    /// [`Self::packed_qkv`]; `rows` may be a part of `all`'s tokens), projected out.
    pub fn attend_packed(&self, rows: &Tensor, all: &Tensor) -> Result<Tensor> {
        self.to_out
            .forward_t(&fused::self_attention(rows, all, self.heads)?, false)
    }

    pub fn forward(
        &self,
        x: &Tensor,
        ctx: &Tensor,
        q_rope: Option<&Rope>,
        k_rope: Option<&Rope>,
        train: bool,
    ) -> Result<Tensor> {
        let kv = self.key_value(ctx, k_rope, train)?;
        self.attend(x, &kv, q_rope, train)
    }
}

/// Feed-forward block: GeGLU (`proj` → chunk → a·gelu(b) → `out`, Shazeer 2020) or a plain
/// GELU MLP (`linear1` → gelu → `linear2`).
#[derive(Clone, Debug)]
pub enum FeedForward {
    GeGlu { proj: Linear, out: Linear },
    Gelu { linear1: Linear, linear2: Linear },
}

impl FeedForward {
    pub fn geglu(dim: usize, inner: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self::GeGlu {
            proj: linear(dim, 2 * inner, true, InitKind::Xavier, vb.pp("proj"))?,
            out: linear(inner, dim, true, InitKind::Xavier, vb.pp("out"))?,
        })
    }

    pub fn gelu(dim: usize, inner: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self::Gelu {
            linear1: linear(dim, inner, true, InitKind::Xavier, vb.pp("linear1"))?,
            linear2: linear(inner, dim, true, InitKind::Xavier, vb.pp("linear2"))?,
        })
    }
}

impl FeedForward {
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !fused::applies(x, train) {
            return self.forward(x);
        }
        match self {
            Self::GeGlu { proj, out } => {
                out.forward_t(&fused::geglu(&proj.forward_t(x, false)?)?, false)
            }
            Self::Gelu { linear1, linear2 } => {
                linear2.forward_t(&fused::gelu(&linear1.forward_t(x, false)?)?, false)
            }
        }
    }
}

impl Module for FeedForward {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Self::GeGlu { proj, out } => {
                let h = proj.forward(x)?;
                let chunks = h.chunk(2, D::Minus1)?;
                out.forward(&(&chunks[0] * chunks[1].gelu_erf()?)?)
            }
            Self::Gelu { linear1, linear2 } => linear2.forward(&linear1.forward(x)?.gelu_erf()?),
        }
    }
}

/// Linear → activation → Linear, the shape of every small embedding MLP here.
#[derive(Clone, Debug)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
    silu: bool,
}

impl Mlp {
    /// `silu`: SiLU between the layers (timestep/quality MLPs); otherwise exact GELU.
    pub fn new(
        in_dim: usize,
        hidden: usize,
        out_dim: usize,
        silu: bool,
        init: InitKind,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            fc1: linear(in_dim, hidden, true, init, vb.pp("0"))?,
            fc2: linear(hidden, out_dim, true, init, vb.pp("2"))?,
            silu,
        })
    }
}

impl Mlp {
    /// From two Linears whose names do not follow `.0`/`.2` (a norm in front shifts them).
    pub fn from_parts(fc1: Linear, fc2: Linear, silu: bool) -> Self {
        Self { fc1, fc2, silu }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let h = self.fc1.forward_t(x, train)?;
        let h = if self.silu {
            candle_nn::ops::silu(&h)?
        } else if fused::applies(&h, train) {
            fused::gelu(&h)?
        } else {
            h.gelu_erf()?
        };
        self.fc2.forward_t(&h, train)
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_t(x, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        crate::train::max_abs(&(a - b).unwrap()).unwrap()
    }

    /// Frozen weights are stored as Wᵀ and read in place; Vars keep W; both give x·Wᵀ + b,
    /// alone and stacked.
    #[test]
    fn frozen_weights_take_the_transposed_layout_and_compute_the_same() {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let vars = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let build = |vb: VarBuilder| {
            let p = |n: &str| linear(24, 40, true, InitKind::Xavier, vb.pp(n)).unwrap();
            (p("a"), p("b"))
        };
        let (a, b) = build(vars);
        for (_, v) in vm.data().lock().unwrap().iter() {
            let t = v.as_tensor();
            v.set(
                &(t + crate::seeded::randn(&mut stablehand_rng::Rng::new(3), t.dims(), &dev)
                    .unwrap())
                .unwrap(),
            )
            .unwrap();
        }
        let (fa, fb) = build(frozen(&vm, &dev).unwrap());
        assert!(stored_transposed(a.inner.weight()).unwrap().is_none());
        assert!(stored_transposed(fa.inner.weight()).unwrap().is_some());
        let x = crate::seeded::randn(&mut stablehand_rng::Rng::new(4), &[2, 5, 24], &dev).unwrap();
        let reference = |l: &Linear| {
            x.broadcast_matmul(&l.inner.weight().t().unwrap())
                .unwrap()
                .broadcast_add(l.inner.bias().unwrap())
                .unwrap()
        };
        for (v, f) in [(&a, &fa), (&b, &fb)] {
            let want = reference(v);
            assert!(max_diff(&f.forward_t(&x, false).unwrap(), &want) < 1e-5);
            assert!(max_diff(&f.forward_t(&x, true).unwrap(), &want) < 1e-5);
            assert!(max_diff(&v.forward_t(&x, false).unwrap(), &want) < 1e-5);
        }
        let stacked = Stacked::new(&[&fa, &fb]).unwrap();
        assert!(stored_transposed(&stacked.weight).unwrap().is_some());
        let want = Tensor::cat(&[reference(&a), reference(&b)], 2).unwrap();
        assert!(max_diff(&stacked.forward(&x).unwrap(), &want) < 1e-5);
    }

    #[test]
    fn fused_and_composed_paths_agree() {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let x = Tensor::randn(0f32, 1.0, (2, 12, 32), &dev).unwrap();
        let ln = LayerNormNoAffine::new(32, 1e-5, &dev).unwrap();
        assert!(
            max_diff(
                &ln.forward(&x, true).unwrap(),
                &ln.forward(&x, false).unwrap()
            ) < 1e-5
        );
        let attn = Attention::new(32, 32, 4, false, vb.pp("a")).unwrap();
        let pos: Vec<f32> = (0..12).map(|i| (i / 4) as f32).collect();
        let rope = Rope::new(&pos, 8, 10000.0, &dev).unwrap();
        let a = attn
            .forward(&x, &x, Some(&rope), Some(&rope), true)
            .unwrap();
        let b = attn
            .forward(&x, &x, Some(&rope), Some(&rope), false)
            .unwrap();
        assert!(max_diff(&a, &b) < 1e-5);
    }

    #[test]
    fn rope_is_relative() {
        // Scores under RoPE depend only on the position difference.
        let dev = Device::Cpu;
        let q = Tensor::randn(0f32, 1.0, (1, 1, 1, 8), &dev).unwrap();
        let k = Tensor::randn(0f32, 1.0, (1, 1, 1, 8), &dev).unwrap();
        let score = |pq: f32, pk: f32| {
            let (rq, rk) = (
                Rope::new(&[pq], 8, 100.0, &dev).unwrap(),
                Rope::new(&[pk], 8, 100.0, &dev).unwrap(),
            );
            rq.apply(&q, true)
                .unwrap()
                .matmul(&rk.apply(&k, true).unwrap().t().unwrap())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()[0]
        };
        assert!((score(3.0, 1.0) - score(7.0, 5.0)).abs() < 1e-4);
        assert!((score(3.0, 1.0) - score(3.0, 2.0)).abs() > 1e-4);
    }

    #[test]
    fn timestep_embedding_is_cos_then_sin() {
        let t = Tensor::new(&[0f32], &Device::Cpu).unwrap();
        let e = timestep_embedding(&t, 8).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(e[0], vec![1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
    }
}
