//! Pure geometry for stablehand: the hand-state channel layout, rotation representations,
//! similarity fitting and forward kinematics of a MANO-topology hand.
//!
//! Everything here is a deterministic function of its inputs: no files, no threads, no I/O.
//! Units are metres and radians unless a name says otherwise (`_mm`).

pub mod camera;
pub mod canonical;
pub mod depth_prior;
pub mod fit;
pub mod handedness;
pub mod kinematics;
pub mod mano;
pub mod rotation;
pub mod sim3;
pub mod skeleton;
pub mod smooth;
pub mod state;
pub mod translation_base;
pub mod world;

pub use camera::{CameraPose, Intrinsics};
pub use canonical::CanonicalFrame;
pub use kinematics::{HandModel, HandPose, PosedHand};
pub use mano::{ManoArrays, ManoHands, ManoModel, PoseSpace};
pub use rotation::{Rot6Convention, geodesic_angle};
pub use sim3::{Sim3, umeyama};
pub use skeleton::{OpenSkeleton, Side};
pub use state::HandState;

/// 3-vector in f64, the only vector type used by the geometry API.
pub type Vec3 = nalgebra::Vector3<f64>;
/// 3×3 matrix in f64 (rotations are kept as plain matrices at the API boundary).
pub type Mat3 = nalgebra::Matrix3<f64>;

/// Errors from geometric decoding and model construction.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeomError {
    #[error("degenerate 6D rotation (a column has norm < {eps:e} or the two are parallel)")]
    Degenerate6d { eps: f64 },
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        what: &'static str,
        expected: String,
        got: String,
    },
    #[error("{0}")]
    Model(String),
}
