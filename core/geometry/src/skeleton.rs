//! MANO hand topology and the open default skeleton.
//!
//! Joint order is smplx MANO's 16 joints followed by 5 fingertips (metrics.md §1.2):
//! 0 wrist, 1–3 index, 4–6 middle, 7–9 pinky, 10–12 ring, 13–15 thumb, then tips 16 thumb,
//! 17 index, 18 middle, 19 ring, 20 pinky.
//!
//! The open skeleton's rest pose and hinge axes are derived from MyoSuite's MyoHand model
//! (Apache-2.0; MyoHub/myo_sim `hand/assets/myohand_body.xml`, commit 2cef885; Caggiano et al.,
//! "MyoSuite", arXiv 2205.13600) as tabulated in `shared/specs/hand-skeleton.md`. Its frame is the
//! MyoHand lunate frame (fingers along −Y, +X radial/thumb side, Z palmar–dorsal), metres, origin
//! at the wrist — **not** MANO's canonical frame.

use crate::Vec3;

/// Number of MANO joints (wrist + 15 finger joints).
pub const NUM_JOINTS: usize = 16;
/// Joints plus the five fingertips.
pub const NUM_KEYPOINTS: usize = 21;

/// Parent of each of the 21 keypoints (−1 for the wrist).
pub const PARENTS: [i32; NUM_KEYPOINTS] = [
    -1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14, // 16 MANO joints
    15, 3, 6, 12, 9, // tips: thumb, index, middle, ring, pinky
];

/// Names of the 21 keypoints in MANO order.
pub const NAMES: [&str; NUM_KEYPOINTS] = [
    "wrist",
    "index1",
    "index2",
    "index3",
    "middle1",
    "middle2",
    "middle3",
    "pinky1",
    "pinky2",
    "pinky3",
    "ring1",
    "ring2",
    "ring3",
    "thumb1",
    "thumb2",
    "thumb3",
    "thumb_tip",
    "index_tip",
    "middle_tip",
    "ring_tip",
    "pinky_tip",
];

/// OpenPose-21 (HaMeR/WiLoR/HaWoR) position i holds MANO-21 keypoint `OPENPOSE_FROM_MANO[i]`.
pub const OPENPOSE_FROM_MANO: [usize; NUM_KEYPOINTS] = [
    0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20,
];

/// MANO mesh vertex ids of the fingertips (thumb, index, middle, ring, pinky), smplx `vertex_ids`.
pub const TIP_VERTEX_IDS: [usize; 5] = [744, 320, 443, 554, 671];

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// 0 for left, 1 for right: the hand's index in the 108-d state and the q vector.
    pub const fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Reflect a right-hand point through x = 0 into the left hand (hand-skeleton.md §5).
pub fn mirror_point(p: &Vec3) -> Vec3 {
    Vec3::new(-p.x, p.y, p.z)
}

/// Reflect an axis-angle (a pseudovector) between hands: (ωx, ωy, ωz) ↦ (ωx, −ωy, −ωz), i.e.
/// M·R(ω)·M = R(det M · M ω) with M = diag(−1, 1, 1) (hand-skeleton.md §5).
pub fn mirror_axis_angle(w: &Vec3) -> Vec3 {
    Vec3::new(w.x, -w.y, -w.z)
}

/// Right-hand rest keypoints of the open skeleton, metres, MANO order.
const OPEN_RIGHT_REST: [[f64; 3]; NUM_KEYPOINTS] = [
    [0.000000, 0.000000, 0.000000],    // wrist
    [0.022178, -0.080917, 0.010979],   // index1
    [0.029688, -0.122190, 0.018305],   // index2
    [0.033021, -0.147078, 0.019525],   // index3
    [0.004709, -0.080583, 0.011482],   // middle1
    [0.006359, -0.124794, 0.017712],   // middle2
    [0.007724, -0.153841, 0.019666],   // middle3
    [-0.019501, -0.071168, -0.003387], // pinky1
    [-0.024780, -0.106731, -0.006266], // pinky2
    [-0.027651, -0.127408, -0.008509], // pinky3
    [-0.009884, -0.079262, 0.005667],  // ring1
    [-0.013412, -0.119517, 0.007012],  // ring2
    [-0.015729, -0.144306, 0.007575],  // ring3
    [0.026485, -0.025023, -0.010481],  // thumb1 (MyoHand THUMB_CMC, approximate)
    [0.042985, -0.054223, -0.023181],  // thumb2
    [0.056985, -0.080123, -0.033281],  // thumb3
    [0.066985, -0.100123, -0.041281],  // thumb tip
    [0.035021, -0.165078, 0.019525],   // index tip
    [0.009724, -0.172841, 0.018666],   // middle tip
    [-0.016729, -0.162306, 0.008575],  // ring tip
    [-0.028651, -0.144408, -0.011509], // pinky tip
];

/// One hinge of the open skeleton: the MANO joint (1..=15) it rotates, its right-hand axis in
/// the rest frame, and its range in radians.
#[derive(Clone, Copy, Debug)]
pub struct Hinge {
    pub joint: usize,
    pub name: &'static str,
    pub axis: [f64; 3],
    pub range: (f64, f64),
}

const FLEX: (f64, f64) = (0.0, std::f64::consts::FRAC_PI_2);
const ABD: (f64, f64) = (-0.261799, 0.261799);

