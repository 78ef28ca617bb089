//! Temporal smoothing of hand tracks: a Whittaker–Henderson smoother (weighted least squares
//! with a penalty on second differences), applied per channel to positions and finger angles and
//! to the rotation matrix's entries, which are then projected back onto SO(3).
//!
//! Not a paper equation: an output stage of the pipeline (the sampler's `--smooth-hz`). It is
//! linear in the track and acts on time only, so it commutes with any rigid change of the world
//! frame (the equivariance the pipeline promises), and it reproduces linear motion exactly.

use crate::Mat3;
use crate::rotation::{Rot6Convention, matrix_to_6d, orthonormalize};
use crate::state::{HandState, P, R, THETA};

/// The λ whose smoother halves a sinusoid of `cutoff_hz` (sampled at `fps`) in the interior of
/// a uniformly weighted track: the gain at angular frequency ω is 1 / (1 + λ (2 − 2 cos ω)²).
/// Non-positive cutoffs, or ones at or above Nyquist, give 0 (no smoothing).
pub fn lambda_for_cutoff(cutoff_hz: f64, fps: f64) -> f64 {
    if !(cutoff_hz > 0.0 && fps > 0.0 && cutoff_hz < fps / 2.0) {
        return 0.0;
    }
    let omega = std::f64::consts::TAU * cutoff_hz / fps;
    (2.0 - 2.0 * omega.cos()).powi(-2)
}

/// x = argmin Σ_t w_t (x_t − y_t)² + λ Σ_t (x_{t−1} − 2 x_t + x_{t+1})², solved exactly by a
/// banded (pentadiagonal) Cholesky factorisation in O(T).
///
/// Frames of weight 0 are filled by the penalty alone (a cubic-spline-like bridge across a
/// gap, linear extrapolation beyond the ends). The problem is determined only when at least two
/// frames have positive weight (a straight line is otherwise free): with fewer, or λ = 0, or
/// non-finite input, `y` comes back unchanged.
pub fn whittaker(y: &[f64], w: &[f64], lambda: f64) -> Vec<f64> {
    let n = y.len();
    let weighted = w.iter().filter(|&&v| v > 0.0).count();
    let finite = y.iter().chain(w).all(|v| v.is_finite()) && lambda.is_finite();
    if lambda <= 0.0 || n < 3 || weighted < 2 || w.len() != n || !finite {
        return y.to_vec();
    }
    // Lower band of A = diag(w) + λ DᵀD: a[i][d] = A(i, i − d), d = 0, 1, 2.
    let mut a: Vec<[f64; 3]> = w.iter().map(|&wi| [wi.max(0.0), 0.0, 0.0]).collect();
    const D: [f64; 3] = [1.0, -2.0, 1.0];
    for r in 0..n - 2 {
        for i in 0..3 {
            for j in 0..=i {
                a[r + i][i - j] += lambda * D[i] * D[j];
            }
        }
    }
    // Cholesky A = L Lᵀ in place (l[i][d] = L(i, i − d)).
    let mut l = a;
    for i in 0..n {
        for d in (0..=2.min(i)).rev() {
            let j = i - d;
            let mut s = l[i][d];
            for k in j.saturating_sub(2).max(i.saturating_sub(2))..j {
                s -= l[i][i - k] * l[j][j - k];
            }
            l[i][d] = if d == 0 {
                s.max(f64::MIN_POSITIVE).sqrt()
            } else {
                s / l[j][0]
            };
        }
    }
    // L z = W y, then Lᵀ x = z.
    let mut x: Vec<f64> = y.iter().zip(w).map(|(y, w)| y * w.max(0.0)).collect();
    for i in 0..n {
        for d in 1..=2.min(i) {
            x[i] -= l[i][d] * x[i - d];
        }
        x[i] /= l[i][0];
    }
    for i in (0..n).rev() {
        for d in 1..=2.min(n - 1 - i) {
            x[i] -= l[i + d][d] * x[i + d];
        }
        x[i] /= l[i][0];
    }
    x
}

