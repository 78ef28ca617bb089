//! Fused CPU inference kernels: each is one pass over its data, multi-threaded over rows, on
//! contiguous f32, with no materialised intermediates. They have **no backward**: the training
//! path keeps candle's composed ops, and tests hold every kernel to its composed form (1e-5).
//! [`applies`] says when a tensor may take them (CPU, f32, inference); elsewhere the callers fall
//! back to the composed ops, so CUDA and bf16 keep working unchanged.
//!
//! What is fused (see `core/nets/README.md` for the profile that chose them):
//! - [`linear`]: x·Wᵀ + b as one gemm into a bias-filled output, W read in place (no transpose
//!   copy, no separate serial bias pass).
//! - [`norm_modulate`]: LayerNorm (no affine) then adaLN h·(1 + scale) + shift, reading shift and
//!   scale straight out of the modulation projection (no chunk copies).
//! - [`gated_residual`]: x + gate ⊙ y, the adaLN-Zero residual.
//! - [`geglu`]: a · GELU(b) of the two halves of the projection; [`gelu`] alone.
//! - [`rope_rows`]: rotary embedding of q and k in their packed token-major rows.
//! - [`self_attention`], [`cross_attention`]: softmax(q kᵀ/√d) v per head and block of queries,
//!   reading q, k and v from packed token-major rows through strides and writing each head's
//!   output in place, so neither the head split nor the merge back is ever copied.
//! - [`add`], [`add_cycle`], [`silu_of_sum`]: rows plus the rows of a second tensor (of one
//!   shape, cycling token-type embeddings, one row per sequence then SiLU), which candle's
//!   elementwise ops would hand to a thread pool of their own.
//!
//! [`serial`] runs every kernel on the calling thread, for callers that already run one task
//! per core ([`crate::parts`]).

use crate::simd;
use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor, bail,
};
use gemm::Parallelism;
use rayon::prelude::*;

/// Whether `t` may take the fused kernels: CPU f32 at inference.
pub fn applies(t: &Tensor, train: bool) -> bool {
    !train && t.device().is_cpu() && t.dtype() == DType::F32
}

fn f32s<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        bail!("fused {what}: f32 input required")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("fused {what}: contiguous input required"),
    }
}

/// The width of the rows a kernel works on: the last axis, which must exist and be non-empty
/// (an error, not a division by zero, for a scalar or an empty axis).
fn width(l: &Layout, what: &str) -> Result<usize> {
    match l.dims().last() {
        Some(&w) if w > 0 => Ok(w),
        _ => bail!(
            "fused {what}: needs a non-empty last axis, got {:?}",
            l.dims()
        ),
    }
}

/// How many consecutive rows of x each modulation row serves; 0 when they do not divide.
fn repeat(x_rows: usize, mod_rows: usize) -> usize {
    if mod_rows == 0 || !x_rows.is_multiple_of(mod_rows) {
        0
    } else {
        x_rows / mod_rows
    }
}

/// `l`'s shape with its last axis (which [`width`] checked exists) replaced by `w`.
fn with_width(l: &Layout, w: usize) -> Shape {
    let mut dims = l.dims().to_vec();
    if let Some(last) = dims.last_mut() {
        *last = w;
    }
    Shape::from(dims)
}

/// A raw output pointer shared by tasks that write disjoint parts of one buffer.
#[derive(Clone, Copy)]
struct Out(*mut f32);
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

/// Below this many output floats a kernel runs on the calling thread: a fork-join costs more
/// than the work (the quality network's tensors are ~77 K floats, the DiT's ~300 K–3 M).
const PARALLEL_MIN: usize = 1 << 16;

thread_local! {
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// `f()` with every kernel of this module on the calling thread: for callers that already run
/// one task per core (the denoiser's row parts, [`crate::parts`]), where a kernel's own
/// fork-join would only hand work between cores that are both busy.
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.set(self.0);
        }
    }
    let _restore = Restore(SERIAL.replace(true));
    f()
}

fn in_serial() -> bool {
    SERIAL.get()
}

/// `f(row index, output row)` for every row of `out` (rows of `width`), in parallel when the
/// work is large enough.
fn for_rows(out: &mut [f32], width: usize, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if out.len() < PARALLEL_MIN || in_serial() {
        out.chunks_mut(width).enumerate().for_each(|(i, o)| f(i, o));
    } else {
        out.par_chunks_mut(width)
            .enumerate()
            .for_each(|(i, o)| f(i, o));
    }
}

