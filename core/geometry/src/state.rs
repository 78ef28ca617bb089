//! The hand-state channel layout — the one place it is defined.
//!
//! Per hand h ∈ {L, R} and frame t the paper's state is x^h_t = (p, r, θ) ∈ ℝ⁵⁴ (Sec. 3, "Setup
//! and notation"):
//!
//! | channels | name | meaning |
//! |---|---|---|
//! | 0..3   | `p` | **wrist (root joint J0) position** in the world frame, metres |
//! | 3..9   | `r` | global wrist rotation, 6D, first two **columns** of R (Zhou et al.) |
//! | 9..54  | `θ` | 15 finger joints × axis-angle (MANO order, full articulation, no mean pose) |
//!
//! Two hands give 108 channels, **left first** (left 0..54, right 54..108).
//!
//! Why `p` is the wrist and not MANO's `transl`: the wrist is what the quality signal (e_W),
//! the metrics and a robot consume, and it does not depend on the shape β. MANO's `transl`
//! relates to it by wrist = J0(β) + transl (the root rotates about J0, datasets.md §5);
//! [`HandState::from_mano_transl`] and [`HandState::mano_transl`] convert.
//!
//! The official PyTorch release orders each hand as [r6, θ45, t3] with t = MANO `transl`
//! (official-release.md §6); [`HandState::to_release`] / [`HandState::from_release`] convert.

use crate::rotation::{Rot6Convention, matrix_from_6d, matrix_to_6d};
use crate::{GeomError, Mat3, Vec3};

/// Channels per hand.
pub const HAND_DIM: usize = 54;
/// Channels of the two-hand state (left, then right).
pub const STATE_DIM: usize = 2 * HAND_DIM;
/// Wrist position slot within a hand.
pub const P: std::ops::Range<usize> = 0..3;
/// Wrist 6D rotation slot within a hand.
pub const R: std::ops::Range<usize> = 3..9;
/// Finger axis-angle slot within a hand.
pub const THETA: std::ops::Range<usize> = 9..54;
/// Number of articulated finger joints.
pub const FINGER_JOINTS: usize = 15;

/// Offset of hand `h` (0 = left, 1 = right) in the 108-d state.
pub const fn hand_offset(h: usize) -> usize {
    h * HAND_DIM
}

/// Whether channel `c` of the 108-d state belongs to the wrist component (p or r) of its hand;
/// otherwise it is a finger channel. This drives the q → q̃ broadcast.
pub const fn is_wrist_channel(c: usize) -> bool {
    c % HAND_DIM < THETA.start
}

/// One hand at one frame, in the state layout above.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandState(pub [f64; HAND_DIM]);

impl HandState {
    /// Assemble from wrist position, wrist rotation and 15 axis-angle finger rotations.
    pub fn new(wrist: &Vec3, rotation: &Mat3, theta: &[f64; 45]) -> Self {
        let mut s = [0.0; HAND_DIM];
        s[P].copy_from_slice(wrist.as_slice());
        s[R].copy_from_slice(&matrix_to_6d(rotation, Rot6Convention::Columns));
        s[THETA].copy_from_slice(theta);
        Self(s)
    }

    /// From MANO parameters: wrist = J0(β) + transl.
    pub fn from_mano_transl(transl: &Vec3, j0: &Vec3, rotation: &Mat3, theta: &[f64; 45]) -> Self {
        Self::new(&(transl + j0), rotation, theta)
    }

    /// Wrist position, metres.
    pub fn wrist(&self) -> Vec3 {
        Vec3::from_column_slice(&self.0[P])
    }

    /// Move the wrist by `d` (m), leaving rotation and fingers as they are.
    pub fn shift_wrist(&mut self, d: &Vec3) {
        for (v, d) in self.0[P].iter_mut().zip(d.iter()) {
            *v += d;
        }
    }

    /// Wrist rotation decoded from the 6D slot (error for a zero/degenerate slot).
    pub fn rotation(&self) -> Result<Mat3, GeomError> {
        matrix_from_6d(&self.r6(), Rot6Convention::Columns)
    }

    /// The raw 6D slot.
    pub fn r6(&self) -> [f64; 6] {
        let mut r = [0.0; 6];
        r.copy_from_slice(&self.0[R]);
        r
    }

