//! The canonical gravity-aligned frame of a clip (the StableHand release's `tcanon`,
//! `../shared/specs/datasets.md` §3.4): origin at the frame-0 camera centre, axes from the
//! frame-0 camera turned so that gravity points along −y. HOT3D's gravity is (0, −1, 0), ARCTIC's
//! (0, 0, −1).
//!
//! Because the hand state stores the wrist (not MANO's `transl`), a hand maps with the rigid
//! transform alone: J0(β) cancels.

use crate::camera::CameraPose;
use crate::state::HandState;
use crate::{GeomError, Mat3, Vec3};

/// Above this |z · ĝ'| the camera's forward axis is too close to gravity to build the frame
/// from; its x axis is used instead.
const FORWARD_PARALLEL: f64 = 0.95;

/// The rigid map world → canonical frame: x ↦ R_cfw (x − c₀).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanonicalFrame {
    pub r_cfw: Mat3,
    pub origin: Vec3,
}

impl CanonicalFrame {
    /// The frame of a clip whose frame-0 camera is `camera0`, for world gravity `gravity`
    /// (datasets.md §3.4): g' = R_cw0 g; y = −ĝ'; z = the camera's forward axis (its x axis if
    /// within [`FORWARD_PARALLEL`] of ĝ') orthogonalised to ĝ'; x = ŷ × z, z = x × y;
    /// R_grav = [x; y; z] (rows), R_cfw = R_grav R_cw0, origin c₀.
    pub fn new(camera0: &CameraPose, gravity: &Vec3) -> Result<Self, GeomError> {
        let g_norm = gravity.norm();
        // Also refuses NaN.
        if g_norm.is_nan() || g_norm <= 1e-12 {
            return Err(GeomError::Model(format!(
                "gravity {gravity:?} has no direction"
            )));
        }
        let r_cw0 = camera0.rotation.transpose();
        let g = r_cw0 * (gravity / g_norm);
        let y = -g;
        let z_axis = Vec3::z();
        let f = if z_axis.dot(&g).abs() > FORWARD_PARALLEL {
            Vec3::x()
        } else {
            z_axis
        };
        let z = (f - g * f.dot(&g)).normalize();
        let x = y.cross(&z).normalize();
        let z = x.cross(&y);
        let r_grav = Mat3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Ok(Self {
            r_cfw: r_grav * r_cw0,
            origin: camera0.centre,
        })
    }

    pub fn point(&self, x: &Vec3) -> Vec3 {
        self.r_cfw * (x - self.origin)
    }

    /// A camera pose: R_wc ↦ R_cfw R_wc, c ↦ R_cfw (c − c₀).
    pub fn camera(&self, c: &CameraPose) -> CameraPose {
        CameraPose {
            rotation: self.r_cfw * c.rotation,
            centre: self.point(&c.centre),
        }
    }

    /// A world-frame hand: wrist ↦ R_cfw (wrist − c₀), global rotation R ↦ R_cfw R, articulation
    /// unchanged.
    pub fn hand(&self, h: &HandState) -> Result<HandState, GeomError> {
        Ok(HandState::new(
            &self.point(&h.wrist()),
            &(self.r_cfw * h.rotation()?),
            &h.theta(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;

    fn camera(aa: [f64; 3], c: [f64; 3]) -> CameraPose {
        CameraPose {
            rotation: axis_angle_to_matrix(&Vec3::new(aa[0], aa[1], aa[2])),
            centre: Vec3::new(c[0], c[1], c[2]),
        }
    }

    #[test]
    fn gravity_points_down_y_and_the_first_camera_sits_at_the_origin() {
        for (aa, g) in [
            ([0.3, -1.2, 0.5], Vec3::new(0.0, -1.0, 0.0)),
            ([2.0, 0.1, -0.4], Vec3::new(0.0, 0.0, -1.0)),
            // Camera looking straight down gravity: the x-axis fallback.
            (
                [std::f64::consts::FRAC_PI_2, 0.0, 0.0],
                Vec3::new(0.0, 1.0, 0.0),
            ),
        ] {
            let cam0 = camera(aa, [0.4, 1.6, -0.2]);
            let f = CanonicalFrame::new(&cam0, &g).unwrap();
            let r = f.r_cfw;
            assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            let down = r * g.normalize();
            assert!(
                (down - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12,
                "{down:?}"
            );
            let c0 = f.camera(&cam0);
            assert!(c0.centre.norm() < 1e-12);
            // The canonical camera 0 keeps its forward axis in the plane x = 0 (no yaw about y).
            let forward = c0.rotation * Vec3::z();
            if forward.dot(&Vec3::y()).abs() < FORWARD_PARALLEL {
                assert!(forward.x.abs() < 1e-12, "{forward:?}");
            }
        }
    }

    #[test]
    fn hands_and_cameras_move_rigidly_together() {
        let f =
            CanonicalFrame::new(&camera([0.3, 0.2, 0.1], [1.0, 2.0, 3.0]), &-Vec3::y()).unwrap();
        let h = HandState::new(
            &Vec3::new(0.5, 1.0, 2.5),
            &axis_angle_to_matrix(&Vec3::new(0.1, 0.7, -0.3)),
            &[0.05; 45],
        );
        let cam = camera([-0.4, 0.9, 0.2], [0.7, 1.5, 2.0]);
        let (h2, cam2) = (f.hand(&h).unwrap(), f.camera(&cam));
        // What the camera sees is the same in both frames.
        let seen = cam.world_to_camera(&h.wrist());
        assert!((cam2.world_to_camera(&h2.wrist()) - seen).norm() < 1e-12);
        let rel = cam.rotation.transpose() * h.rotation().unwrap();
        let rel2 = cam2.rotation.transpose() * h2.rotation().unwrap();
        assert!((rel - rel2).norm() < 1e-12);
        assert_eq!(h2.theta(), h.theta());
    }

    #[test]
    fn zero_gravity_is_an_error() {
        assert!(CanonicalFrame::new(&camera([0.0; 3], [0.0; 3]), &Vec3::zeros()).is_err());
    }
}
