//! Camera-frame observations → world frame, and the gap handling of the SLAM-projection
//! baseline (paper Tables 1, 3: "observations to world, no prior, gaps held or interpolated").

use crate::camera::CameraPose;
use crate::rotation::{Rot6Convention, matrix_from_6d, matrix_to_6d};
use crate::state::{HAND_DIM, HandState, R};

/// Lift one hand's camera-frame observations into the world with a camera track. Frames that
/// are undetected (or whose rotation is degenerate) are `None`.
pub fn lift_to_world(
    obs_cam: &[HandState],
    detected: &[bool],
    cams: &[CameraPose],
) -> Vec<Option<HandState>> {
    obs_cam
        .iter()
        .zip(detected)
        .zip(cams)
        .map(|((o, &d), cam)| if d { cam.hand_to_world(o).ok() } else { None })
        .collect()
}

/// How the SLAM-projection baseline fills frames without an observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GapFill {
    /// Hold the last observation (the first one before any).
    Hold,
    /// Linear in position and θ, slerp in rotation, between the neighbouring observations;
    /// held at the ends.
    Interpolate,
}

/// Fill the gaps of a track. `None` when the track has no observation at all.
pub fn fill_gaps(track: &[Option<HandState>], fill: GapFill) -> Option<Vec<HandState>> {
    let known: Vec<usize> = (0..track.len()).filter(|&t| track[t].is_some()).collect();
    let (&first, &last) = (known.first()?, known.last()?);
    let at = |t: usize| track[t].expect("index taken from the known frames");
    let mut out = Vec::with_capacity(track.len());
    let mut next = 0; // index into `known` of the first known frame ≥ t
    for (t, slot) in track.iter().enumerate() {
        while next < known.len() && known[next] < t {
            next += 1;
        }
        let s = match *slot {
            Some(s) => s,
            None if t < first => at(first),
            None if t > last => at(last),
            None => {
                let (a, b) = (known[next - 1], known[next]);
                match fill {
                    GapFill::Hold => at(a),
                    GapFill::Interpolate => {
                        lerp_state(&at(a), &at(b), (t - a) as f64 / (b - a) as f64)
                    }
                }
            }
        };
        out.push(s);
    }
    Some(out)
}

fn lerp_state(a: &HandState, b: &HandState, u: f64) -> HandState {
    let mut s = [0.0; HAND_DIM];
    for (i, v) in s.iter_mut().enumerate() {
        *v = a.0[i] + (b.0[i] - a.0[i]) * u;
    }
    let rot = |h: &HandState| {
        matrix_from_6d(&h.r6(), Rot6Convention::Columns)
            .map(|m| crate::rotation::unit_quaternion(&m))
            .ok()
    };
    if let (Some(qa), Some(qb)) = (rot(a), rot(b)) {
        let m = qa.slerp(&qb, u).to_rotation_matrix().into_inner();
        s[R].copy_from_slice(&matrix_to_6d(&m, Rot6Convention::Columns));
    }
    HandState(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;
    use crate::{Mat3, Vec3};

    fn at(x: f64, yaw: f64) -> HandState {
        HandState::new(
            &Vec3::new(x, 0.0, 0.0),
            &axis_angle_to_matrix(&Vec3::new(0.0, 0.0, yaw)),
            &[x; 45],
        )
    }

    #[test]
    fn hold_and_interpolate() {
        let track = vec![
            None,
            Some(at(1.0, 0.0)),
            None,
            None,
            Some(at(4.0, 0.3)),
            None,
        ];
        let held = fill_gaps(&track, GapFill::Hold).unwrap();
        assert_eq!(held[0], at(1.0, 0.0));
        assert_eq!(held[3], at(1.0, 0.0));
        assert_eq!(held[5], at(4.0, 0.3));
        let lin = fill_gaps(&track, GapFill::Interpolate).unwrap();
        assert!((lin[2].wrist().x - 2.0).abs() < 1e-12);
        assert!((lin[3].theta()[0] - 3.0).abs() < 1e-12);
        let yaw = crate::geodesic_angle(&Mat3::identity(), &lin[2].rotation().unwrap());
        assert!((yaw - 0.1).abs() < 1e-9);
        assert!(fill_gaps(&[None, None], GapFill::Hold).is_none());
    }
}
