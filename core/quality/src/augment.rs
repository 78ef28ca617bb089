//! The quality-consistent augmentation operator 𝒜 (paper supplement E): with probability ½ a
//! hand is left unchanged; otherwise one of five perturbations is drawn uniformly and applied to
//! that hand's world-frame observation ȳ^h, with the matching update of its quality q^h.
//! The camera pose, scene token and visual feature are never perturbed.

use crate::{Sigma, hand_errors};
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::geodesic_angle;
use stablehand_geometry::kinematics::HandModel;
use stablehand_geometry::rotation::{Rot6Convention, matrix_from_6d};
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::state::{HAND_DIM, HandState, P, R, THETA};
use stablehand_rng::Rng;

/// Angular bandwidth of the wrist-jitter update q'_W = q_W·exp(−θ_R/σ_R), and the jitter
/// standard deviation, both 0.05 rad (supplement E).
pub const SIGMA_R: f64 = 0.05;

/// Which perturbation was applied to a hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Perturbation {
    /// Isotropic noise of this standard deviation on all 54 channels (continuous).
    GaussianNoise(f64),
    /// Wrist translation scaled by this factor about the camera centre (continuous).
    DepthScale(f64),
    /// N(0, 0.05²) added to the 6D wrist rotation (continuous, angular update).
    WristJitter,
    /// Finger axis-angles zeroed over frames [start, start + len) (discrete: q_F = 0).
    FingerLockIn { start: usize, len: usize },
    /// The whole hand zeroed and δ = 0 over [start, start + len) (discrete: q_W = q_F = 0).
    Dropout { start: usize, len: usize },
}

/// One hand of one clip, as the augmentation sees it: observations ȳ^h (world frame), δ^h,
/// q^h = (q_W, q_F), and the GT used to measure the error a perturbation adds.
pub struct HandClip<'a> {
    pub side: Side,
    pub obs: &'a mut [HandState],
    pub detected: &'a mut [bool],
    pub quality: &'a mut [[f64; 2]],
    pub gt: &'a [HandState],
    /// Camera track; depth scaling acts along the viewing ray, about each frame's camera centre.
    pub cameras: &'a [CameraPose],
}

/// Continuous update q' = q·exp(−Δe/σ) with Δe ≥ 0 the added component error (paper eq.
/// supp_q_update_cont).
pub fn attenuate(q: f64, delta_e_mm: f64, sigma_mm: f64) -> f64 {
    q * (-delta_e_mm.max(0.0) / sigma_mm).exp()
}

/// Apply 𝒜 to one hand. Returns the perturbation, or `None` when the hand was left unchanged.
pub fn augment_hand(
    rng: &mut Rng,
    h: &mut HandClip,
    sigma: &Sigma,
    model: &dyn HandModel,
) -> Option<Perturbation> {
    if rng.chance(0.5) {
        return None;
    }
    let t = h.obs.len();
    let window = |rng: &mut Rng| {
        let len = (5 + (rng.uniform() * 26.0) as usize).min(t);
        let start = (rng.uniform() * (t - len + 1) as f64) as usize;
        (start, len)
    };
    let p = match (rng.uniform() * 5.0) as usize {
        0 => Perturbation::GaussianNoise([0.01, 0.02, 0.05][(rng.uniform() * 3.0) as usize % 3]),
        1 => Perturbation::DepthScale(rng.range(0.5, 2.0)),
        2 => Perturbation::WristJitter,
        3 => {
            let (start, len) = window(rng);
            Perturbation::FingerLockIn { start, len }
        }
        _ => {
            let (start, len) = window(rng);
            Perturbation::Dropout { start, len }
        }
    };
    apply(rng, h, p, sigma, model);
    Some(p)
}