fn threads(rows: usize) -> Parallelism {
    let n = rayon::current_num_threads();
    if n > 1 && rows >= 16 && !in_serial() {
        Parallelism::Rayon(n)
    } else {
        Parallelism::None
    }
}

/// dst[m×n] (row stride `dst_rs`) = lhs[m×k] · rhs[k×n] (+ dst when `accumulate`), any strides.
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: (*const f32, usize, usize),
    rhs: (*const f32, usize, usize),
    par: Parallelism,
) {
    // SAFETY: every caller passes pointers into buffers of at least the strided extents given,
    // and `dst` does not alias `lhs` or `rhs`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            lhs.0,
            lhs.2 as isize,
            lhs.1 as isize,
            rhs.0,
            rhs.2 as isize,
            rhs.1 as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

/// `f(0)` and `f(1)` on the two cores at once, concatenated along dim 0: for the two hands'
/// independent sequences, whose many small kernels would otherwise pay a fork-join apiece.
pub fn both_halves(f: impl Fn(usize) -> Result<Tensor> + Sync) -> Result<Tensor> {
    let (a, b) = rayon::join(|| f(0), || f(1));
    Tensor::cat(&[a?, b?], 0)
}

/// `x·Wᵀ + b` with the weight as stored, [out, in], or pre-transposed, Wᵀ = [in, out].
struct LinearOp {
    transposed: bool,
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "fused-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (
            f32s(s1, l1, "linear")?,
            f32s(s2, l2, "linear")?,
            f32s(s3, l3, "linear")?,
        );
        let (rows_w, cols_w) = l2.shape().dims2()?;
        let (out_dim, in_dim) = if self.transposed {
            (cols_w, rows_w)
        } else {
            (rows_w, cols_w)
        };
        if width(l1, "linear")? != in_dim || b.len() != out_dim {
            bail!(
                "fused linear: {:?} · {:?}{} + {:?}",
                l1.dims(),
                l2.dims(),
                if self.transposed { "" } else { "ᵀ" },
                l3.dims()
            );
        }
        let rows = x.len() / in_dim;
        let mut y: Vec<f32> = Vec::with_capacity(rows * out_dim);
        for _ in 0..rows {
            y.extend_from_slice(b);
        }
        // rhs(k, n) = W[n, k]: row stride 1 and column stride `in_dim` as stored, or row
        // stride `out_dim` and column stride 1 when pre-transposed.
        let rhs = if self.transposed {
            (w.as_ptr(), out_dim, 1)
        } else {
            (w.as_ptr(), 1, in_dim)
        };
        matmul(
            (rows, out_dim, in_dim),
            y.as_mut_ptr(),
            out_dim,
            true,
            (x.as_ptr(), in_dim, 1),
            rhs,
            threads(rows),
        );
        Ok((CpuStorage::F32(y), with_width(l1, out_dim)))
    }
}

fn linear_op(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, transposed: bool) -> Result<Tensor> {
    let zeros;
    let bias = match bias {
        Some(b) => b,
        None => {
            zeros = Tensor::zeros(w.dim(usize::from(transposed))?, DType::F32, w.device())?;
            &zeros
        }
    };
    x.contiguous()?
        .apply_op3_no_bwd(&w.contiguous()?, bias, &LinearOp { transposed })
}

/// x·Wᵀ + b for `x` [.., in], `weight` [out, in], `bias` [out] (zeros when `None`).
pub fn linear(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    linear_op(x, weight, bias, false)
}

/// x·Wᵀ + b for `weight_t` = Wᵀ [in, out] (contiguous): for weights that never change (see
/// `layers::inference_layout`). The gemm still packs the weight panels it reuses: reading them
/// in place (raising the gemm's packing threshold) ran the paper-size solve at 0.6 of the
/// matmul peak, packing at 0.9 or more.
pub fn linear_transposed(x: &Tensor, weight_t: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    linear_op(x, weight_t, bias, true)
}

