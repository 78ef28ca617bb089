//! Training maths: AdamW with f32 moments we own (so optimiser state can be checkpointed),
//! the warm-up + cosine schedule, clipping by global norm, per-step losses of both networks,
//! and in-memory checkpoints (file I/O lives with the training node, not here).
//!
//! Paper hyper-parameters (supplement A): AdamW lr 1e-4, weight decay 0.01, batch 16,
//! 1000-step linear warm-up then cosine decay, ‖∇‖ ≤ 1.0, seed 42.

use crate::denoiser::{Conditioning, Denoiser};
use crate::flow::{
    FlowLoss, PathStart, broadcast_quality, flow_loss, interpolate, observation_path,
    observed_fingers, per_channel_alpha, quality_adjusted_velocity,
};
use crate::normalization::Normalization;
use crate::quality_net::{QualityInput, QualityNet, qn_loss};
use crate::seeded::{rand_uniform, randn};
use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};
use candle_nn::VarMap;
use stablehand_rng::Rng;
use std::collections::HashMap;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub total_steps: usize,
    pub clip_norm: f64,
}

impl OptimConfig {
    pub fn paper(total_steps: usize) -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
            warmup_steps: 1000,
            total_steps,
            clip_norm: 1.0,
        }
    }
}

/// lr(step) = base · min(1, step/warmup) · ½(1 + cos(π·progress)), progress = (step − warmup)/
/// (total − warmup) clamped to [0, 1]. Step 0 has lr 0; the first update uses step 1.
pub fn learning_rate(cfg: &OptimConfig, step: usize) -> f64 {
    let warm = if cfg.warmup_steps == 0 {
        1.0
    } else {
        (step as f64 / cfg.warmup_steps as f64).min(1.0)
    };
    let span = cfg.total_steps.saturating_sub(cfg.warmup_steps).max(1) as f64;
    let progress = (step.saturating_sub(cfg.warmup_steps) as f64 / span).clamp(0.0, 1.0);
    cfg.lr * warm * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
}

/// Sorted (name, Var) pairs of a VarMap: a fixed order makes every reduction deterministic.
pub(crate) fn named_vars(map: &VarMap) -> Vec<(String, Var)> {
    let data = map.data().lock().expect("VarMap lock poisoned");
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// What one optimiser step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepStats {
    pub lr: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
}

/// AdamW (Loshchilov & Hutter) with decoupled weight decay on every parameter and f32 moments.
pub struct AdamW {
    pub cfg: OptimConfig,
    m: HashMap<String, Tensor>,
    v: HashMap<String, Tensor>,
    /// Completed optimiser steps.
    pub step: usize,
}

impl AdamW {
    pub fn new(params: &VarMap, cfg: OptimConfig) -> Result<Self> {
        let mut m = HashMap::new();
        let mut v = HashMap::new();
        for (name, var) in named_vars(params) {
            m.insert(name.clone(), var.zeros_like()?.to_dtype(DType::F32)?);
            v.insert(name, var.zeros_like()?.to_dtype(DType::F32)?);
        }
        Ok(Self { cfg, m, v, step: 0 })
    }

