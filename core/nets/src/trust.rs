//! The trust region of an observation: a solve may move a channel group away from its
//! observation by no more than the error its quality implies.
//!
//! Quality is q = exp(−e/σ) (paper eq. e_to_q), so a quality q states an error radius
//! r = −σ ln q around the observation: 0 for a trusted one (q = 1), unbounded for a missing one
//! (q = 0); for the quality network's q̂ it is its predicted error ê itself. The truth lies about
//! r from the observation, so an output farther than r has moved past it: the output is pulled
//! back along the way it moved until its distance, measured as the paper measures e_W and e_F,
//! is r. Inside a detection gap, the anchor is the gap's interpolation with its decaying quality
//! (`infer::bridge_gaps`): its radius grows with the distance to the nearer detection.
//!
//! Not a paper equation: an inference-time guard that keeps the solve from straying further from
//! a good observation than the observation's own error, where the motion prior it learned does
//! not fit the data (a real estimator, a real hand).

use stablehand_geometry::rotation::{axis_angle_to_matrix, matrix_to_axis_angle};
use stablehand_geometry::skeleton::{OpenSkeleton, Side};
use stablehand_geometry::{HandModel, HandState};
use stablehand_quality::{Sigma, hand_errors};

/// The error radius (mm) that quality q states at bandwidth σ: r = −σ ln q (∞ at q = 0).
pub fn radius_mm(q: f64, sigma_mm: f64) -> f64 {
    if q > 0.0 {
        -sigma_mm * q.min(1.0).ln()
    } else {
        f64::INFINITY
    }
}

/// Pull `out` toward `anchor` so that its wrist error e_W and finger error e_F relative to the
/// anchor (through `model`) are at most `radius` = [r_W, r_F] mm. The wrist moves along the
/// straight line (position) and the geodesic (rotation) to the anchor, which scales e_W exactly;
/// the finger angles move linearly, which scales e_F to first order. States whose rotation does
/// not decode come back as they are.
pub fn pull_within(
    model: &dyn HandModel,
    side: Side,
    out: &HandState,
    anchor: &HandState,
    radius: [f64; 2],
) -> HandState {
    let Some(e) = hand_errors(model, side, &[], out, anchor) else {
        return *out;
    };
    let (Ok(ro), Ok(ra)) = (out.rotation(), anchor.rotation()) else {
        return *out;
    };
    let alpha = |r: f64, e: f64| if e > r { (r / e).max(0.0) } else { 1.0 };
    let (aw, af) = (alpha(radius[0], e[0]), alpha(radius[1], e[1]));
    let p = anchor.wrist() + (out.wrist() - anchor.wrist()) * aw;
    let rot = ra * axis_angle_to_matrix(&(matrix_to_axis_angle(&(ra.transpose() * ro)) * aw));
    let (ta, to) = (anchor.theta(), out.theta());
    let theta = std::array::from_fn(|k| ta[k] + af * (to[k] - ta[k]));
    HandState::new(&p, &rot, &theta)
}

/// [`pull_within`] over a clip, both hands, on the open skeleton: each frame's anchor and its
/// quality ([L_W, L_F, R_W, R_F], bandwidth `sigma`; q = 0 leaves the hand free).
pub fn trust_region(
    out: &mut [[HandState; 2]],
    anchor: &[[HandState; 2]],
    quality: &[[f64; 4]],
    sigma: &Sigma,
) {
    for ((o, a), q) in out.iter_mut().zip(anchor).zip(quality) {
        for side in Side::BOTH {
            let h = side.index();
            let r = [
                radius_mm(q[2 * h], sigma.wrist_mm),
                radius_mm(q[2 * h + 1], sigma.fingers_mm),
            ];
            if r.iter().any(|r| r.is_finite()) {
                o[h] = pull_within(&OpenSkeleton, side, &o[h], &a[h], r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::Vec3;

    fn hand(p: Vec3, aa: Vec3, bend: f64) -> HandState {
        let theta: [f64; 45] = std::array::from_fn(|k| bend * (1.0 + (k % 3) as f64) / 3.0);
        HandState::new(&p, &axis_angle_to_matrix(&aa), &theta)
    }

    #[test]
    fn the_radius_is_the_error_the_quality_states() {
        let sigma = 40.0_f64;
        for e in [0.0, 3.0, 25.0, 200.0] {
            let q = (-e / sigma).exp();
            assert!((radius_mm(q, sigma) - e).abs() < 1e-9);
        }
        assert!(radius_mm(0.0, sigma).is_infinite());
    }

    #[test]
    fn an_output_past_the_radius_is_pulled_back_onto_it_and_one_inside_is_kept() {
        let anchor = hand(Vec3::new(0.1, 0.2, 0.5), Vec3::new(0.3, -0.2, 0.1), 0.2);
        let out = hand(Vec3::new(0.16, 0.17, 0.46), Vec3::new(0.1, 0.1, 0.3), 0.6);
        let side = Side::Right;
        let e = hand_errors(&OpenSkeleton, side, &[], &out, &anchor).expect("valid");
        // Inside: untouched.
        let kept = pull_within(&OpenSkeleton, side, &out, &anchor, [e[0] + 1.0, e[1] + 1.0]);
        assert!(kept.0.iter().zip(&out.0).all(|(a, b)| (a - b).abs() < 1e-9));
        // Past: the wrist lands exactly on r_W (the geodesic and the line scale e_W), the fingers
        // close to r_F (linear in θ, FK is not), and in between where they were.
        let r = [e[0] / 3.0, e[1] / 4.0];
        let pulled = pull_within(&OpenSkeleton, side, &out, &anchor, r);
        let ep = hand_errors(&OpenSkeleton, side, &[], &pulled, &anchor).expect("valid");
        assert!((ep[0] - r[0]).abs() < 1e-6, "wrist {} vs {}", ep[0], r[0]);
        assert!(
            (ep[1] - r[1]).abs() < 0.1 * r[1],
            "fingers {} vs {}",
            ep[1],
            r[1]
        );
        let d_out = (out.wrist() - anchor.wrist()).normalize();
        let d_pulled = (pulled.wrist() - anchor.wrist()).normalize();
        assert!((d_out - d_pulled).norm() < 1e-9, "along the way it moved");
        // A zero radius is the anchor.
        let at = pull_within(&OpenSkeleton, side, &out, &anchor, [0.0, 0.0]);
        let e0 = hand_errors(&OpenSkeleton, side, &[], &at, &anchor).expect("valid");
        assert!(e0[0] < 1e-6 && e0[1] < 1e-6);
    }
}