// Ranges are transcribed to six decimals from the spec table; some happen to be close to π/4.
#[allow(clippy::approx_constant)]
/// The MyoHand finger hinges (hand-skeleton.md §3), in MANO joint numbering. Joints with two
/// hinges apply them in the listed order (MuJoCo semantics: each about the body's local axis).
pub const HINGES: [Hinge; 20] = [
    h(
        13,
        "cmc_abduction",
        [-0.042399, -0.665286, 0.745384],
        (-0.5, 0.78),
    ),
    h(
        13,
        "cmc_flexion",
        [0.495557, 0.731736, 0.467959],
        (-0.78, 0.7),
    ),
    h(
        14,
        "mp_flexion",
        [-0.084295, -0.203488, 0.975442],
        (-0.785398, 0.698132),
    ),
    h(
        15,
        "ip_flexion",
        [-0.050102, -0.479623, 0.876043],
        (-1.309, 0.436332),
    ),
    h(1, "mcp2_flexion", [0.995013, 0.09975, 0.0], FLEX),
    h(1, "mcp2_abduction", [-0.054999, 0.085899, 0.994785], ABD),
    h(2, "pm2_flexion", [0.97517, 0.0998334, -0.197677], FLEX),
    h(3, "md2_flexion", [0.995004, 0.0998334, 0.0], FLEX),
    h(4, "mcp3_flexion", [0.980067, 0.0, 0.198669], FLEX),
    h(4, "mcp3_abduction", [-0.198669, 0.0, 0.980067], ABD),
    h(5, "pm3_flexion", [1.0, 0.0, 0.0], FLEX),
    h(6, "md3_flexion", [1.0, 0.0, 0.0], FLEX),
    h(10, "mcp4_flexion", [0.900447, 0.0, 0.434966], FLEX),
    h(10, "mcp4_abduction", [-0.434966, 0.0, 0.900447], ABD),
    h(11, "pm4_flexion", [0.921061, 0.0, 0.389418], FLEX),
    h(12, "md4_flexion", [0.825336, 0.0, 0.564642], FLEX),
    h(7, "mcp5_flexion", [0.825336, 0.0, 0.564642], FLEX),
    h(7, "mcp5_abduction", [-0.564642, 0.0, 0.825336], ABD),
    h(8, "pm5_flexion", [0.825336, 0.0, 0.564642], FLEX),
    h(9, "md5_flexion", [0.643112, -0.226804, 0.731414], FLEX),
];

const fn h(joint: usize, name: &'static str, axis: [f64; 3], range: (f64, f64)) -> Hinge {
    Hinge {
        joint,
        name,
        axis,
        range,
    }
}

impl Hinge {
    /// The hinge axis for `side` (left axes are mirrored pseudovectors).
    pub fn axis_for(&self, side: Side) -> Vec3 {
        let a = Vec3::from(self.axis).normalize();
        match side {
            Side::Right => a,
            Side::Left => mirror_axis_angle(&a),
        }
    }
}

/// The open default skeleton: MANO topology with MyoHand rest geometry, right hand as tabulated
/// and left hand by mirroring. It has no shape space: β is ignored.
#[derive(Clone, Copy, Debug, Default)]
pub struct OpenSkeleton;

impl OpenSkeleton {
    /// Rest keypoints (21, MANO order) for `side`, metres, wrist at the origin.
    pub fn rest_keypoints(side: Side) -> [Vec3; NUM_KEYPOINTS] {
        std::array::from_fn(|k| {
            let p = Vec3::from(OPEN_RIGHT_REST[k]);
            match side {
                Side::Right => p,
                Side::Left => mirror_point(&p),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parents_precede_children() {
        for (k, &p) in PARENTS.iter().enumerate().skip(1) {
            assert!((p as usize) < k || k >= NUM_JOINTS, "joint {k}");
        }
        assert_eq!(PARENTS[0], -1);
    }

    #[test]
    fn openpose_permutation_is_a_permutation() {
        let mut seen = [false; NUM_KEYPOINTS];
        for &i in &OPENPOSE_FROM_MANO {
            seen[i] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }

    #[test]
    fn bone_lengths_match_the_spec_table() {
        // hand-skeleton.md §2 checks: wrist→MCP 84.6 / 81.5 / 80.1 / 73.9 mm.
        let r = OpenSkeleton::rest_keypoints(Side::Right);
        let mm = |a: usize, b: usize| (r[a] - r[b]).norm() * 1000.0;
        assert!((mm(0, 1) - 84.62).abs() < 0.01);
        assert!((mm(0, 4) - 81.53).abs() < 0.01);
        assert!((mm(0, 10) - 80.08).abs() < 0.01);
        assert!((mm(0, 7) - 73.87).abs() < 0.01);
        assert!((mm(13, 0) - 37.91).abs() < 0.01);
    }

    #[test]
    fn mirroring_twice_is_identity_and_keeps_bones() {
        let r = OpenSkeleton::rest_keypoints(Side::Right);
        let l = OpenSkeleton::rest_keypoints(Side::Left);
        for k in 0..NUM_KEYPOINTS {
            assert_eq!(mirror_point(&l[k]), r[k]);
            if k > 0 {
                let p = PARENTS[k] as usize;
                assert!(((l[k] - l[p]).norm() - (r[k] - r[p]).norm()).abs() < 1e-15);
            }
        }
        let w = Vec3::new(0.1, 0.2, 0.3);
        assert_eq!(mirror_axis_angle(&mirror_axis_angle(&w)), w);
    }

    #[test]
    fn every_finger_joint_has_a_hinge() {
        for j in 1..NUM_JOINTS {
            assert!(HINGES.iter().any(|h| h.joint == j), "joint {j}");
        }
    }
}