    /// Clip by global norm (√Σ‖g‖², one sync), then update every parameter that has a gradient.
    pub fn step(&mut self, params: &VarMap, grads: &GradStore) -> Result<StepStats> {
        let vars = named_vars(params);
        let present: Vec<(&String, &Var, &Tensor)> = vars
            .iter()
            .filter_map(|(n, v)| grads.get(v).map(|g| (n, v, g)))
            .collect();
        let mut sq = Vec::with_capacity(present.len());
        for (_, _, g) in &present {
            sq.push(g.sqr()?.sum_all()?);
        }
        let total = if sq.is_empty() {
            0.0
        } else {
            Tensor::stack(&sq, 0)?.sum_all()?.to_scalar::<f32>()? as f64
        };
        let grad_norm = total.sqrt();
        let clip = if grad_norm > self.cfg.clip_norm {
            self.cfg.clip_norm / (grad_norm + 1e-6)
        } else {
            1.0
        };
        self.step += 1;
        let lr = learning_rate(&self.cfg, self.step);
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bias1 = 1.0 - b1.powi(self.step as i32);
        let bias2 = 1.0 - b2.powi(self.step as i32);
        for (name, var, g) in present {
            let g = (g * clip)?;
            let m = ((&self.m[name] * b1)? + (&g * (1.0 - b1))?)?;
            let v = ((&self.v[name] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let update = ((&m / bias1)? / ((&v / bias2)?.sqrt()? + self.cfg.eps)?)?;
            let decayed = (var.as_tensor() * (1.0 - lr * self.cfg.weight_decay))?;
            var.set(&(decayed - (update * lr)?)?)?;
            self.m.insert(name.clone(), m);
            self.v.insert(name.clone(), v);
        }
        Ok(StepStats { lr, grad_norm })
    }

    /// Moments as named tensors (`m.<param>`, `v.<param>`) for a checkpoint.
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (k, t) in &self.m {
            out.insert(format!("m.{k}"), t.clone());
        }
        for (k, t) in &self.v {
            out.insert(format!("v.{k}"), t.clone());
        }
        out
    }

    pub fn load_state_tensors(
        &mut self,
        state: &HashMap<String, Tensor>,
        step: usize,
    ) -> Result<()> {
        for (prefix, map) in [("m", &mut self.m), ("v", &mut self.v)] {
            for (k, t) in map.iter_mut() {
                let src = state.get(&format!("{prefix}.{k}")).ok_or_else(|| {
                    candle_core::Error::Msg(format!("optimiser state lacks {prefix}.{k}"))
                })?;
                if src.shape() != t.shape() {
                    candle_core::bail!(
                        "optimiser state {prefix}.{k}: shape {:?}, expected {:?}",
                        src.shape(),
                        t.shape()
                    );
                }
                *t = src.to_dtype(DType::F32)?;
            }
        }
        self.step = step;
        Ok(())
    }
}

/// Parameters as named tensors (copies) for a checkpoint.
pub fn param_tensors(params: &VarMap) -> Result<HashMap<String, Tensor>> {
    named_vars(params)
        .into_iter()
        .map(|(k, v)| Ok((k, v.as_tensor().copy()?)))
        .collect()
}

/// Overwrite every parameter from `tensors`; a missing or mis-shaped key is an error (extra
/// keys are ignored). Build the model first, then load.
pub fn load_params(params: &VarMap, tensors: &HashMap<String, Tensor>) -> Result<()> {
    for (name, var) in named_vars(params) {
        let t = tensors
            .get(&name)
            .ok_or_else(|| candle_core::Error::Msg(format!("checkpoint lacks parameter {name}")))?;
        if t.shape() != var.shape() {
            candle_core::bail!(
                "parameter {name}: checkpoint shape {:?}, model shape {:?}",
                t.shape(),
                var.shape()
            );
        }
        var.set(&t.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// Total number of scalar parameters in a VarMap.
pub fn count_params(params: &VarMap) -> usize {
    named_vars(params).iter().map(|(_, v)| v.elem_count()).sum()
}

/// The JSON side of a checkpoint; `C` is its network's configuration ([`QualityNetConfig`]
/// for the quality network, [`DenoiserCheckpoint`] for the denoiser).
///
/// [`QualityNetConfig`]: crate::QualityNetConfig
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainState<C> {
    pub step: usize,
    pub seed: u64,
    pub config: C,
    pub optim: OptimConfig,
    /// Per-channel normalisation of the state (mean, std), when the model uses one.
    pub normalization: Option<Normalization>,
    /// σ (mm) the denoiser was trained with, when known.
    pub sigma: Option<stablehand_quality::Sigma>,
}

/// What a denoiser checkpoint records of how it was trained, besides its weights.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenoiserCheckpoint {
    /// The network's sizes.
    pub denoiser: crate::DenoiserConfig,
    /// The training window in frames: inference runs overlapping windows of it and blends them.
    pub window: usize,
    /// The residual translation base the wrists were trained relative to (official-release.md
    /// §7); absent in checkpoints from before it, which were trained on world positions.
    #[serde(default)]
    pub translation_base: Option<stablehand_geometry::translation_base::BaseConfig>,
    /// Where the training paths started; the paper's clean start in checkpoints from before it
    /// (and not written for it, so that older builds read those checkpoints still).
    #[serde(default, skip_serializing_if = "PathStart::is_clean")]
    pub path_start: PathStart,
    /// The share of training windows under 𝒜; the paper's 1 where absent (and not written).
    #[serde(default = "all_windows", skip_serializing_if = "is_all_windows")]
    pub augment: f64,
}

fn all_windows() -> f64 {
    1.0
}

fn is_all_windows(share: &f64) -> bool {
    *share == 1.0
}

/// max |x| over a tensor (diagnostics and tests).
pub fn max_abs(t: &Tensor) -> Result<f32> {
    t.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
}

/// A denoiser training batch: clean x₁ [B,T,108], quality q [B,T,4] (from the frozen QN),
/// conditioning.
pub struct DenoiserBatch {
    pub x1: Tensor,
    pub quality: Tensor,
    pub cond: Conditioning,
}

/// The flow-matching loss of one batch: τ ~ U(0,1), ε ~ N(0, I), x_τ on the per-channel path
/// from `start` (the paper's eq. forward, or from the sampler's start at the conditioning's
/// observation), v = v_θ(x_τ, τ; c), then L = L_FM + 0.1 L_smooth + 5 L_wrist.
pub fn denoiser_loss(
    model: &Denoiser,
    batch: &DenoiserBatch,
    start: PathStart,
    rng: &mut Rng,
) -> Result<FlowLoss> {
    let (b, t, c) = batch.x1.dims3()?;
    let dev = batch.x1.device();
    let tau = rand_uniform(rng, &[b], dev)?;
    let eps = randn(rng, &[b, t, c], dev)?;
    let q_tilde = broadcast_quality(&batch.quality)?;
    let (x_tau, u) = match start {
        PathStart::Clean => (
            interpolate(&batch.x1, &eps, &per_channel_alpha(&tau, &q_tilde)?)?,
            quality_adjusted_velocity(&batch.x1, &eps, &q_tilde)?,
        ),
        PathStart::Observation => {
            observation_path(&batch.x1, &batch.cond.obs, &eps, &q_tilde, &tau)?
        }
        PathStart::Fingers => {
            let y_bar = observed_fingers(&batch.cond.obs, &batch.x1)?;
            observation_path(&batch.x1, &y_bar, &eps, &q_tilde, &tau)?
        }
    };
    let v = model.forward(&x_tau, &tau, &batch.quality, &batch.cond, true)?;
    flow_loss(&v, &x_tau, &batch.x1, &u, &tau)
}

/// A quality-network training batch: inputs, log(1+e) targets [B,T,4], valid pairs [B,T,2].
pub struct QualityBatch {
    pub obs: Tensor,
    pub detected: Tensor,
    pub context: Tensor,
    pub target_log1p: Tensor,
    pub valid: Tensor,
}

/// L_QN of one batch (λ_W = 1).
pub fn quality_loss(model: &QualityNet, batch: &QualityBatch) -> Result<Tensor> {
    let input = QualityInput {
        obs: &batch.obs,
        detected: &batch.detected,
        context: &batch.context,
    };
    let o = model.forward(&input, true)?;
    qn_loss(&o, &batch.target_log1p, &batch.valid, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn schedule_endpoints() {
        let c = OptimConfig {
            warmup_steps: 100,
            total_steps: 1100,
            ..OptimConfig::paper(1100)
        };
        assert_eq!(learning_rate(&c, 0), 0.0);
        assert!((learning_rate(&c, 50) - 0.5e-4).abs() < 1e-15);
        assert!((learning_rate(&c, 100) - 1e-4).abs() < 1e-15);
        assert!(
            (learning_rate(&c, 600) - 0.5e-4).abs() < 1e-12,
            "cosine midpoint"
        );
        assert!(learning_rate(&c, 1100).abs() < 1e-15);
        assert!(learning_rate(&c, 5000).abs() < 1e-15);
    }

    #[test]
    fn adamw_matches_a_hand_computed_first_step() {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let w = vm
            .get((2,), "w", candle_nn::Init::Const(1.0), DType::F32, &dev)
            .unwrap();
        let cfg = OptimConfig {
            warmup_steps: 0,
            total_steps: 1_000_000,
            clip_norm: 1e9,
            ..OptimConfig::paper(1)
        };
        let mut opt = AdamW::new(&vm, cfg).unwrap();
        let loss = (w.sqr().unwrap().sum_all().unwrap() * 0.5).unwrap(); // grad = w = 1
        let stats = opt.step(&vm, &loss.backward().unwrap()).unwrap();
        // First Adam step moves by lr·m̂/(√v̂+eps) = lr·1/(1+1e-8), plus decay lr·wd·w.
        let lr = stats.lr;
        let expect = 1.0 * (1.0 - lr * 0.01) - lr / (1.0 + 1e-8);
        let got = w.to_vec1::<f32>().unwrap();
        assert!((got[0] as f64 - expect).abs() < 1e-7, "{got:?} vs {expect}");
        assert!((stats.grad_norm - 2f64.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn clipping_bounds_the_global_norm() {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let w = vm
            .get((4,), "w", candle_nn::Init::Const(0.0), DType::F32, &dev)
            .unwrap();
        let target = Tensor::new(&[100f32, -50.0, 30.0, 10.0], &dev).unwrap();
        let loss = (&w - &target).unwrap().sqr().unwrap().sum_all().unwrap();
        let mut opt = AdamW::new(
            &vm,
            OptimConfig {
                warmup_steps: 0,
                ..OptimConfig::paper(10)
            },
        )
        .unwrap();
        let stats = opt.step(&vm, &loss.backward().unwrap()).unwrap();
        assert!(stats.grad_norm > 200.0, "pre-clip norm is reported");
        // m after one step = (1 − β1)·clipped g, so ‖m‖/(1 − β1) ≤ 1.
        let m = &opt.state_tensors()["m.w"];
        let norm = m
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .sqrt()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64
            / (1.0 - 0.9);
        assert!((norm - 1.0).abs() < 1e-4, "{norm}");
    }
}