/// Smooth one hand's track with [`whittaker`] at `lambda`: wrist position and the 45 finger
/// angles channel by channel, the rotation through its nine matrix entries, projected back to the
/// nearest rotation. Frames without a state (`None`, or one whose rotation does not decode) weigh
/// nothing and come back `None`; a track with fewer than two states comes back as it is.
pub fn smooth_track(track: &[Option<HandState>], lambda: f64) -> Vec<Option<HandState>> {
    let rots: Vec<Option<Mat3>> = track
        .iter()
        .map(|s| s.and_then(|s| s.rotation().ok()))
        .collect();
    let w: Vec<f64> = rots
        .iter()
        .map(|r| f64::from(u8::from(r.is_some())))
        .collect();
    let channel = |f: &dyn Fn(&HandState, &Mat3) -> f64| -> Vec<f64> {
        let y: Vec<f64> = track
            .iter()
            .zip(&rots)
            .map(|(s, r)| match (s, r) {
                (Some(s), Some(r)) => f(s, r),
                _ => 0.0,
            })
            .collect();
        whittaker(&y, &w, lambda)
    };
    let p: Vec<Vec<f64>> = P.map(|c| channel(&|s, _| s.0[c])).collect();
    let theta: Vec<Vec<f64>> = THETA.map(|c| channel(&|s, _| s.0[c])).collect();
    let m: Vec<Vec<f64>> = (0..9).map(|e| channel(&|_, r| r[(e / 3, e % 3)])).collect();
    (0..track.len())
        .map(|t| {
            rots[t]?;
            let rot = orthonormalize(&Mat3::from_fn(|i, j| m[3 * i + j][t]));
            let mut s = [0.0; crate::state::HAND_DIM];
            for (k, c) in P.enumerate() {
                s[c] = p[k][t];
            }
            for (k, c) in THETA.enumerate() {
                s[c] = theta[k][t];
            }
            s[R].copy_from_slice(&matrix_to_6d(&rot, Rot6Convention::Columns));
            Some(HandState(s))
        })
        .collect()
}

