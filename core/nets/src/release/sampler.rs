//! Release inference semantics (spec §4–§5): quality from the QN's error output, its per-hand
//! and per-channel maps, the quality-aware ODE start, the time grid as torch computes it, the
//! per-hand effective time and plain Euler steps.

use super::dit::{DitInputs, HandDit};
use candle_core::{DType, Result, Tensor};
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};

/// Channel blocks of the 108-d state (spec §6.1), per hand: 0–5 and 51–53 are the wrist
/// (r 6D, transl), 6–50 the fingers.
fn is_wrist_channel(c: usize) -> bool {
    let k = c % HAND_DIM;
    !(6..51).contains(&k)
}

/// Error and quality from the QN output o (f32, spec §4): e = max(expm1(o), 0),
/// q = exp(−e/σ) with σ = [σ_w, σ_f, σ_w, σ_f]; NaN → 0. No override for undetected hands.
pub fn quality_from_output(o: &[f32], sigma: [f32; 4]) -> (Vec<f32>, Vec<f32>) {
    // torch's clamp keeps NaN (Rust's `max` would turn it into 0).
    let error: Vec<f32> = o
        .iter()
        .map(|&v| if v.is_nan() { v } else { v.exp_m1().max(0.0) })
        .collect();
    let quality = error
        .iter()
        .enumerate()
        .map(|(i, &e)| {
            let q = (-(e / sigma[i % 4])).exp();
            if q.is_nan() { 0.0 } else { q }
        })
        .collect();
    (error, quality)
}

/// Per-hand means q_L = (q₀ + q₁)/2, q_R = (q₂ + q₃)/2 of `q` [B,T,4] → [B,T,2].
pub fn per_hand(q: &Tensor) -> Result<Tensor> {
    let l = ((q.narrow(2, 0, 1)? + q.narrow(2, 1, 1)?)? / 2.0)?;
    let r = ((q.narrow(2, 2, 1)? + q.narrow(2, 3, 1)?)? / 2.0)?;
    Tensor::cat(&[l, r], 2)
}

/// The 108-channel map q_dim [B,108,T] of `q` [B,T,4] (spec §4).
pub fn per_channel(q: &Tensor) -> Result<Tensor> {
    let rows: Vec<Tensor> = (0..STATE_DIM)
        .map(|c| q.narrow(2, 2 * (c / HAND_DIM) + usize::from(!is_wrist_channel(c)), 1))
        .collect::<Result<_>>()?;
    Tensor::cat(&rows, 2)?.transpose(1, 2)?.contiguous()
}

/// t_start = clamp(min q_dim, 0, 0.95) over the whole batch, in f64 (spec §5).
pub fn t_start(q_dim: &Tensor) -> Result<f64> {
    let min = q_dim
        .flatten_all()?
        .min(0)?
        .to_dtype(DType::F64)?
        .to_scalar::<f64>()?;
    Ok(min.clamp(0.0, 0.95))
}

/// `torch.linspace(start, 1, steps + 1)` in f32 as torch's CPU kernel computes it: start and
/// step rounded to f32, each point evaluated in f64 from the start for the first half and
/// back from the end for the second, then rounded (checked against torch on 2,000 random
/// starts while porting).
pub fn time_grid(start: f64, steps: usize) -> Vec<f32> {
    let n = steps + 1;
    let a = start as f32;
    if n == 1 {
        return vec![a];
    }
    let step = f64::from((1f32 - a) / (n - 1) as f32);
    let half = n / 2;
    (0..n)
        .map(|i| {
            if i < half {
                (f64::from(a) + step * i as f64) as f32
            } else {
                (1.0 - step * (n - i - 1) as f64) as f32
            }
        })
        .collect()
}

/// Everything a solve starts from. Shapes: `x_proposal`, `q_dim`, `noise` [B,108,T];
/// `q_hand` [B,2,T].
pub struct SolveInputs<'a> {
    pub x_proposal: &'a Tensor,
    pub q_dim: &'a Tensor,
    pub q_hand: &'a Tensor,
    pub noise: &'a Tensor,
    pub cond: &'a DitInputs,
}

/// The trajectory of a solve (kept when asked for, for the parity harness).
pub struct Solution {
    pub x_init: Tensor,
    pub time_grid: Vec<f32>,
    pub t_start: f64,
    pub states: Vec<Tensor>,
    pub velocities: Vec<Tensor>,
    pub x_final: Tensor,
}

/// Quality-aware start x₀ = q_dim ⊙ x_prop + (1 − q_dim) ⊙ ε, then `steps` Euler steps on
/// the f32 grid from t_start: eff_h = 1 − (1 − t_i)(1 − q_h), x ← x + dt·v (spec §5). No
/// post-processing.
pub fn solve(dit: &HandDit, inp: &SolveInputs, steps: usize, trace: bool) -> Result<Solution> {
    let x_init = ((inp.q_dim * inp.x_proposal)? + ((1.0 - inp.q_dim)? * inp.noise)?)?;
    let t0 = t_start(inp.q_dim)?;
    let dt = ((1.0 - t0) / steps as f64) as f32;
    let grid = time_grid(t0, steps);
    let prepared = dit.prepare(inp.cond)?;
    let b = x_init.dim(0)?;
    let one_minus_q = (1.0 - inp.q_hand)?;
    let mut x = x_init.clone();
    let (mut states, mut velocities) = (Vec::new(), Vec::new());
    for &t in &grid[..steps] {
        if trace {
            states.push(x.clone());
        }
        let timestep = Tensor::full(t, b, x.device())?;
        let eff_t = (1.0 - (one_minus_q.clone() * (1.0 - t as f64))?)?;
        let v = dit.velocity(&prepared, &x, &timestep, &eff_t)?;
        x = (&x + (&v * dt as f64)?)?;
        if trace {
            velocities.push(v);
        }
    }
    if trace {
        states.push(x.clone());
    }
    Ok(Solution {
        x_init,
        time_grid: grid,
        t_start: t0,
        states,
        velocities,
        x_final: x,
    })
}
