//! Fitting the open skeleton's parameters (wrist, global rotation, 15×3 articulation) to observed
//! positions of the 16 MANO-order joints, such as optical mocap gives. Per hand one uniform scale
//! (the bone-length ratio to the rest pose, the median over frames); per frame the global rotation
//! by a rigid fit of the wrist-to-knuckle vectors, then, down each finger, the smallest local
//! rotation that points each bone at its observed child (swing; the twist about a bone moves no
//! joint, so it is left at zero). The fingertip joints (3, 6, 9, 12, 15) have no observed child:
//! their flexion is set to two thirds of the joint before it, the usual DIP–PIP coupling of
//! real hands. The fitted parameters' FK is then the ground truth; [`Fit::residual_m`] says how far
//! it lies from the observed joints (the open skeleton's proportions are not the subject's).

use crate::kinematics::{HandModel, HandPose};
use crate::rotation::{axis_angle_to_matrix, matrix_to_axis_angle};
use crate::sim3::{Fit as Align, umeyama};
use crate::skeleton::{NUM_JOINTS, OpenSkeleton, PARENTS, Side};
use crate::state::HandState;
use crate::{Mat3, Vec3};

/// Joints whose child is a fingertip (no observed position).
const LAST: [usize; 5] = [3, 6, 9, 12, 15];
/// Fingertip-joint flexion as a fraction of the joint before it.
const DIP_COUPLING: f64 = 2.0 / 3.0;

pub struct Fit {
    pub scale: f64,
    pub states: Vec<HandState>,
    /// Mean joint distance of the fitted FK to the observation, per frame (m).
    pub residual_m: Vec<f64>,
}

/// The child of joint `k` among the 16 joints, if any.
fn child(k: usize) -> Option<usize> {
    (1..NUM_JOINTS).find(|&c| PARENTS[c] as usize == k)
}

/// The smallest rotation taking direction `a` onto direction `b`.
fn swing(a: &Vec3, b: &Vec3) -> Mat3 {
    let (a, b) = (a.normalize(), b.normalize());
    let axis = a.cross(&b);
    let (s, c) = (axis.norm(), a.dot(&b));
    if s < 1e-12 {
        if c > 0.0 {
            return Mat3::identity();
        }
        // Opposite: half a turn about any axis perpendicular to a.
        let p = if a.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        return axis_angle_to_matrix(&(a.cross(&p).normalize() * std::f64::consts::PI));
    }
    axis_angle_to_matrix(&(axis / s * s.atan2(c)))
}

/// Fit one hand's joint track `joints[t]` (16 MANO-order joints, metres).
pub fn fit_open_skeleton(side: Side, joints: &[[Vec3; NUM_JOINTS]]) -> Fit {
    let rest = OpenSkeleton.rest_keypoints(side, &[]);
    let bones: Vec<(usize, usize)> = (1..NUM_JOINTS).map(|k| (PARENTS[k] as usize, k)).collect();
    let rest_len: f64 = bones.iter().map(|&(p, k)| (rest[k] - rest[p]).norm()).sum();
    let mut ratios: Vec<f64> = joints
        .iter()
        .map(|j| {
            bones
                .iter()
                .map(|&(p, k)| (j[k] - j[p]).norm())
                .sum::<f64>()
                / rest_len
        })
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    ratios.sort_by(f64::total_cmp);
    let scale = ratios.get(ratios.len() / 2).copied().unwrap_or(1.0);
    let rest: Vec<Vec3> = rest.iter().map(|p| p * scale).collect();
    let knuckles = [1, 4, 7, 10, 13];
    let mut states = Vec::with_capacity(joints.len());
    let mut residual = Vec::with_capacity(joints.len());
    for j in joints {
        let src: Vec<Vec3> = std::iter::once(Vec3::zeros())
            .chain(knuckles.iter().map(|&c| rest[c] - rest[0]))
            .collect();
        let dst: Vec<Vec3> = std::iter::once(Vec3::zeros())
            .chain(knuckles.iter().map(|&c| j[c] - j[0]))
            .collect();
        let global = umeyama(&src, &dst, Align::Rigid).map_or(Mat3::identity(), |s| s.rotation);
        let mut rot = [Mat3::identity(); NUM_JOINTS];
        let mut theta = [0.0; 45];
        rot[0] = global;
        // Joints in index order have their parent fitted first (PARENTS[k] < k).
        for k in 1..NUM_JOINTS {
            let p = PARENTS[k] as usize;
            let local = match child(k) {
                Some(c) => swing(&(rest[c] - rest[k]), &(rot[p].transpose() * (j[c] - j[k]))),
                None => Mat3::identity(),
            };
            let local = if LAST.contains(&k) {
                axis_angle_to_matrix(
                    &(Vec3::from_column_slice(&theta[3 * (p - 1)..3 * p]) * DIP_COUPLING),
                )
            } else {
                local
            };
            rot[k] = rot[p] * local;
            theta[3 * (k - 1)..3 * k].copy_from_slice(matrix_to_axis_angle(&local).as_slice());
        }
        let state = HandState::new(&j[0], &global, &theta);
        residual.push(match HandPose::from_state(&state) {
            Ok(pose) => {
                let k = crate::kinematics::kinematic_chain(&to_array(&rest), &pose).keypoints;
                (0..NUM_JOINTS).map(|i| (k[i] - j[i]).norm()).sum::<f64>() / NUM_JOINTS as f64
            }
            Err(_) => f64::NAN,
        });
        states.push(state);
    }
    Fit {
        scale,
        states,
        residual_m: residual,
    }
}

fn to_array(v: &[Vec3]) -> [Vec3; crate::skeleton::NUM_KEYPOINTS] {
    std::array::from_fn(|i| v[i])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::kinematic_chain;

    /// Joints made by the open skeleton itself (scaled, any pose without twist) are fitted back
    /// exactly.
    #[test]
    fn joints_of_the_skeleton_itself_are_fitted_back_exactly() {
        for side in Side::BOTH {
            let rest = OpenSkeleton.rest_keypoints(side, &[]);
            let scaled: Vec<Vec3> = rest.iter().map(|p| p * 1.13).collect();
            let mut pose = HandPose::rest();
            pose.wrist = Vec3::new(0.3, 1.1, -0.2);
            pose.rotation = axis_angle_to_matrix(&Vec3::new(0.4, -1.2, 0.7));
            // Flexion about each joint's own x axis: swing-only, so recoverable from positions.
            for k in 1..NUM_JOINTS {
                pose.theta[3 * (k - 1)] = 0.1 + 0.05 * k as f64;
            }
            let k = kinematic_chain(&to_array(&scaled), &pose).keypoints;
            let joints: [Vec3; NUM_JOINTS] = std::array::from_fn(|i| k[i]);
            let fit = fit_open_skeleton(side, &[joints, joints]);
            assert!((fit.scale - 1.13).abs() < 1e-9, "scale {}", fit.scale);
            assert!(fit.residual_m[0] < 1e-9, "residual {}", fit.residual_m[0]);
            assert!((fit.states[0].wrist() - pose.wrist).norm() < 1e-12);
        }
    }

    #[test]
    fn swing_turns_one_direction_onto_another() {
        for (a, b) in [
            (Vec3::x(), Vec3::y()),
            (Vec3::new(1.0, 2.0, 3.0), Vec3::new(-2.0, 0.5, 1.0)),
            (Vec3::z(), -Vec3::z()),
        ] {
            let r = swing(&a, &b);
            assert!((r * a.normalize() - b.normalize()).norm() < 1e-12);
        }
    }
}
