//! A depth prior for a monocular estimator: its error along the viewing ray is large (a few
//! percent of the distance, slow and biased per detection run), while a working hand's distance
//! to the head changes little over a few seconds. Two steps, both along each ray: the offset
//! each detection run re-locks at ([`run_offsets`]), then the running mean's shrinkage
//! ([`shrink_depth`]). Not a paper equation: an output-stage step of this project (README,
//! Results on real motion).

use crate::{CameraPose, HandState};

/// The edge of a detection run that [`run_offsets`] compares across a gap, frames: short, so
/// the hand moves little within it.
pub const RUN_EDGE: usize = 3;

/// The running mean of [`shrink_depth`] reaches this far either side, seconds (4 s in all):
/// longer than a monocular estimator's depth error stays correlated, shorter than a wearer takes
/// to lean in or step back.
pub const HALF_WINDOW_S: f64 = 2.0;

/// The depth prior of one upstream estimator at one frame rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthPrior {
    /// The estimator's depth error, standard deviation, metres.
    pub sd: f64,
    /// Frames either side of the running mean.
    pub half_window: usize,
    /// How much a detection run's depth offset varies from run to run, standard deviation as a
    /// fraction of the distance ([`run_offsets`]); 0 leaves the runs alone.
    pub run_sd: f64,
    /// How fast a hand's true distance to the camera may change across a gap, metres per frame
    /// ([`run_offsets`]).
    pub change_per_frame: f64,
}

impl DepthPrior {
    /// `sd` metres at `fps` frames per second, the window [`HALF_WINDOW_S`] either side; runs
    /// re-lock with an offset of `run_sd` of the distance, and the distance changes across a
    /// gap at up to `change` m/s.
    pub fn new(sd: f64, run_sd: f64, change: f64, fps: f64) -> Self {
        Self {
            sd,
            half_window: (HALF_WINDOW_S * fps).round().max(1.0) as usize,
            run_sd,
            change_per_frame: change / fps,
        }
    }

    /// [`run_offsets`] taken off each frame's distance, then [`shrink_depth`].
    pub fn apply(&self, track: &mut [HandState], cams: &[CameraPose], detected: &[bool]) {
        let n = track.len().min(cams.len()).min(detected.len());
        let dist: Vec<f64> = (0..n)
            .map(|t| (track[t].wrist() - cams[t].centre).norm())
            .collect();
        if self.run_sd > 0.0 && dist.iter().all(|&d| d > 1e-9) {
            let offsets = run_offsets(&dist, &detected[..n], self);
            for t in 0..n {
                let ray = track[t].wrist() - cams[t].centre;
                track[t].shift_wrist(&(ray * (-offsets[t] / dist[t])));
            }
        }
        shrink_depth(track, cams, detected, self.sd, self.half_window);
    }
}

