//! Quality-aware flow matching (paper Sec. 3.3). Convention: noise at τ = 0, data at τ = 1
//! (as in the paper and the release; candle's FLUX sampler runs the other way).
//! Shapes: states and q̃ are [B, T, 108]; τ is [B].

use candle_core::{D, Result, Tensor};
use stablehand_geometry::state::{HAND_DIM, P, STATE_DIM, is_wrist_channel};

/// λ_smooth and λ_wrist of the total objective (paper eq. aux_losses).
pub const LAMBDA_SMOOTH: f64 = 0.1;
pub const LAMBDA_WRIST: f64 = 5.0;

/// Broadcast q [B,T,4] onto q̃ [B,T,108] (paper Sec. 3.3): each channel takes its hand's wrist
/// or finger component, by the one mapping `stablehand_quality::broadcast` defines.
pub fn broadcast_quality(q: &Tensor) -> Result<Tensor> {
    let component: Vec<u32> = stablehand_quality::broadcast(&[0.0, 1.0, 2.0, 3.0])
        .iter()
        .map(|&c| c as u32)
        .collect();
    let idx = Tensor::from_vec(component, STATE_DIM, q.device())?;
    q.contiguous()?.index_select(&idx, 2)
}

fn tau_b(tau: &Tensor) -> Result<Tensor> {
    tau.reshape((tau.dim(0)?, 1, 1))
}

/// α(τ, q̃) = 1 − (1 − τ)(1 − q̃) (paper eq. forward).
pub fn per_channel_alpha(tau: &Tensor, q_tilde: &Tensor) -> Result<Tensor> {
    let one_minus_tau = tau_b(&tau.affine(-1.0, 1.0)?)?;
    q_tilde
        .affine(-1.0, 1.0)?
        .broadcast_mul(&one_minus_tau)?
        .affine(-1.0, 1.0)
}

/// x_τ = α ⊙ x₁ + (1 − α) ⊙ ε (paper eq. forward).
pub fn interpolate(x1: &Tensor, eps: &Tensor, alpha: &Tensor) -> Result<Tensor> {
    (alpha * x1)? + (alpha.affine(-1.0, 1.0)? * eps)?
}

/// u_τ(q̃) = (1 − q̃) ⊙ (x₁ − ε): the quality-adjusted velocity target (paper eq. forward). It
/// vanishes on channels with q̃ = 1, which are frozen at x₁.
pub fn quality_adjusted_velocity(x1: &Tensor, eps: &Tensor, q_tilde: &Tensor) -> Result<Tensor> {
    q_tilde.affine(-1.0, 1.0)? * (x1 - eps)?
}

/// Where a training path starts (`train --dit-start`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathStart {
    /// The paper's eq. forward: x₀ = q̃ ⊙ x₁ + (1 − q̃) ⊙ ε, the clean motion wherever the
    /// channel is trusted. The sampler then starts at the observation (eq. qs_init), which is
    /// that start only where the observation has no error.
    #[default]
    Clean,
    /// The sampler's own start, x₀ = q̃ ⊙ ȳ + (1 − q̃) ⊙ ε ([`observation_path`]): the network
    /// learns to carry the observation it is started from to the clean motion. On detected
    /// frames; in a detection gap both paths start from noise (q̂ = 0 there), where the
    /// sampler's output stage starts from the gap's bridge at its decaying quality.
    Observation,
    /// The sampler's start on the finger channels and the paper's on the wrists: x₀ as
    /// [`Observation`](Self::Observation) with ȳ's wrist channels replaced by x₁
    /// ([`observed_fingers`]). The network learns to undo the estimator's finger errors, and to
    /// regenerate the wrists as the paper trains it to.
    Fingers,
}

impl PathStart {
    /// Whether this is the paper's start (which checkpoints leave unwritten).
    pub fn is_clean(&self) -> bool {
        *self == Self::Clean
    }
}

