//! A depth prior for a monocular estimator: its error along the viewing ray is large (a few
//! percent of the distance, slow and biased per detection run), while a working hand's distance
//! to the head changes little over a few seconds. Not a paper equation: an output-stage step of
//! this project (README, Results on real motion).

use crate::{CameraPose, HandState};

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
}

impl DepthPrior {
    /// `sd` metres at `fps` frames per second, the window [`HALF_WINDOW_S`] either side.
    pub fn new(sd: f64, fps: f64) -> Self {
        Self {
            sd,
            half_window: (HALF_WINDOW_S * fps).round().max(1.0) as usize,
        }
    }

    /// [`shrink_depth`] with this prior.
    pub fn apply(&self, track: &mut [HandState], cams: &[CameraPose], detected: &[bool]) {
        shrink_depth(track, cams, detected, self.sd, self.half_window);
    }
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