/// [`smooth_track`] for both hands of a two-hand track.
pub fn smooth_hands(frames: &[[Option<HandState>; 2]], lambda: f64) -> Vec<[Option<HandState>; 2]> {
    let [l, r] = [0, 1].map(|h| {
        let track: Vec<Option<HandState>> = frames.iter().map(|f| f[h]).collect();
        smooth_track(&track, lambda)
    });
    l.into_iter().zip(r).map(|(l, r)| [l, r]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec3;
    use crate::rotation::axis_angle_to_matrix;

    #[test]
    fn the_cutoff_halves_a_sinusoid_in_the_interior() {
        let (fps, hz) = (30.0, 3.0);
        let lambda = lambda_for_cutoff(hz, fps);
        let omega = std::f64::consts::TAU * hz / fps;
        let y: Vec<f64> = (0..600).map(|t| (omega * t as f64).cos()).collect();
        let x = whittaker(&y, &vec![1.0; 600], lambda);
        for t in 250..350 {
            assert!(
                (x[t] - 0.5 * y[t]).abs() < 1e-6,
                "frame {t}: {} vs {}",
                x[t],
                y[t]
            );
        }
        // A slow sinusoid passes almost unchanged: gain 1 / (1 + λ (2 − 2 cos ω)²).
        let slow = std::f64::consts::TAU * 0.3 / fps;
        let gain = 1.0 / (1.0 + lambda * (2.0 - 2.0 * slow.cos()).powi(2));
        let y: Vec<f64> = (0..600).map(|t| (slow * t as f64).sin()).collect();
        let x = whittaker(&y, &vec![1.0; 600], lambda);
        for t in 250..350 {
            assert!((x[t] - gain * y[t]).abs() < 1e-6);
        }
        assert!(gain > 0.99);
        assert_eq!(lambda_for_cutoff(0.0, fps), 0.0);
        assert_eq!(lambda_for_cutoff(15.0, fps), 0.0);
    }

    #[test]
    fn lines_are_kept_and_gaps_in_a_line_are_bridged_exactly() {
        let y: Vec<f64> = (0..40).map(|t| 0.3 - 0.05 * t as f64).collect();
        let mut w = vec![1.0; 40];
        // A gap in the middle and one at the end, filled with junk that must not matter.
        let mut yj = y.clone();
        for t in (10..20).chain(35..40) {
            w[t] = 0.0;
            yj[t] = 99.0;
        }
        for lambda in [0.5, 10.0, 1e4] {
            let x = whittaker(&yj, &w, lambda);
            for t in 0..40 {
                assert!((x[t] - y[t]).abs() < 1e-9, "λ {lambda}, frame {t}");
            }
        }
    }

    #[test]
    fn it_solves_the_normal_equations() {
        // Against a dense solve of (W + λ DᵀD) x = W y.
        let n = 9;
        let y: Vec<f64> = (0..n).map(|t| ((t * 7) % 5) as f64 - 2.0).collect();
        let w: Vec<f64> = (0..n)
            .map(|t| if t == 4 { 0.0 } else { 0.5 + (t % 3) as f64 })
            .collect();
        let lambda = 2.5;
        let mut a =
            nalgebra::DMatrix::<f64>::from_diagonal(&nalgebra::DVector::from_vec(w.clone()));
        for r in 0..n - 2 {
            let d = [1.0, -2.0, 1.0];
            for i in 0..3 {
                for j in 0..3 {
                    a[(r + i, r + j)] += lambda * d[i] * d[j];
                }
            }
        }
        let b = nalgebra::DVector::from_iterator(n, y.iter().zip(&w).map(|(y, w)| y * w));
        let want = a.lu().solve(&b).expect("nonsingular");
        let got = whittaker(&y, &w, lambda);
        for t in 0..n {
            assert!((got[t] - want[t]).abs() < 1e-10, "frame {t}");
        }
        // Undetermined or switched off: unchanged.
        assert_eq!(whittaker(&y, &[0.0; 9], lambda), y);
        assert_eq!(whittaker(&y, &w, 0.0), y);
    }

    fn state(t: f64) -> HandState {
        let r = axis_angle_to_matrix(&Vec3::new(0.2 + 0.3 * t.sin(), 0.1 * t, -0.4));
        let theta: [f64; 45] = std::array::from_fn(|k| 0.1 * (k as f64 + t).sin());
        HandState::new(&Vec3::new(0.1 * t, 0.4, -0.2 * t.cos()), &r, &theta)
    }

    #[test]
    fn smoothing_a_track_commutes_with_a_rigid_change_of_frame() {
        let track: Vec<Option<HandState>> = (0..60)
            .map(|t| (t % 11 != 3).then(|| state(0.15 * t as f64 + 0.02 * ((t * 13) % 7) as f64)))
            .collect();
        let q = axis_angle_to_matrix(&Vec3::new(0.7, -1.1, 0.4));
        let c = Vec3::new(1.5, -0.3, 2.0);
        let moved = |s: &HandState| {
            let r = q * s.rotation().expect("valid");
            HandState::new(&(q * s.wrist() + c), &r, &s.theta())
        };
        let lambda = lambda_for_cutoff(3.0, 30.0);
        let a: Vec<_> = smooth_track(&track, lambda)
            .iter()
            .map(|s| s.map(|s| moved(&s)))
            .collect();
        let b = smooth_track(
            &track
                .iter()
                .map(|s| s.map(|s| moved(&s)))
                .collect::<Vec<_>>(),
            lambda,
        );
        for (t, (a, b)) in a.iter().zip(&b).enumerate() {
            assert_eq!(
                a.is_some(),
                track[t].is_some(),
                "frame {t} keeps its presence"
            );
            if let (Some(a), Some(b)) = (a, b) {
                for k in 0..crate::state::HAND_DIM {
                    assert!((a.0[k] - b.0[k]).abs() < 1e-9, "frame {t}, channel {k}");
                }
                let r = a.rotation().expect("valid");
                assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-9);
            }
        }
        // It does smooth: the mean squared second difference of the wrist drops.
        let rough = |tr: &[Option<HandState>]| {
            let w: Vec<Vec3> = tr.iter().flatten().map(|s| s.wrist()).collect();
            w.windows(3)
                .map(|v| (v[0] - 2.0 * v[1] + v[2]).norm_squared())
                .sum::<f64>()
        };
        let smoothed = smooth_track(&track, lambda);
        assert!(rough(&smoothed) < 0.5 * rough(&track));
    }
}