/// Shift and scale of adaLN stage `stage` are chunks `3·stage` and `3·stage + 1` of the
/// modulation row; its gate is chunk `3·stage + 2` (see `denoiser::Stage`).
struct NormModulateOp {
    chunk: usize,
    eps: f32,
}

impl CustomOp2 for NormModulateOp {
    fn name(&self) -> &'static str {
        "fused-norm-modulate"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, mods) = (
            f32s(s1, l1, "norm-modulate")?,
            f32s(s2, l2, "norm-modulate")?,
        );
        let d = width(l1, "norm-modulate")?;
        let width = width(l2, "norm-modulate")?;
        let repeat = repeat(x.len() / d, mods.len() / width);
        if repeat == 0 || (self.chunk + 2) * d > width {
            bail!(
                "fused norm-modulate: x {:?}, modulation {:?}",
                l1.dims(),
                l2.dims()
            );
        }
        let mut y = vec![0f32; x.len()];
        for_rows(&mut y, d, |i, y| {
            let m = &mods[(i / repeat) * width..(i / repeat + 1) * width];
            let shift = &m[self.chunk * d..(self.chunk + 1) * d];
            let scale = &m[(self.chunk + 1) * d..(self.chunk + 2) * d];
            simd::norm_modulate(y, &x[i * d..(i + 1) * d], shift, scale, self.eps);
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
}

/// LayerNorm(x) · (1 + scale) + shift, with shift and scale chunks `chunk` and `chunk + 1` (of
/// width D) of each row of `mods` [.., k·D]. `mods` may have fewer rows than `x` when they
/// divide it: each then serves that many consecutive rows (one row per frame for the four
/// tokens of the frame).
pub fn norm_modulate(x: &Tensor, mods: &Tensor, chunk: usize, eps: f64) -> Result<Tensor> {
    x.contiguous()?.apply_op2_no_bwd(
        &mods.contiguous()?,
        &NormModulateOp {
            chunk,
            eps: eps as f32,
        },
    )
}

struct GatedResidualOp {
    chunk: usize,
}

impl CustomOp3 for GatedResidualOp {
    fn name(&self) -> &'static str {
        "fused-gated-residual"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s1, l1, "gated-residual")?;
        let mods = f32s(s2, l2, "gated-residual")?;
        let y = f32s(s3, l3, "gated-residual")?;
        let (d, width) = (width(l1, "gated-residual")?, width(l2, "gated-residual")?);
        let repeat = repeat(x.len() / d, mods.len() / width);
        if x.len() != y.len() || repeat == 0 || (self.chunk + 1) * d > width {
            bail!(
                "fused gated-residual: x {:?}, modulation {:?}, y {:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            );
        }
        let mut out = vec![0f32; x.len()];
        for_rows(&mut out, d, |i, o| {
            let r = (i / repeat) * width;
            let g = &mods[r + self.chunk * d..r + (self.chunk + 1) * d];
            simd::gated_residual(o, &x[i * d..(i + 1) * d], g, &y[i * d..(i + 1) * d]);
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// x + gate ⊙ y with the gate chunk `chunk` (of width D) of each row of `mods` [.., k·D]
/// (fewer rows than `x` as in [`norm_modulate`]).
pub fn gated_residual(x: &Tensor, mods: &Tensor, chunk: usize, y: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(
        &mods.contiguous()?,
        &y.contiguous()?,
        &GatedResidualOp { chunk },
    )
}

/// The gated linear units of the two DiT families over `h` = [a | b].
#[derive(Clone, Copy)]
enum Glu {
    /// a · GELU_erf(b) (the paper's GeGLU).
    Gelu,
    /// SiLU(a) · b (the release's SwiGLU).
    Silu,
}

struct GluOp(Glu);

impl CustomOp1 for GluOp {
    fn name(&self) -> &'static str {
        match self.0 {
            Glu::Gelu => "fused-geglu",
            Glu::Silu => "fused-swiglu",
        }
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let h = f32s(s, l, "glu")?;
        let two = width(l, "glu")?;
        if !two.is_multiple_of(2) {
            bail!("fused glu: odd width {two}");
        }
        let inner = two / 2;
        let mut out = vec![0f32; h.len() / 2];
        let glu = self.0;
        for_rows(&mut out, inner, |i, o| {
            let (a, b) = h[i * two..(i + 1) * two].split_at(inner);
            match glu {
                Glu::Gelu => simd::geglu(o, a, b),
                Glu::Silu => simd::swiglu(o, a, b),
            }
        });
        Ok((CpuStorage::F32(out), with_width(l, inner)))
    }
}

/// a · GELU_erf(b) for `h` = [a | b] [.., 2I] → [.., I].
pub fn geglu(h: &Tensor) -> Result<Tensor> {
    h.contiguous()?.apply_op1_no_bwd(&GluOp(Glu::Gelu))
}

/// SiLU(a) · b for `h` = [a | b] [.., 2I] → [.., I].
pub fn swiglu(h: &Tensor) -> Result<Tensor> {
    h.contiguous()?.apply_op1_no_bwd(&GluOp(Glu::Silu))
}

struct LayerNormOp {
    eps: f32,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "fused-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s1, l1, "layer-norm")?;
        let (w, b) = (f32s(s2, l2, "layer-norm")?, f32s(s3, l3, "layer-norm")?);
        let d = width(l1, "layer-norm")?;
        if w.len() != d || b.len() != d {
            bail!(
                "fused layer-norm: x {:?}, weight {:?}, bias {:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            );
        }
        let mut y = vec![0f32; x.len()];
        for_rows(&mut y, d, |i, y| {
            simd::layer_norm(y, &x[i * d..(i + 1) * d], w, b, self.eps);
        });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
}

/// LayerNorm(x) · weight + bias over the last axis (PyTorch `nn.LayerNorm`).
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    x.contiguous()?.apply_op3_no_bwd(
        &weight.contiguous()?,
        &bias.contiguous()?,
        &LayerNormOp { eps: eps as f32 },
    )
}

/// Which row of `y` each row of `x` meets in [`RowAddOp`].
#[derive(Clone, Copy)]
enum Rows {
    /// Each row of `y` serves a block of consecutive rows of `x` (one per sequence).
    Blocks,
    /// Row r of `x` takes row r mod k of `y`'s k rows (token types cycling).
    Cycle,
}

struct RowAddOp {
    rows: Rows,
    silu: bool,
}

impl CustomOp2 for RowAddOp {
    fn name(&self) -> &'static str {
        "fused-row-add"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, y) = (f32s(s1, l1, "row add")?, f32s(s2, l2, "row add")?);
        let d = width(l1, "row add")?;
        let (x_rows, y_rows) = (x.len() / d, y.len() / d);
        let block = repeat(x_rows, y_rows);
        let (xd, yd) = (l1.dims(), l2.dims());
        let fits = match self.rows {
            // [.., N, D] + [.., 1 or N, D] with the same leading axes.
            Rows::Blocks => {
                let r = xd.len();
                r >= 2
                    && yd.len() == r
                    && xd[..r - 2] == yd[..r - 2]
                    && (yd[r - 2] == 1 || yd[r - 2] == xd[r - 2])
            }
            Rows::Cycle => yd.len() == 2,
        };
        if width(l2, "row add")? != d || block == 0 || !fits {
            bail!("fused row add: {xd:?} + rows of {yd:?}");
        }
        let mut out = vec![0f32; x.len()];
        for_rows(&mut out, d, |i, o| {
            let j = match self.rows {
                Rows::Blocks => i / block,
                Rows::Cycle => i % y_rows,
            };
            let (x, y) = (&x[i * d..(i + 1) * d], &y[j * d..(j + 1) * d]);
            if self.silu {
                simd::silu_add(o, x, y);
            } else {
                simd::add(o, x, y);
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// SiLU(x + y) for `x` [B, N, D] and `y` [B, 1, D] (one row per sequence) or [B, N, D]: the
/// denoiser's activated modulation input, quality embedding plus time embedding.
pub fn silu_of_sum(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let op = RowAddOp {
        rows: Rows::Blocks,
        silu: true,
    };
    x.contiguous()?.apply_op2_no_bwd(&y.contiguous()?, &op)
}

/// x + y of one shape (a residual connection).
pub fn add(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    if x.dims() != y.dims() {
        bail!("fused add: {:?} + {:?}", x.dims(), y.dims());
    }
    let op = RowAddOp {
        rows: Rows::Blocks,
        silu: false,
    };
    x.contiguous()?.apply_op2_no_bwd(&y.contiguous()?, &op)
}

/// Row r of `x` [.., D] plus row r mod k of `e` [k, D]: token-type embeddings added to tokens
/// that cycle through the k types.
pub fn add_cycle(x: &Tensor, e: &Tensor) -> Result<Tensor> {
    let op = RowAddOp {
        rows: Rows::Cycle,
        silu: false,
    };
    x.contiguous()?.apply_op2_no_bwd(&e.contiguous()?, &op)
}

struct GeluOp;

impl CustomOp1 for GeluOp {
    fn name(&self) -> &'static str {
        "fused-gelu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s, l, "gelu")?;
        let mut out = vec![0f32; x.len()];
        const CHUNK: usize = 4096;
        for_rows(&mut out, CHUNK, |i, o| {
            simd::gelu(o, &x[i * CHUNK..i * CHUNK + o.len()])
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// GELU_erf(x), elementwise.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&GeluOp)
}

/// Rotary tables [N, d/2] (cos, sin) as plain rows, for the token-major kernels.
#[derive(Clone, Debug)]
pub struct RopeTable {
    pub cos: Vec<f32>,
    pub sin: Vec<f32>,
    pub half: usize,
    /// Width of one head: its first `2·half` channels rotate, the rest pass through (partial
    /// rotary embedding; `2·half` for a full one).
    pub head_dim: usize,
}

struct RopeRowsOp<'a> {
    table: &'a RopeTable,
    heads: usize,
}

impl CustomOp1 for RopeRowsOp<'_> {
    fn name(&self) -> &'static str {
        "fused-rope-rows"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s, l, "rope")?;
        let (_, n, width) = l.shape().dims3()?;
        let (half, stride) = (self.table.half, self.table.head_dim);
        let rotated = self.heads * stride;
        if width == 0 || rotated > width || 2 * half > stride || self.table.cos.len() != n * half {
            bail!(
                "fused rope: x {:?}, {} heads, table for {} tokens × {half}",
                l.dims(),
                self.heads,
                self.table.cos.len() / half.max(1)
            );
        }
        let mut out = vec![0f32; x.len()];
        for_rows(&mut out, width, |row, o| {
            let t = row % n;
            let x = &x[row * width..(row + 1) * width];
            let (cos, sin) = (
                &self.table.cos[t * half..(t + 1) * half],
                &self.table.sin[t * half..(t + 1) * half],
            );
            if stride == 2 * half {
                simd::rope(&mut o[..rotated], &x[..rotated], cos, sin);
            } else {
                for h in 0..self.heads {
                    let (a, b) = (h * stride, h * stride + 2 * half);
                    simd::rope(&mut o[a..b], &x[a..b], cos, sin);
                    o[b..a + stride].copy_from_slice(&x[b..a + stride]);
                }
            }
            o[rotated..].copy_from_slice(&x[rotated..]);
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }
}

/// Rotary embedding (rotate-half convention) of the first `heads` head-chunks of every row of
/// `x` [B, N, W] at the table's N positions; the rest of each row is copied (so one pass
/// rotates q and k of a packed [q | k | v] row and leaves v).
pub fn rope_rows(x: &Tensor, table: &RopeTable, heads: usize) -> Result<Tensor> {
    x.contiguous()?
        .apply_op1_no_bwd(&RopeRowsOp { table, heads })
}

/// Queries from `s1` at column `q`, keys and values from `s2` at columns `k` and `v`: each
/// [H·d] wide inside rows of their tensor's width.
struct AttentionOp {
    heads: usize,
    width: usize,
    q: usize,
    k: usize,
    v: usize,
}

impl CustomOp2 for AttentionOp {
    fn name(&self) -> &'static str {
        "fused-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (qs, kvs) = (f32s(s1, l1, "attention")?, f32s(s2, l2, "attention")?);
        let (b, n, q_row) = l1.shape().dims3()?;
        let (bk, m, kv_row) = l2.shape().dims3()?;
        let d = self.width;
        if bk != b
            || d == 0
            || m == 0
            || self.q + d > q_row
            || self.k.max(self.v) + d > kv_row
            || !d.is_multiple_of(self.heads)
        {
            bail!(
                "fused attention: queries {:?}, keys/values {:?}, width {d}, {} heads",
                l1.dims(),
                l2.dims(),
                self.heads
            );
        }
        let dh = d / self.heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let mut out = vec![0f32; b * n * d];
        let dst = Out(out.as_mut_ptr());
        // Equal query blocks of at most 320 rows: large enough that each head's keys and
        // values are packed for the gemm only a few times, small enough that a block's scores
        // stay in L2 and both cores get work at batch 1.
        let blocks = n.div_ceil(320).max(1);
        let qb = n.div_ceil(blocks);
        let scratch = || (vec![0f32; qb * m], vec![0f32; qb]);
        let task = |(scores, inv_sums): &mut (Vec<f32>, Vec<f32>), task: usize| {
            let (bh, blk) = (task / blocks, task % blocks);
            let (bi, h) = (bh / self.heads, bh % self.heads);
            let r0 = blk * qb;
            if r0 >= n {
                return;
            }
            let rows = qb.min(n - r0);
            let q0 = &qs[(bi * n + r0) * q_row + self.q + h * dh..];
            let k0 = &kvs[bi * m * kv_row + self.k + h * dh..];
            let v0 = &kvs[bi * m * kv_row + self.v + h * dh..];
            // scores[rows×m] = q_h · k_hᵀ: k_hᵀ(kk, j) = k[j, kk] (row stride 1, column
            // stride the key row width).
            matmul(
                (rows, m, dh),
                scores.as_mut_ptr(),
                m,
                false,
                (q0.as_ptr(), q_row, 1),
                (k0.as_ptr(), 1, kv_row),
                Parallelism::None,
            );
            for (row, inv) in scores[..rows * m].chunks_mut(m).zip(inv_sums.iter_mut()) {
                *inv = 1.0 / simd::softmax_unnormalised(row, scale);
            }
            // out[b, r0.., h·dh..] = p · v_h, written in place with the token row stride,
            // then each row divided by its softmax sum.
            let o = dst; // the whole `Out` (Sync), not its raw pointer field, is captured
            // SAFETY: the offset of row r0, head h lies inside `out`; tasks write disjoint
            // (rows, head) blocks of it.
            let head_out = unsafe { o.0.add((bi * n + r0) * d + h * dh) };
            matmul(
                (rows, dh, m),
                head_out,
                d,
                false,
                (scores.as_ptr(), m, 1),
                (v0.as_ptr(), kv_row, 1),
                Parallelism::None,
            );
            for (i, &inv) in inv_sums[..rows].iter().enumerate() {
                // SAFETY: row i of this task's block: dh floats inside `out`, written by
                // no other task.
                let row = unsafe { std::slice::from_raw_parts_mut(head_out.add(i * d), dh) };
                row.iter_mut().for_each(|v| *v *= inv);
            }
        };
        let tasks = b * self.heads * blocks;
        if in_serial() {
            let mut s = scratch();
            (0..tasks).for_each(|t| task(&mut s, t));
        } else {
            (0..tasks).into_par_iter().for_each_init(scratch, task);
        }
        Ok((CpuStorage::F32(out), Shape::from((b, n, d))))
    }
}

/// Self-attention softmax(q kᵀ/√d_h) v per head over packed rows [B, N, 3·H·d_h] =
/// [q | k | v] (RoPE already applied): the queries of `rows` [B, n, 3·H·d_h] (all N rows, or
/// a part of them) against the keys and values of `all` → [B, n, H·d_h], heads side by side as
/// the output projection takes them. Nothing is split, transposed or copied.
pub fn self_attention(rows: &Tensor, all: &Tensor, heads: usize) -> Result<Tensor> {
    let d = all.dim(2)? / 3;
    if rows.dim(2)? != 3 * d {
        bail!(
            "fused self-attention: query rows {:?} and key rows {:?} differ in width",
            rows.dims(),
            all.dims()
        );
    }
    rows.contiguous()?.apply_op2_no_bwd(
        &all.contiguous()?,
        &AttentionOp {
            heads,
            width: d,
            q: 0,
            k: d,
            v: 2 * d,
        },
    )
}

/// Cross-attention of `q` [B, N, H·d_h] to packed keys and values `kv` [B, M, 2·H·d_h] =
/// [k | v] → [B, N, H·d_h].
pub fn cross_attention(q: &Tensor, kv: &Tensor, heads: usize) -> Result<Tensor> {
    let d = q.dim(2)?;
    q.contiguous()?.apply_op2_no_bwd(
        &kv.contiguous()?,
        &AttentionOp {
            heads,
            width: d,
            q: 0,
            k: 0,
            v: d,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device};

    fn randn(shape: &[usize], seed: u64) -> Tensor {
        let mut rng = stablehand_rng::Rng::new(seed);
        let n = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        crate::train::max_abs(&(a - b).unwrap()).unwrap()
    }

    #[test]
    fn linear_is_matmul_plus_bias() {
        let (x, w, b) = (randn(&[2, 37, 24], 1), randn(&[40, 24], 2), randn(&[40], 3));
        let composed = x
            .broadcast_matmul(&w.t().unwrap())
            .unwrap()
            .broadcast_add(&b)
            .unwrap();
        assert!(max_diff(&linear(&x, &w, Some(&b)).unwrap(), &composed) < 1e-5);
        let no_bias = x.broadcast_matmul(&w.t().unwrap()).unwrap();
        assert!(max_diff(&linear(&x, &w, None).unwrap(), &no_bias) < 1e-5);
    }

    #[test]
    fn norm_modulate_and_gated_residual_are_the_adaln_formulas() {
        let d = 16;
        let (x, y, mods) = (
            randn(&[2, 9, d], 4),
            randn(&[2, 9, d], 5),
            randn(&[2, 9, 9 * d], 6),
        );
        let chunks = mods.chunk(9, D::Minus1).unwrap();
        for stage in 0..3 {
            let (shift, scale, gate) = (
                &chunks[3 * stage],
                &chunks[3 * stage + 1],
                &chunks[3 * stage + 2],
            );
            let mean = x.mean_keepdim(D::Minus1).unwrap();
            let xc = x.broadcast_sub(&mean).unwrap();
            let var = xc.sqr().unwrap().mean_keepdim(D::Minus1).unwrap();
            let ln = xc
                .broadcast_div(&(var + 1e-6).unwrap().sqrt().unwrap())
                .unwrap();
            let want = ((ln * (scale + 1.0).unwrap()).unwrap() + shift).unwrap();
            let got = norm_modulate(&x, &mods, 3 * stage, 1e-6).unwrap();
            assert!(max_diff(&got, &want) < 1e-5, "stage {stage}");
            let want = (&x + (gate * &y).unwrap()).unwrap();
            let got = gated_residual(&x, &mods, 3 * stage + 2, &y).unwrap();
            assert!(max_diff(&got, &want) < 1e-5, "stage {stage}");
        }
    }

    #[test]
    fn geglu_swiglu_and_gelu_match_their_composed_forms() {
        let h = randn(&[3, 5, 2 * 12], 7);
        let c = h.chunk(2, D::Minus1).unwrap();
        let want = (&c[0] * c[1].gelu_erf().unwrap()).unwrap();
        assert!(max_diff(&geglu(&h).unwrap(), &want) < 1e-5);
        let want = (candle_nn::ops::silu(&c[0]).unwrap() * &c[1]).unwrap();
        assert!(max_diff(&swiglu(&h).unwrap(), &want) < 1e-5);
        let x = (randn(&[7, 1001], 12) * 3.0).unwrap();
        assert!(max_diff(&gelu(&x).unwrap(), &x.gelu_erf().unwrap()) < 1e-5);
    }

    #[test]
    fn row_adds_match_their_broadcast_forms() {
        let (x, y) = (randn(&[3, 8, 16], 13), randn(&[3, 1, 16], 14));
        let want = candle_nn::ops::silu(&x.broadcast_add(&y).unwrap()).unwrap();
        assert!(max_diff(&silu_of_sum(&x, &y).unwrap(), &want) < 1e-5);
        let e = randn(&[4, 16], 15);
        let want = x
            .reshape((3, 2, 4, 16))
            .unwrap()
            .broadcast_add(&e)
            .unwrap()
            .reshape((3, 8, 16))
            .unwrap();
        assert!(max_diff(&add_cycle(&x, &e).unwrap(), &want) < 1e-5);
        assert!(silu_of_sum(&x, &randn(&[3, 1, 15], 16)).is_err());
        assert!(silu_of_sum(&x, &randn(&[5, 1, 16], 16)).is_err());
        // Rows that divide but belong to other sequences.
        assert!(silu_of_sum(&x, &randn(&[6, 1, 16], 16)).is_err());
        assert!(silu_of_sum(&x, &randn(&[1, 8, 16], 16)).is_err());
    }

    /// softmax(RoPE(q) RoPE(k)ᵀ/√d) v through the head split, composed of candle ops.
    fn composed_attention(
        (q, k, v): (&Tensor, &Tensor, &Tensor),
        (rq, rk): (&crate::layers::Rope, &crate::layers::Rope),
        heads: usize,
    ) -> Tensor {
        let split = |x: &Tensor| {
            let (b, n, d) = x.dims3().unwrap();
            x.reshape((b, n, heads, d / heads))
                .unwrap()
                .transpose(1, 2)
                .unwrap()
                .contiguous()
                .unwrap()
        };
        let (b, n, d) = q.dims3().unwrap();
        let qs = rq.apply(&split(q), true).unwrap();
        let ks = rk.apply(&split(k), true).unwrap();
        let scores = (qs.matmul(&ks.t().unwrap()).unwrap() / ((d / heads) as f64).sqrt()).unwrap();
        candle_nn::ops::softmax(&scores, D::Minus1)
            .unwrap()
            .matmul(&split(v))
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .reshape((b, n, d))
            .unwrap()
    }

    #[test]
    fn packed_attention_and_rope_equal_the_head_split_composition() {
        let (b, n, m, heads, dh) = (2, 70, 45, 3, 8);
        let rope = |len: usize, per: usize| {
            let pos: Vec<f32> = (0..len).map(|i| (i / per) as f32).collect();
            crate::layers::Rope::new(&pos, dh, 10000.0, &Device::Cpu).unwrap()
        };
        let (rq, rk) = (rope(n, 4), rope(m, 3));
        // Cross-attention: queries [B,N,D], packed [k | v] with RoPE on the keys only.
        let q = randn(&[b, n, heads * dh], 8);
        let (k, v) = (
            randn(&[b, m, heads * dh], 9),
            randn(&[b, m, heads * dh], 10),
        );
        let want = composed_attention((&q, &k, &v), (&rq, &rk), heads);
        let kv = Tensor::cat(&[&k, &v], 2).unwrap();
        let got = cross_attention(
            &rope_rows(&q, rq.table(), heads).unwrap(),
            &rope_rows(&kv, rk.table(), heads).unwrap(),
            heads,
        )
        .unwrap();
        assert!(max_diff(&got, &want) < 1e-5);
        // Self-attention: packed [q | k | v] rows, RoPE on q and k in one pass.
        let qkv = randn(&[b, n, 3 * heads * dh], 11);
        let part = |i: usize| qkv.narrow(2, i * heads * dh, heads * dh).unwrap();
        let want = composed_attention((&part(0), &part(1), &part(2)), (&rq, &rq), heads);
        let roped = rope_rows(&qkv, rq.table(), 2 * heads).unwrap();
        assert_eq!(
            max_diff(
                &roped.narrow(2, 2 * heads * dh, heads * dh).unwrap(),
                &part(2)
            ),
            0.0,
            "v is copied unrotated"
        );
        let got = self_attention(&roped, &roped, heads).unwrap();
        assert!(max_diff(&got, &want) < 1e-5);
    }

    #[test]
    fn a_non_f32_scalar_or_empty_input_is_an_error_not_a_panic() {
        let x = randn(&[2, 4], 11).to_dtype(DType::F64).unwrap();
        assert!(geglu(&x).is_err());
        let scalar = Tensor::new(1f32, &Device::Cpu).unwrap();
        let empty = Tensor::zeros((2, 0), DType::F32, &Device::Cpu).unwrap();
        let w = Tensor::zeros((3, 1), DType::F32, &Device::Cpu).unwrap();
        assert!(linear(&scalar, &w, None).is_err());
        assert!(geglu(&scalar).is_err() && gelu(&empty).is_ok_and(|t| t.dims() == [2, 0]));
        assert!(add(&empty, &empty).is_err());
        assert!(norm_modulate(&empty, &empty, 0, 1e-6).is_err());
    }
}