/// The depth offset each detection run re-locks at, per frame (metres, to be taken off the
/// distance): a real estimator re-detecting a hand settles at a new depth, a few percent off.
///
/// Gaussian model of one hand's distances `dist` to the camera: run k carries an offset
/// b_k ~ N(0, (ρ d̄)²), ρ = `prior.run_sd`, d̄ the median distance on detected frames. Across the
/// gap between runs k and k+1 the jump J_k between the means of the [`RUN_EDGE`] frames either
/// side is b_{k+1} − b_k plus the edges' depth noise (`prior.sd` per frame) plus the hand's true
/// change over the L_k frames between the edges' centres (up to `prior.change_per_frame` per
/// frame): J_k ~ N(b_{k+1} − b_k, s_k²), s_k² = sd² (1/m_k + 1/m_{k+1}) + (v L_k)². The
/// posterior mean of b minimises Σ_k (J_k − b_{k+1} + b_k)² / s_k² + Σ_k b_k² / (ρ d̄)², a
/// tridiagonal system. Runs keep their offset; a gap's frames move from one edge's offset to
/// the other's linearly, and frames before the first run or after the last keep its offset.
/// With fewer than two runs every offset is 0. Only distances enter.
pub fn run_offsets(dist: &[f64], detected: &[bool], prior: &DepthPrior) -> Vec<f64> {
    let n = dist.len().min(detected.len());
    let runs = crate::world::runs(&detected[..n]);
    let mut offsets = vec![0.0; n];
    if runs.len() < 2 || prior.run_sd <= 0.0 {
        return offsets;
    }
    let mut seen: Vec<f64> = runs
        .iter()
        .flat_map(|r| &dist[r.clone()])
        .copied()
        .collect();
    seen.sort_by(f64::total_cmp);
    let prior_var = (prior.run_sd * seen[seen.len() / 2]).powi(2);
    let mean = |r: std::ops::Range<usize>| dist[r.clone()].iter().sum::<f64>() / r.len() as f64;
    // The normal equations: diagonal `a`, off-diagonal `c` (a[k], c[k] = M(k, k+1)), rhs `y`.
    let k = runs.len();
    let (mut a, mut c, mut y) = (vec![1.0 / prior_var; k], vec![0.0; k - 1], vec![0.0; k]);
    for j in 0..k - 1 {
        let (before, after) = (&runs[j], &runs[j + 1]);
        let (m0, m1) = (RUN_EDGE.min(before.len()), RUN_EDGE.min(after.len()));
        let jump = mean(after.start..after.start + m1) - mean(before.end - m0..before.end);
        let lag = (after.start as f64 + m1 as f64 / 2.0) - (before.end as f64 - m0 as f64 / 2.0);
        let var = prior.sd.powi(2) * (1.0 / m0 as f64 + 1.0 / m1 as f64)
            + (prior.change_per_frame * lag).powi(2);
        let w = 1.0 / var.max(1e-18);
        a[j] += w;
        a[j + 1] += w;
        c[j] = -w;
        y[j] -= w * jump;
        y[j + 1] += w * jump;
    }
    // Thomas algorithm (the matrix is symmetric positive definite).
    for j in 1..k {
        let f = c[j - 1] / a[j - 1];
        a[j] -= f * c[j - 1];
        y[j] -= f * y[j - 1];
    }
    let mut b = vec![0.0; k];
    b[k - 1] = y[k - 1] / a[k - 1];
    for j in (0..k - 1).rev() {
        b[j] = (y[j] - c[j] * b[j + 1]) / a[j];
    }
    for (j, run) in runs.iter().enumerate() {
        offsets[run.clone()].fill(b[j]);
        let Some(after) = runs.get(j + 1) else {
            offsets[run.end..].fill(b[j]);
            continue;
        };
        let span = (after.start + 1 - run.end) as f64;
        for (i, o) in offsets[run.end..after.start].iter_mut().enumerate() {
            *o = b[j] + (b[j + 1] - b[j]) * (i + 1) as f64 / span;
        }
    }
    offsets[..runs[0].start].fill(b[0]);
    offsets
}