fn apply(rng: &mut Rng, h: &mut HandClip, p: Perturbation, sigma: &Sigma, model: &dyn HandModel) {
    match p {
        Perturbation::FingerLockIn { start, len } => {
            for t in start..start + len {
                h.obs[t].0[THETA].fill(0.0);
                h.quality[t][1] = 0.0; // eq. supp_q_update_disc
            }
        }
        Perturbation::Dropout { start, len } => {
            for t in start..start + len {
                h.obs[t] = HandState([0.0; HAND_DIM]);
                h.detected[t] = false;
                h.quality[t] = [0.0, 0.0];
            }
        }
        continuous => {
            for t in 0..h.obs.len() {
                if !h.detected[t] {
                    continue; // nothing observed: nothing to perturb, q is already 0
                }
                let before = h.obs[t];
                let mut after = before;
                match continuous {
                    Perturbation::GaussianNoise(s) => {
                        after.0.iter_mut().for_each(|v| *v += s * rng.normal())
                    }
                    Perturbation::DepthScale(s) => {
                        let c = h.cameras[t].centre;
                        let p = c + (before.wrist() - c) * s;
                        after.0[P].copy_from_slice(p.as_slice());
                    }
                    _ => after.0[R]
                        .iter_mut()
                        .for_each(|v| *v += SIGMA_R * rng.normal()),
                }
                h.obs[t] = after;
                let q = &mut h.quality[t];
                if let Perturbation::WristJitter = continuous {
                    // The angular variant: e_W's translation part is unchanged by a rotation.
                    let rot = |s: &HandState| matrix_from_6d(&s.r6(), Rot6Convention::Columns).ok();
                    q[0] = match (rot(&before), rot(&after)) {
                        (Some(a), Some(b)) => q[0] * (-geodesic_angle(&a, &b) / SIGMA_R).exp(),
                        _ => 0.0,
                    };
                    continue;
                }
                let e0 = hand_errors(model, h.side, &[], &before, &h.gt[t]);
                let e1 = hand_errors(model, h.side, &[], &after, &h.gt[t]);
                match (e0, e1) {
                    (Some(e0), Some(e1)) => {
                        q[0] = attenuate(q[0], e1[0] - e0[0], sigma.wrist_mm);
                        // Depth scaling moves the whole hand rigidly: only q_W is attenuated.
                        if let Perturbation::GaussianNoise(_) = continuous {
                            q[1] = attenuate(q[1], e1[1] - e0[1], sigma.fingers_mm);
                        }
                    }
                    // A pose that collapsed to a degenerate rotation is a discrete failure.
                    _ => *q = [0.0, 0.0],
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::rotation::axis_angle_to_matrix;
    use stablehand_geometry::{OpenSkeleton, Vec3};

    fn hand(x: f64) -> HandState {
        let mut theta = [0.0; 45];
        theta[0] = 0.4;
        HandState::new(
            &Vec3::new(x, 0.0, 0.8),
            &axis_angle_to_matrix(&Vec3::new(0.1, 0.2, 0.3)),
            &theta,
        )
    }

    #[test]
    fn continuous_update_closed_form() {
        assert!((attenuate(0.8, 10.0, 20.0) - 0.8 * (-0.5f64).exp()).abs() < 1e-15);
        assert_eq!(
            attenuate(0.8, -5.0, 20.0),
            0.8,
            "an error decrease never raises q"
        );
    }

    #[test]
    fn each_perturbation_updates_the_right_channels() {
        let sigma = Sigma {
            wrist_mm: 30.0,
            fingers_mm: 5.0,
        };
        let gt: Vec<HandState> = (0..40).map(|i| hand(0.3 + 0.001 * i as f64)).collect();
        let cams = vec![
            CameraPose {
                rotation: stablehand_geometry::Mat3::identity(),
                centre: Vec3::new(0.0, 0.0, 1.5)
            };
            40
        ];
        let run = |p: Perturbation| {
            let (mut obs, mut det, mut q) = (gt.clone(), vec![true; 40], vec![[1.0, 1.0]; 40]);
            let mut h = HandClip {
                side: Side::Right,
                obs: &mut obs,
                detected: &mut det,
                quality: &mut q,
                gt: &gt,
                cameras: &cams,
            };
            apply(&mut Rng::new(1), &mut h, p, &sigma, &OpenSkeleton);
            (obs, det, q)
        };
        let (obs, _, q) = run(Perturbation::DepthScale(1.5));
        assert!(
            q.iter().all(|q| q[0] < 1.0 && q[1] == 1.0),
            "depth affects the wrist only"
        );
        assert_eq!(obs[0].theta(), gt[0].theta());
        let (_, _, q) = run(Perturbation::WristJitter);
        assert!(q.iter().all(|q| q[0] < 1.0 && q[1] == 1.0));
        let (_, _, q) = run(Perturbation::GaussianNoise(0.02));
        assert!(q.iter().all(|q| q[0] < 1.0 && q[1] < 1.0));
        let (obs, det, q) = run(Perturbation::FingerLockIn { start: 5, len: 10 });
        assert!(q[5..15].iter().all(|q| q == &[1.0, 0.0]) && q[15] == [1.0, 1.0]);
        assert!(obs[7].theta().iter().all(|&v| v == 0.0) && det[7]);
        let (obs, det, q) = run(Perturbation::Dropout { start: 0, len: 5 });
        assert!(q[..5].iter().all(|q| q == &[0.0, 0.0]) && !det[4] && det[5]);
        assert!(obs[2].0.iter().all(|&v| v == 0.0));
    }
}