    /// The 45 finger axis-angle values.
    pub fn theta(&self) -> [f64; 45] {
        let mut t = [0.0; 45];
        t.copy_from_slice(&self.0[THETA]);
        t
    }

    /// MANO `transl` = wrist − J0(β).
    pub fn mano_transl(&self, j0: &Vec3) -> Vec3 {
        self.wrist() - j0
    }

    /// The official release's per-hand layout [r6 (columns), θ45, transl3].
    pub fn to_release(&self, j0: &Vec3) -> [f64; HAND_DIM] {
        let mut out = [0.0; HAND_DIM];
        out[0..6].copy_from_slice(&self.0[R]);
        out[6..51].copy_from_slice(&self.0[THETA]);
        out[51..54].copy_from_slice(self.mano_transl(j0).as_slice());
        out
    }

    /// Inverse of [`Self::to_release`].
    pub fn from_release(v: &[f64; HAND_DIM], j0: &Vec3) -> Self {
        let mut s = [0.0; HAND_DIM];
        s[R].copy_from_slice(&v[0..6]);
        s[THETA].copy_from_slice(&v[6..51]);
        let wrist = Vec3::from_column_slice(&v[51..54]) + j0;
        s[P].copy_from_slice(wrist.as_slice());
        Self(s)
    }
}

/// Split a 108-d two-hand state into (left, right).
pub fn split_hands(x: &[f64; STATE_DIM]) -> (HandState, HandState) {
    let mut l = [0.0; HAND_DIM];
    let mut r = [0.0; HAND_DIM];
    l.copy_from_slice(&x[..HAND_DIM]);
    r.copy_from_slice(&x[HAND_DIM..]);
    (HandState(l), HandState(r))
}

/// Join (left, right) into the 108-d state.
pub fn join_hands(left: &HandState, right: &HandState) -> [f64; STATE_DIM] {
    let mut x = [0.0; STATE_DIM];
    x[..HAND_DIM].copy_from_slice(&left.0);
    x[HAND_DIM..].copy_from_slice(&right.0);
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;

    fn sample() -> HandState {
        let mut theta = [0.0; 45];
        for (i, t) in theta.iter_mut().enumerate() {
            *t = 0.01 * i as f64;
        }
        HandState::new(
            &Vec3::new(0.1, 0.2, 0.3),
            &axis_angle_to_matrix(&Vec3::new(0.4, -0.2, 0.1)),
            &theta,
        )
    }

    #[test]
    fn layout_is_contiguous_and_complete() {
        assert_eq!(P.end, R.start);
        assert_eq!(R.end, THETA.start);
        assert_eq!(THETA.end, HAND_DIM);
        assert_eq!(THETA.len(), 3 * FINGER_JOINTS);
        let wrist: Vec<usize> = (0..STATE_DIM).filter(|&c| is_wrist_channel(c)).collect();
        let expected: Vec<usize> = (0..9).chain(54..63).collect();
        assert_eq!(wrist, expected);
    }

    #[test]
    fn release_round_trip_and_transl_relation() {
        let s = sample();
        let j0 = Vec3::new(0.09, 0.005, 0.006);
        let rel = s.to_release(&j0);
        assert_eq!(&rel[0..6], &s.0[3..9]);
        assert!((Vec3::from_column_slice(&rel[51..54]) + j0 - s.wrist()).norm() < 1e-15);
        let back = HandState::from_release(&rel, &j0);
        for (a, b) in back.0.iter().zip(s.0) {
            assert!((a - b).abs() < 1e-15);
        }
        let t = s.mano_transl(&j0);
        let again = HandState::from_mano_transl(&t, &j0, &s.rotation().unwrap(), &s.theta());
        assert!((again.wrist() - s.wrist()).norm() < 1e-15);
    }

    #[test]
    fn split_join_round_trip() {
        let l = sample();
        let mut r = sample();
        r.0[0] = 9.0;
        let x = join_hands(&l, &r);
        assert_eq!(x[54], 9.0);
        let (l2, r2) = split_hands(&x);
        assert_eq!((l2, r2), (l, r));
    }
}