/// Empirical-Bayes shrinkage of one hand's distance to the camera toward its running mean.
///
/// Per frame t, the wrist's distance d_t = ‖p_t − c_t‖ to the camera centre c_t is split into a
/// running mean m_t (over frames t ± `half_window`, clipped at the clip's ends) and a deviation
/// x_t = d_t − m_t. The deviations on detected frames have a variance v = var(x), the true
/// motion's and the estimator's depth error's together; with the estimator's depth error of
/// standard deviation `sd` (metres), the Gaussian posterior mean keeps the fraction
/// 1 − w of each deviation, w = min(1, sd² / v). The hand moves along its ray from the camera:
/// p_t ← c_t + (p_t − c_t) · (m_t + (1 − w) x_t) / d_t, rigidly (only the wrist translation
/// changes), so the image position is kept. Frames in gaps move with the same w. A hand with
/// fewer than two detected frames, `sd` ≤ 0 or a wrist at the camera centre is left as it is.
/// Only distances enter, so the step commutes with any rigid change of the world.
pub fn shrink_depth(
    track: &mut [HandState],
    cams: &[CameraPose],
    detected: &[bool],
    sd: f64,
    half_window: usize,
) {
    let n = track.len().min(cams.len()).min(detected.len());
    if sd <= 0.0 || detected[..n].iter().filter(|&&d| d).count() < 2 {
        return;
    }
    let dist: Vec<f64> = (0..n)
        .map(|t| (track[t].wrist() - cams[t].centre).norm())
        .collect();
    if dist.iter().any(|&d| d < 1e-9) {
        return;
    }
    let mut prefix = vec![0.0; n + 1];
    for t in 0..n {
        prefix[t + 1] = prefix[t] + dist[t];
    }
    let mean: Vec<f64> = (0..n)
        .map(|t| {
            let (a, b) = (t.saturating_sub(half_window), (t + half_window + 1).min(n));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect();
    let seen: Vec<f64> = (0..n)
        .filter(|&t| detected[t])
        .map(|t| dist[t] - mean[t])
        .collect();
    let mu = seen.iter().sum::<f64>() / seen.len() as f64;
    let var = seen.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / seen.len() as f64;
    let w = (sd * sd / var.max(1e-18)).min(1.0);
    for t in 0..n {
        let target = mean[t] + (1.0 - w) * (dist[t] - mean[t]);
        let ray = track[t].wrist() - cams[t].centre;
        track[t].shift_wrist(&(ray * (target / dist[t] - 1.0)));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Mat3, Vec3};

    fn hand_at(p: Vec3) -> HandState {
        let mut s = HandState([0.0; crate::state::HAND_DIM]);
        s.shift_wrist(&p);
        s
    }

    #[test]
    fn deviations_keep_one_minus_sd_squared_over_their_variance() {
        // Camera at the origin, the hand on the x axis at 0.5 m ± 0.02 m alternating: the
        // running mean over the whole clip is 0.5 m, the deviations' variance 0.0004 m².
        let n = 40;
        let cams = vec![CameraPose::IDENTITY; n];
        let d = |t: usize| 0.5 + if t.is_multiple_of(2) { 0.02 } else { -0.02 };
        let mut track: Vec<HandState> =
            (0..n).map(|t| hand_at(Vec3::new(d(t), 0.0, 0.0))).collect();
        let detected = vec![true; n];
        shrink_depth(&mut track, &cams, &detected, 0.01, n);
        let w = 0.01f64.powi(2) / 0.02f64.powi(2);
        for (t, s) in track.iter().enumerate() {
            let want = 0.5 + (1.0 - w) * (d(t) - 0.5);
            assert!((s.wrist().x - want).abs() < 1e-12, "frame {t}");
            assert!(s.wrist().y.abs() < 1e-12 && s.wrist().z.abs() < 1e-12);
        }
    }

    #[test]
    fn moves_along_the_ray_and_commutes_with_a_rigid_change_of_the_world() {
        let n = 30;
        let cam = |t: usize| CameraPose {
            rotation: Mat3::identity(),
            centre: Vec3::new(0.01 * t as f64, 0.0, 1.5),
        };
        let cams: Vec<CameraPose> = (0..n).map(cam).collect();
        let hand = |t: usize| {
            let s = t as f64;
            Vec3::new(
                0.3 + 0.01 * s,
                0.2 * (0.3 * s).sin(),
                1.0 + 0.05 * (0.7 * s).cos(),
            )
        };
        let detected: Vec<bool> = (0..n).map(|t| t % 7 != 3).collect();
        let mut a: Vec<HandState> = (0..n).map(|t| hand_at(hand(t))).collect();
        shrink_depth(&mut a, &cams, &detected, 0.02, 5);
        // Along the ray: the direction from the camera is kept.
        for t in 0..n {
            let (before, after) = (hand(t) - cams[t].centre, a[t].wrist() - cams[t].centre);
            assert!(
                before.normalize().dot(&after.normalize()) > 1.0 - 1e-12,
                "frame {t}"
            );
        }
        // A rigid change g of the world: shrink(g·x) = g·shrink(x).
        let r = crate::rotation::axis_angle_to_matrix(&Vec3::new(0.3, -1.1, 0.4));
        let off = Vec3::new(2.0, -1.0, 0.5);
        let moved: Vec<CameraPose> = cams.iter().map(|c| c.moved(&r, &off)).collect();
        let mut b: Vec<HandState> = (0..n).map(|t| hand_at(r * hand(t) + off)).collect();
        shrink_depth(&mut b, &moved, &detected, 0.02, 5);
        for t in 0..n {
            assert!(
                (b[t].wrist() - (r * a[t].wrist() + off)).norm() < 1e-12,
                "frame {t}"
            );
        }
    }

    #[test]
    fn two_runs_split_their_jump_by_the_closed_form() {
        // Runs at 0.50 m (frames 0..10) and 0.54 m (14..20), a gap of 4 frames: J = 0.04 m,
        // the edges' centres L = 14 + 1.5 − (10 − 1.5) = 7 frames apart. With M = [[p + w, −w],
        // [−w, p + w]], p = 1/(ρ d̄)², w = 1/s², the posterior mean is b₁ = −b₀ = wJ/(p + 2w).
        let dist: Vec<f64> = (0..20).map(|t| if t < 12 { 0.50 } else { 0.54 }).collect();
        let detected: Vec<bool> = (0..20).map(|t| !(10..14).contains(&t)).collect();
        let prior = DepthPrior::new(0.01, 0.03, 0.3, 30.0);
        let b = run_offsets(&dist, &detected, &prior);
        let s2 = 0.01f64.powi(2) * (2.0 / 3.0) + (0.01 * 7.0f64).powi(2);
        let median = 0.50; // the 9th of the 16 detected distances, sorted
        let (p, w) = (1.0 / (0.03f64 * median).powi(2), 1.0 / s2);
        let b1 = w * 0.04 / (p + 2.0 * w);
        // Runs keep their offset; inside the gap, linearly from one edge's offset to the other's.
        for (t, b) in b.iter().enumerate() {
            let want = match t {
                0..10 => -b1,
                10..14 => -b1 + 2.0 * b1 * (t - 9) as f64 / 5.0,
                _ => b1,
            };
            assert!((b - want).abs() < 1e-12, "frame {t}");
        }
        // The same jump across a longer gap tells less about the offsets.
        let far: Vec<bool> = (0..20).map(|t| !(6..16).contains(&t)).collect();
        assert!(run_offsets(&dist, &far, &prior)[0].abs() < b1);
    }

    #[test]
    fn the_prior_moves_along_the_ray_and_commutes_with_a_rigid_change_of_the_world() {
        let n = 40;
        let cams: Vec<CameraPose> = (0..n)
            .map(|t| CameraPose {
                rotation: Mat3::identity(),
                centre: Vec3::new(0.01 * t as f64, 0.0, 1.5),
            })
            .collect();
        // Three runs, each re-locked 3 cm nearer or farther.
        let hand = |t: usize| {
            let s = t as f64;
            let relock = [0.0, 0.03, -0.03][t / 14];
            Vec3::new(0.3 + 0.01 * s, 0.1 * (0.3 * s).sin(), 1.0 + relock)
        };
        let detected: Vec<bool> = (0..n).map(|t| t % 14 > 2).collect();
        let prior = DepthPrior::new(0.01, 0.03, 0.2, 30.0);
        let mut a: Vec<HandState> = (0..n).map(|t| hand_at(hand(t))).collect();
        prior.apply(&mut a, &cams, &detected);
        for t in 0..n {
            let (before, after) = (hand(t) - cams[t].centre, a[t].wrist() - cams[t].centre);
            assert!(
                before.normalize().dot(&after.normalize()) > 1.0 - 1e-12,
                "frame {t}"
            );
        }
        let r = crate::rotation::axis_angle_to_matrix(&Vec3::new(-0.4, 0.9, 1.3));
        let off = Vec3::new(-1.0, 3.0, 0.2);
        let moved: Vec<CameraPose> = cams.iter().map(|c| c.moved(&r, &off)).collect();
        let mut b: Vec<HandState> = (0..n).map(|t| hand_at(r * hand(t) + off)).collect();
        prior.apply(&mut b, &moved, &detected);
        for t in 0..n {
            assert!(
                (b[t].wrist() - (r * a[t].wrist() + off)).norm() < 1e-12,
                "frame {t}"
            );
        }
    }

    #[test]
    fn one_run_or_a_zero_run_sd_has_no_offsets() {
        let dist = [0.5, 0.6, 0.55, 0.7, 0.65];
        let prior = DepthPrior::new(0.01, 0.03, 0.2, 30.0);
        let one_run = [false, true, true, true, false];
        assert_eq!(run_offsets(&dist, &one_run, &prior), vec![0.0; 5]);
        let off = DepthPrior {
            run_sd: 0.0,
            ..prior
        };
        let two_runs = [true, true, false, true, true];
        assert_eq!(run_offsets(&dist, &two_runs, &off), vec![0.0; 5]);
        assert!(run_offsets(&dist, &two_runs, &prior)[0] != 0.0);
    }

    #[test]
    fn leaves_a_hand_seen_once_or_a_zero_sd_alone() {
        let cams = vec![CameraPose::IDENTITY; 3];
        let orig: Vec<HandState> = [0.4, 0.6, 0.5]
            .iter()
            .map(|&x| hand_at(Vec3::new(x, 0.0, 0.0)))
            .collect();
        for (detected, sd) in [([true, false, false], 0.05), ([true, true, true], 0.0)] {
            let mut track = orig.clone();
            shrink_depth(&mut track, &cams, &detected, sd, 10);
            assert_eq!(track, orig);
        }
    }
}
