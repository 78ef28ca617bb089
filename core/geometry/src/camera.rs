//! Camera poses and pinhole projection.
//!
//! Camera frame convention: OpenCV (x right, y down, z forward), metres. A [`CameraPose`] holds
//! the camera-to-world rotation R_wc and the camera centre c in the world, so a world point X
//! has camera coordinates R_wcᵀ(X − c).

use crate::rotation::{Rot6Convention, matrix_from_6d, matrix_to_6d};
use crate::state::{HAND_DIM, HandState, P, R};
use crate::{GeomError, Mat3, Vec3};

/// Camera-to-world pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// R_wc: columns are the camera axes in world coordinates.
    pub rotation: Mat3,
    /// Camera centre in the world, metres.
    pub centre: Vec3,
}

/// The 9-d camera feature g = [first two columns of R_wc (6); centre (3)] (paper Sec. 3
/// "Setup and notation"; release `cam_feats`, datasets.md §3.5).
pub const CAMERA_DIM: usize = 9;

impl CameraPose {
    /// The camera at the world origin, axes along the world's.
    pub const IDENTITY: Self = Self {
        rotation: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        centre: Vec3::new(0.0, 0.0, 0.0),
    };

    /// This camera after the rigid change of the world x ↦ R x + t.
    pub fn moved(&self, r: &Mat3, t: &Vec3) -> Self {
        Self {
            rotation: r * self.rotation,
            centre: r * self.centre + t,
        }
    }

    pub fn world_to_camera(&self, x: &Vec3) -> Vec3 {
        self.rotation.transpose() * (x - self.centre)
    }

    pub fn camera_to_world(&self, x: &Vec3) -> Vec3 {
        self.rotation * x + self.centre
    }

    pub fn to_features(&self) -> [f64; CAMERA_DIM] {
        let mut g = [0.0; CAMERA_DIM];
        g[..6].copy_from_slice(&matrix_to_6d(&self.rotation, Rot6Convention::Columns));
        g[6..].copy_from_slice(self.centre.as_slice());
        g
    }

    pub fn from_features(g: &[f64; CAMERA_DIM]) -> Result<Self, GeomError> {
        let mut r6 = [0.0; 6];
        r6.copy_from_slice(&g[..6]);
        Ok(Self {
            rotation: matrix_from_6d(&r6, Rot6Convention::Columns)?,
            centre: Vec3::new(g[6], g[7], g[8]),
        })
    }

    /// Lift a camera-frame hand state (wrist position in camera coordinates, camera-frame wrist
    /// rotation) into the world: p_w = R_wc p_c + c, R_w = R_wc R_c; θ is frame-free.
    pub fn hand_to_world(&self, hand: &HandState) -> Result<HandState, GeomError> {
        self.map_hand(hand, |p| self.camera_to_world(p), self.rotation)
    }

    /// Inverse of [`Self::hand_to_world`].
    pub fn hand_to_camera(&self, hand: &HandState) -> Result<HandState, GeomError> {
        self.map_hand(hand, |p| self.world_to_camera(p), self.rotation.transpose())
    }

    fn map_hand(
        &self,
        hand: &HandState,
        point: impl Fn(&Vec3) -> Vec3,
        rot: Mat3,
    ) -> Result<HandState, GeomError> {
        let mut out = [0.0; HAND_DIM];
        out.copy_from_slice(&hand.0);
        out[P].copy_from_slice(point(&hand.wrist()).as_slice());
        out[R].copy_from_slice(&matrix_to_6d(
            &(rot * hand.rotation()?),
            Rot6Convention::Columns,
        ));
        Ok(HandState(out))
    }
}

/// Pinhole intrinsics and image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: f64,
    pub height: f64,
}

impl Intrinsics {
    /// Project a camera-frame point; `None` behind (or within 1 cm of) the camera.
    pub fn project(&self, x: &Vec3) -> Option<(f64, f64)> {
        (x.z > 0.01).then(|| (self.fx * x.x / x.z + self.cx, self.fy * x.y / x.z + self.cy))
    }

    pub fn contains(&self, uv: (f64, f64)) -> bool {
        (0.0..self.width).contains(&uv.0) && (0.0..self.height).contains(&uv.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;

    #[test]
    fn hand_round_trip_through_camera() {
        let cam = CameraPose {
            rotation: axis_angle_to_matrix(&Vec3::new(0.4, 1.0, -0.2)),
            centre: Vec3::new(0.1, -0.3, 1.5),
        };
        let theta = [0.1; 45];
        let hand = HandState::new(
            &Vec3::new(0.4, 0.1, 0.8),
            &axis_angle_to_matrix(&Vec3::new(-0.3, 0.2, 0.9)),
            &theta,
        );
        let back = cam
            .hand_to_world(&cam.hand_to_camera(&hand).unwrap())
            .unwrap();
        for (a, b) in back.0.iter().zip(hand.0) {
            assert!((a - b).abs() < 1e-12);
        }
        let g = cam.to_features();
        let again = CameraPose::from_features(&g).unwrap();
        assert!((again.rotation - cam.rotation).abs().max() < 1e-12);
    }

    #[test]
    fn projection_of_the_optical_axis_is_the_principal_point() {
        let k = Intrinsics {
            fx: 300.0,
            fy: 300.0,
            cx: 256.0,
            cy: 200.0,
            width: 512.0,
            height: 400.0,
        };
        assert_eq!(k.project(&Vec3::new(0.0, 0.0, 2.0)), Some((256.0, 200.0)));
        assert_eq!(k.project(&Vec3::new(0.0, 0.0, -1.0)), None);
        assert!(!k.contains((600.0, 10.0)));
    }
}
