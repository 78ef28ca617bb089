//! The learned parts of StableHand in candle: the quality network, the quality-aware
//! flow-matching DiT, the flow-matching equations and the training core.
//!
//! Model code follows candle-transformers: a serde `Config` with `paper()` / `small()` presets,
//! `new(cfg, vb)` under stable PyTorch-like names, a short `forward` that takes `train` to pick
//! differentiable composed ops (training) or fused kernels (inference).

pub mod batch;
pub mod clip;
pub mod denoiser;
pub mod evidence;
pub mod flops;
pub mod flow;
pub mod fused;
pub mod infer;
pub mod layers;
pub mod normalization;
pub mod output_stage;
pub mod parts;
pub mod quality_net;
pub mod release;
pub mod seeded;
mod simd;
pub mod train;
pub mod trust;

pub use denoiser::{Conditioning, Denoiser, DenoiserConfig};
pub use quality_net::{QualityInput, QualityNet, QualityNetConfig};