/// The training path from the sampler's start (paper eq. qs_init) to the clean motion:
/// x₀ = q̃ ⊙ ȳ + (1 − q̃) ⊙ ε, x_τ = τ·x₁ + (1 − τ)·x₀ and the velocity target u = x₁ − x₀.
/// Returns (x_τ, u). Where ȳ = x₁ this is paper eq. forward exactly (x_τ = α ⊙ x₁ + (1 − α) ⊙ ε
/// with α = 1 − (1 − τ)(1 − q̃), u = (1 − q̃) ⊙ (x₁ − ε)); where the observation has an error,
/// eq. forward trains from a start the sampler never sees, and this path from the one it does.
/// x₁ = x_τ + (1 − τ)·u still holds, so [`implied_clean`] and the auxiliary losses are unchanged.
pub fn observation_path(
    x1: &Tensor,
    y_bar: &Tensor,
    eps: &Tensor,
    q_tilde: &Tensor,
    tau: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let x0 = quality_aware_init(y_bar, eps, q_tilde)?;
    let t = tau_b(tau)?;
    let x_tau = (x1.broadcast_mul(&t)? + x0.broadcast_mul(&t.affine(-1.0, 1.0)?)?)?;
    let u = (x1 - x0)?;
    Ok((x_tau, u))
}

/// The start's observation for [`PathStart::Fingers`]: ȳ on the finger channels, x₁ on the
/// wrist channels (p, r of each hand), so that [`observation_path`] is paper eq. forward there.
pub fn observed_fingers(y_bar: &Tensor, x1: &Tensor) -> Result<Tensor> {
    let fingers: Vec<u8> = (0..STATE_DIM)
        .map(|c| u8::from(!is_wrist_channel(c)))
        .collect();
    Tensor::from_vec(fingers, STATE_DIM, y_bar.device())?
        .broadcast_as(y_bar.shape())?
        .where_cond(y_bar, x1)
}

/// x̃₁ = x_τ + (1 − τ) v: the clean trajectory implied by a velocity (paper Sec. 3.3, "Training
/// objective"); exact for the true velocity since 1 − α = (1 − τ)(1 − q̃).
pub fn implied_clean(x_tau: &Tensor, v: &Tensor, tau: &Tensor) -> Result<Tensor> {
    x_tau + v.broadcast_mul(&tau_b(&tau.affine(-1.0, 1.0)?)?)?
}

/// L_FM = E‖v_θ − u_τ‖² (paper eq. fm_loss): squared error summed over the 108 channels, mean
/// over batch and frames.
pub fn fm_loss(v: &Tensor, u: &Tensor) -> Result<Tensor> {
    (v - u)?.sqr()?.sum(D::Minus1)?.mean_all()
}

/// L_smooth = 1/(T−2) Σ_t ‖x̃_{t−1} − 2x̃_t + x̃_{t+1}‖² (paper eq. aux_losses), mean over batch.
pub fn smooth_loss(x1_hat: &Tensor) -> Result<Tensor> {
    let t = x1_hat.dim(1)?;
    let acc = ((x1_hat.narrow(1, 0, t - 2)? - (x1_hat.narrow(1, 1, t - 2)? * 2.0)?)?
        + x1_hat.narrow(1, 2, t - 2)?)?;
    acc.sqr()?.sum(D::Minus1)?.mean_all()
}

/// L_wrist = 1/(2T) Σ_t Σ_h ‖p̃^h_t − p^h_t‖² (paper eq. aux_losses), mean over batch.
pub fn wrist_loss(x1_hat: &Tensor, x1: &Tensor) -> Result<Tensor> {
    let p = |x: &Tensor, h: usize| x.narrow(2, h * HAND_DIM + P.start, P.len());
    let l = (p(x1_hat, 0)? - p(x1, 0)?)?.sqr()?.sum(D::Minus1)?;
    let r = (p(x1_hat, 1)? - p(x1, 1)?)?.sqr()?.sum(D::Minus1)?;
    ((l + r)?.mean_all()? * 0.5)?.affine(1.0, 0.0)
}

/// The three terms and their weighted sum L = L_FM + 0.1·L_smooth + 5.0·L_wrist.
pub struct FlowLoss {
    pub total: Tensor,
    pub fm: Tensor,
    pub smooth: Tensor,
    pub wrist: Tensor,
}

