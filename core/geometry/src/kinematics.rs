//! Forward kinematics of a MANO-topology hand behind one trait, so the open skeleton and the
//! real MANO model are interchangeable everywhere (quality signal, metrics, synthesis, FK nodes).

use crate::rotation::axis_angle_to_matrix;
use crate::skeleton::{NUM_JOINTS, NUM_KEYPOINTS, OpenSkeleton, PARENTS, Side};
use crate::state::HandState;
use crate::{GeomError, Mat3, Vec3};

/// The articulated pose of one hand at one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandPose {
    /// Wrist (joint 0) position, metres, in the output frame.
    pub wrist: Vec3,
    /// Global wrist rotation (MANO `global_orient`).
    pub rotation: Mat3,
    /// Full 45-d finger articulation (15 joints × axis-angle, MANO order, no mean pose added).
    pub theta: [f64; 45],
}

impl HandPose {
    /// The rest pose placed at the origin.
    pub fn rest() -> Self {
        Self {
            wrist: Vec3::zeros(),
            rotation: Mat3::identity(),
            theta: [0.0; 45],
        }
    }

    /// Decode a hand state (errors if its 6D slot is degenerate, e.g. an all-zero absent frame).
    pub fn from_state(s: &HandState) -> Result<Self, GeomError> {
        Ok(Self {
            wrist: s.wrist(),
            rotation: s.rotation()?,
            theta: s.theta(),
        })
    }

    /// Local rotation of MANO joint `k` ∈ 1..16.
    pub fn local_rotation(&self, k: usize) -> Mat3 {
        let t = &self.theta[3 * (k - 1)..3 * k];
        axis_angle_to_matrix(&Vec3::new(t[0], t[1], t[2]))
    }
}

/// Posed keypoints and the global rotation of each of the 16 joints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosedHand {
    /// 21 keypoints (16 joints + 5 tips), MANO order, metres.
    pub keypoints: [Vec3; NUM_KEYPOINTS],
    /// Global rotation of each joint's frame.
    pub rotations: [Mat3; NUM_JOINTS],
}

/// A source of rest geometry for a MANO-topology hand.
pub trait HandModel {
    /// Rest keypoints (16 joints + 5 tips) for `side` and shape `betas` (ignored by shape-less
    /// models), in the model's own frame.
    fn rest_keypoints(&self, side: Side, betas: &[f64]) -> [Vec3; NUM_KEYPOINTS];

    /// Posed keypoints. The default propagates rigidly down the kinematic tree, tips rigid with
    /// their parent joint; MANO overrides it to skin the tip vertices.
    fn forward(&self, side: Side, betas: &[f64], pose: &HandPose) -> PosedHand {
        kinematic_chain(&self.rest_keypoints(side, betas), pose)
    }

    /// FK over a sequence of frames.
    fn forward_batch(&self, side: Side, betas: &[f64], poses: &[HandPose]) -> Vec<PosedHand> {
        poses.iter().map(|p| self.forward(side, betas, p)).collect()
    }
}

impl HandModel for OpenSkeleton {
    fn rest_keypoints(&self, side: Side, _betas: &[f64]) -> [Vec3; NUM_KEYPOINTS] {
        OpenSkeleton::rest_keypoints(side)
    }
}

