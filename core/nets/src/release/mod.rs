//! The authors' public release as a weight-compatible model family (spec:
//! `shared/specs/official-release.md`), beside the paper family: `HandDiTModel`
//! ([`dit::HandDit`]), `QualityGatedConditioning` ([`gate::QualityGate`]) and
//! `QualityNetworkTransformer` ([`qn::ReleaseQualityNet`]) under the official parameter names,
//! configured from the checkpoint's shapes and `args.json` ([`config`]), loaded strictly by name
//! ([`weights`]), and solved with the release's sampler ([`sampler`]). Inference only: the
//! release publishes no training code.

pub mod clip;
pub mod config;
pub mod dit;
pub mod gate;
pub mod qn;
pub mod sampler;
pub mod weights;

#[cfg(test)]
mod tests;

pub use config::{Cross, DitConfig, GateConfig, QnConfig, ReleaseArgs};
pub use dit::{DitInputs, HandDit};
pub use gate::QualityGate;
pub use qn::{QnInputs, ReleaseQualityNet};
pub use weights::StateDict;

use candle_core::{Result, Tensor};

/// Plain softmax(q kᵀ/√d_h) v over heads of q, k, v [B,N,H·d_h] (the composed path, for
/// devices without the fused CPU kernel).
fn attention(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, n, d) = q.dims3()?;
    let m = k.dim(1)?;
    let split = |x: &Tensor, len: usize| {
        x.reshape((b, len, heads, d / heads))?
            .transpose(1, 2)?
            .contiguous()
    };
    let (q, k, v) = (split(q, n)?, split(k, m)?, split(v, m)?);
    let scale = 1.0 / ((d / heads) as f64).sqrt();
    let p = candle_nn::ops::softmax_last_dim(&(q.matmul(&k.t()?)? * scale)?)?;
    p.matmul(&v)?.transpose(1, 2)?.reshape((b, n, d))
}