/// Training objective for one batch given the model's velocity `v` at (x_τ, τ) and the target
/// `u` of the path x_τ lies on.
pub fn flow_loss(
    v: &Tensor,
    x_tau: &Tensor,
    x1: &Tensor,
    u: &Tensor,
    tau: &Tensor,
) -> Result<FlowLoss> {
    let fm = fm_loss(v, u)?;
    let x1_hat = implied_clean(x_tau, v, tau)?;
    let smooth = smooth_loss(&x1_hat)?;
    let wrist = wrist_loss(&x1_hat, x1)?;
    let total = ((&fm + (&smooth * LAMBDA_SMOOTH)?)? + (&wrist * LAMBDA_WRIST)?)?;
    Ok(FlowLoss {
        total,
        fm,
        smooth,
        wrist,
    })
}

/// x₀ = q̃ ⊙ ȳ + (1 − q̃) ⊙ ε (paper eq. qs_init): each channel starts at the noise level of its
/// own quality, matching the training-time x_τ at τ = 0.
pub fn quality_aware_init(y_bar: &Tensor, eps: &Tensor, q_tilde: &Tensor) -> Result<Tensor> {
    interpolate(y_bar, eps, q_tilde)
}

/// Deterministic explicit Euler over τ ∈ [0, 1] in `steps` equal steps: x ← x + Δτ·v(x, τ).
pub fn euler_solve(
    x0: &Tensor,
    steps: usize,
    mut velocity: impl FnMut(&Tensor, f64) -> Result<Tensor>,
) -> Result<Tensor> {
    let dt = 1.0 / steps as f64;
    let mut x = x0.clone();
    for i in 0..steps {
        let v = velocity(&x, i as f64 * dt)?;
        x = (x + (v * dt)?)?;
    }
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn rand(shape: (usize, usize, usize), seed: u64) -> Tensor {
        let mut r = stablehand_rng::Rng::new(seed);
        let n = shape.0 * shape.1 * shape.2;
        Tensor::from_vec(
            (0..n).map(|_| r.normal() as f32).collect::<Vec<_>>(),
            shape,
            &Device::Cpu,
        )
        .unwrap()
    }

    fn uniform(shape: (usize, usize, usize), seed: u64) -> Tensor {
        let mut r = stablehand_rng::Rng::new(seed);
        let n = shape.0 * shape.1 * shape.2;
        Tensor::from_vec(
            (0..n).map(|_| r.uniform() as f32).collect::<Vec<_>>(),
            shape,
            &Device::Cpu,
        )
        .unwrap()
    }

    fn v(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    const S: (usize, usize, usize) = (2, 5, 108);

    #[test]
    fn alpha_and_target_match_the_closed_form_bitwise() {
        let (x1, eps, q) = (rand(S, 1), rand(S, 2), uniform(S, 3));
        let tau = Tensor::new(&[0.25f32, 0.8], &Device::Cpu).unwrap();
        let (a, u, xt) = {
            let a = per_channel_alpha(&tau, &q).unwrap();
            let xt = interpolate(&x1, &eps, &a).unwrap();
            (
                v(&a),
                v(&quality_adjusted_velocity(&x1, &eps, &q).unwrap()),
                v(&xt),
            )
        };
        let (x1v, ev, qv) = (v(&x1), v(&eps), v(&q));
        for i in 0..x1v.len() {
            let t = if i < 5 * 108 { 0.25f32 } else { 0.8 };
            let alpha = 1.0 - (1.0 - t) * (1.0 - qv[i]);
            assert!((a[i] - alpha).abs() < 1e-6);
            assert!((xt[i] - (alpha * x1v[i] + (1.0 - alpha) * ev[i])).abs() < 1e-5);
            assert!((u[i] - (1.0 - qv[i]) * (x1v[i] - ev[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn zero_quality_is_standard_conditional_flow_matching() {
        let (x1, eps) = (rand(S, 4), rand(S, 5));
        let q = Tensor::zeros(S, DType::F32, &Device::Cpu).unwrap();
        let tau = Tensor::new(&[0.3f32, 0.6], &Device::Cpu).unwrap();
        let xt = v(&interpolate(&x1, &eps, &per_channel_alpha(&tau, &q).unwrap()).unwrap());
        let u = v(&quality_adjusted_velocity(&x1, &eps, &q).unwrap());
        let (x1v, ev) = (v(&x1), v(&eps));
        for i in 0..xt.len() {
            let t = if i < 5 * 108 { 0.3f32 } else { 0.6 };
            assert!((xt[i] - (t * x1v[i] + (1.0 - t) * ev[i])).abs() < 1e-5);
            assert!((u[i] - (x1v[i] - ev[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn full_quality_freezes_the_channel() {
        let (x1, eps) = (rand(S, 6), rand(S, 7));
        let q = Tensor::ones(S, DType::F32, &Device::Cpu).unwrap();
        let tau = Tensor::new(&[0.0f32, 0.5], &Device::Cpu).unwrap();
        assert_eq!(
            v(&interpolate(&x1, &eps, &per_channel_alpha(&tau, &q).unwrap()).unwrap()),
            v(&x1)
        );
        assert!(
            v(&quality_adjusted_velocity(&x1, &eps, &q).unwrap())
                .iter()
                .all(|&x| x == 0.0)
        );
        assert_eq!(v(&quality_aware_init(&x1, &eps, &q).unwrap()), v(&x1));
    }

    #[test]
    fn implied_clean_recovers_x1_for_the_true_velocity() {
        let (x1, eps, q) = (rand(S, 8), rand(S, 9), uniform(S, 10));
        let tau = Tensor::new(&[0.1f32, 0.7], &Device::Cpu).unwrap();
        let xt = interpolate(&x1, &eps, &per_channel_alpha(&tau, &q).unwrap()).unwrap();
        let u = quality_adjusted_velocity(&x1, &eps, &q).unwrap();
        let back = v(&implied_clean(&xt, &u, &tau).unwrap());
        for (a, b) in back.iter().zip(v(&x1)) {
            assert!((a - b).abs() < 1e-5);
        }
        // With the true velocity and x̃₁ = x₁ both auxiliary terms reduce to their closed forms.
        let l = flow_loss(&u, &xt, &x1, &u, &tau).unwrap();
        assert!(l.fm.to_scalar::<f32>().unwrap() < 1e-10);
        assert!(l.wrist.to_scalar::<f32>().unwrap() < 1e-9);
    }

    #[test]
    fn the_observation_path_is_eq_forward_for_an_exact_observation() {
        let (x1, eps, q) = (rand(S, 15), rand(S, 16), uniform(S, 17));
        let tau = Tensor::new(&[0.2f32, 0.9], &Device::Cpu).unwrap();
        let (xt, u) = observation_path(&x1, &x1, &eps, &q, &tau).unwrap();
        let paper = interpolate(&x1, &eps, &per_channel_alpha(&tau, &q).unwrap()).unwrap();
        let target = quality_adjusted_velocity(&x1, &eps, &q).unwrap();
        for (a, b) in v(&xt).iter().zip(v(&paper)) {
            assert!((a - b).abs() < 1e-5);
        }
        for (a, b) in v(&u).iter().zip(v(&target)) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn the_fingers_start_takes_the_observation_on_finger_channels_only() {
        let (x1, y) = (rand(S, 22), rand(S, 23));
        let mixed = v(&observed_fingers(&y, &x1).unwrap());
        let (x1v, yv) = (v(&x1), v(&y));
        for i in 0..mixed.len() {
            // Channel c of a hand: 0..3 the wrist position, 3..9 its rotation, then the fingers.
            let wrist = i % 54 < 9;
            let want = if wrist { x1v[i] } else { yv[i] };
            assert_eq!(mixed[i], want, "channel {}", i % 108);
        }
    }

    #[test]
    fn the_observation_path_starts_where_the_sampler_does_and_ends_at_x1() {
        let (x1, y, eps, q) = (rand(S, 18), rand(S, 19), rand(S, 20), uniform(S, 21));
        let x0 = v(&quality_aware_init(&y, &eps, &q).unwrap());
        let zero = Tensor::zeros(2, DType::F32, &Device::Cpu).unwrap();
        let (start, u) = observation_path(&x1, &y, &eps, &q, &zero).unwrap();
        let (x1v, yv, ev, qv) = (v(&x1), v(&y), v(&eps), v(&q));
        for i in 0..x0.len() {
            // x₀ = q̃ȳ + (1 − q̃)ε by hand, and u = x₁ − x₀.
            let by_hand = qv[i] * yv[i] + (1.0 - qv[i]) * ev[i];
            assert!((x0[i] - by_hand).abs() < 1e-5);
            assert!((v(&start)[i] - by_hand).abs() < 1e-5);
            assert!((v(&u)[i] - (x1v[i] - by_hand)).abs() < 1e-5);
        }
        // Mid-path, x_τ lies on the line from x₀ to x₁ and the true velocity implies x₁.
        let tau = Tensor::new(&[0.35f32, 0.6], &Device::Cpu).unwrap();
        let (xt, u) = observation_path(&x1, &y, &eps, &q, &tau).unwrap();
        let xtv = v(&xt);
        for i in 0..xtv.len() {
            let t = if i < 5 * 108 { 0.35f32 } else { 0.6 };
            assert!((xtv[i] - (t * x1v[i] + (1.0 - t) * x0[i])).abs() < 1e-5);
        }
        for (a, b) in v(&implied_clean(&xt, &u, &tau).unwrap()).iter().zip(&x1v) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn euler_hits_analytic_endpoints() {
        // dx/dτ = 3τ² from 0 gives x(1) = 1; Euler with 1000 steps is within O(1/n).
        let x0 = Tensor::zeros((1, 1, 1), DType::F32, &Device::Cpu).unwrap();
        let end = euler_solve(&x0, 1000, |x, t| x.ones_like()?.affine(3.0 * t * t, 0.0)).unwrap();
        assert!((v(&end)[0] - 1.0).abs() < 2e-3);
        // A constant field is integrated exactly.
        let c = euler_solve(&x0, 7, |x, _| x.ones_like()?.affine(2.5, 0.0)).unwrap();
        assert!((v(&c)[0] - 2.5).abs() < 1e-6);
    }

    #[test]
    fn channels_with_full_quality_stay_at_the_observation_through_the_solve() {
        // The exact velocity field of the per-channel path, (1 − q̃)(x₁ − ε)/(…) written as
        // the conditional field u(x, τ) = (1 − q̃)(x₁ − x)/(1 − α): zero wherever q̃ = 1.
        let (y, eps) = (rand(S, 11), rand(S, 12));
        let mut qv = v(&uniform(S, 13));
        for (i, q) in qv.iter_mut().enumerate() {
            if i % 3 == 0 {
                *q = 1.0;
            }
        }
        let q = Tensor::from_vec(qv.clone(), S, &Device::Cpu).unwrap();
        let x1 = rand(S, 14);
        let x0 = quality_aware_init(&y, &eps, &q).unwrap();
        let end = euler_solve(&x0, 20, |x, t| {
            let tau = Tensor::full(t as f32, 2, &Device::Cpu)?;
            let one_minus_alpha = per_channel_alpha(&tau, &q)?.affine(-1.0, 1.0)?;
            let gap = (&x1 - x)?;
            // (1 − q̃)(x₁ − x)/(1 − α) with 1 − α = (1 − τ)(1 − q̃): (x₁ − x)/(1 − τ) off frozen channels.
            let vel = (q.affine(-1.0, 1.0)? * gap)?.div(&(one_minus_alpha + 1e-12)?)?;
            Ok(vel)
        })
        .unwrap();
        let (e, yv, x1v) = (v(&end), v(&y), v(&x1));
        for i in 0..e.len() {
            if qv[i] == 1.0 {
                assert_eq!(e[i], yv[i], "frozen channel {i} moved");
            } else {
                assert!((e[i] - x1v[i]).abs() < 1e-3, "channel {i} did not reach x1");
            }
        }
    }
}