/// Rigid FK down the MANO tree: joint k sits at pos(parent) + R_parent·(J_k − J_parent) and
/// carries R_k = R_parent·Rodrigues(θ_k); the root sits at `pose.wrist` with R_0 = `pose.rotation`.
pub fn kinematic_chain(rest: &[Vec3; NUM_KEYPOINTS], pose: &HandPose) -> PosedHand {
    let mut keypoints = [Vec3::zeros(); NUM_KEYPOINTS];
    let mut rotations = [Mat3::identity(); NUM_JOINTS];
    keypoints[0] = pose.wrist;
    rotations[0] = pose.rotation;
    for k in 1..NUM_KEYPOINTS {
        let p = PARENTS[k] as usize;
        keypoints[k] = keypoints[p] + rotations[p] * (rest[k] - rest[p]);
        if k < NUM_JOINTS {
            rotations[k] = rotations[p] * pose.local_rotation(k);
        }
    }
    PosedHand {
        keypoints,
        rotations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;
    use crate::skeleton::{mirror_axis_angle, mirror_point};
    use proptest::prelude::*;

    fn pose_strategy() -> impl Strategy<Value = HandPose> {
        (
            proptest::array::uniform3(-1.0..1.0f64),
            proptest::array::uniform3(-2.0..2.0f64),
            proptest::collection::vec(-1.2..1.2f64, 45),
        )
            .prop_map(|(p, w, th)| HandPose {
                wrist: Vec3::from(p),
                rotation: axis_angle_to_matrix(&Vec3::from(w)),
                theta: th.try_into().unwrap(),
            })
    }

    proptest! {
        #[test]
        fn bone_lengths_are_preserved_under_any_pose(pose in pose_strategy()) {
            for side in Side::BOTH {
                let rest = OpenSkeleton::rest_keypoints(side);
                let posed = OpenSkeleton.forward(side, &[], &pose);
                for k in 1..NUM_KEYPOINTS {
                    let p = PARENTS[k] as usize;
                    let (a, b) = ((rest[k] - rest[p]).norm(), (posed.keypoints[k] - posed.keypoints[p]).norm());
                    prop_assert!((a - b).abs() < 1e-12);
                }
            }
        }

        #[test]
        fn left_is_the_mirror_of_right(pose in pose_strategy()) {
            // M = diag(-1,1,1): R_left = M R M, ω_left = (ωx, -ωy, -ωz), p_left = M p.
            let m = Mat3::from_diagonal(&Vec3::new(-1.0, 1.0, 1.0));
            let mut theta = pose.theta;
            for j in 0..15 {
                let w = mirror_axis_angle(&Vec3::new(theta[3*j], theta[3*j+1], theta[3*j+2]));
                theta[3*j..3*j+3].copy_from_slice(w.as_slice());
            }
            let left_pose = HandPose { wrist: mirror_point(&pose.wrist), rotation: m * pose.rotation * m, theta };
            let right = OpenSkeleton.forward(Side::Right, &[], &pose);
            let left = OpenSkeleton.forward(Side::Left, &[], &left_pose);
            for k in 0..NUM_KEYPOINTS {
                prop_assert!((left.keypoints[k] - mirror_point(&right.keypoints[k])).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn zero_pose_reproduces_rest() {
        let rest = OpenSkeleton::rest_keypoints(Side::Right);
        let posed = OpenSkeleton.forward(Side::Right, &[], &HandPose::rest());
        assert_eq!(posed.keypoints, rest);
    }

    #[test]
    fn known_rotation_chain_matches_hand_computation() {
        // Bend index1 by 90° about +X, index2 by a further 90°, wrist translated; check index
        // tip and the middle chain by hand.
        let rest = OpenSkeleton::rest_keypoints(Side::Right);
        let mut pose = HandPose::rest();
        pose.wrist = Vec3::new(1.0, 2.0, 3.0);
        let q = std::f64::consts::FRAC_PI_2;
        pose.theta[0] = q; // joint 1 (index1), x component
        pose.theta[3] = q; // joint 2 (index2)
        let posed = OpenSkeleton.forward(Side::Right, &[], &pose);
        let rx = |v: Vec3| Vec3::new(v.x, -v.z, v.y); // +90° about X
        let j1 = pose.wrist + rest[1];
        let j2 = j1 + rx(rest[2] - rest[1]);
        let j3 = j2 + rx(rx(rest[3] - rest[2]));
        let tip = j3 + rx(rx(rest[17] - rest[3]));
        assert!((posed.keypoints[1] - j1).norm() < 1e-12);
        assert!((posed.keypoints[2] - j2).norm() < 1e-12);
        assert!((posed.keypoints[3] - j3).norm() < 1e-12);
        assert!((posed.keypoints[17] - tip).norm() < 1e-12);
        // Untouched fingers are translated only.
        assert!((posed.keypoints[5] - (pose.wrist + rest[5])).norm() < 1e-12);
    }

    #[test]
    fn global_rotation_rotates_everything_about_the_wrist() {
        let rot = axis_angle_to_matrix(&Vec3::new(0.3, -1.1, 0.5));
        let mut pose = HandPose::rest();
        pose.rotation = rot;
        let rest = OpenSkeleton::rest_keypoints(Side::Left);
        let posed = OpenSkeleton.forward(Side::Left, &[], &pose);
        for (p, r) in posed.keypoints.iter().zip(&rest) {
            assert!((p - rot * r).norm() < 1e-12);
        }
    }
}
