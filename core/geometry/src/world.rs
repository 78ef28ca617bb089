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

/// The frame in which [`fill_gaps_carried`] holds or interpolates a hand across a gap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Carry {
    /// The world: a missing hand stays where it was last seen (the paper's baseline).
    World,
    /// The camera centre's translation: a missing hand keeps its offset from the wearer's head
    /// as the wearer moves (the hands are on the body that carries the head).
    Translation,
    /// The camera: a missing hand keeps its pose relative to the head, turns included.
    Camera,
}

impl Carry {
    /// A world-frame state in this frame, or (`back`) one in this frame in the world.
    fn carry(self, s: &HandState, cam: &CameraPose, back: bool) -> Option<HandState> {
        match (self, back) {
            (Carry::World, _) => Some(*s),
            (Carry::Translation, _) => {
                let mut s = *s;
                s.shift_wrist(&if back { cam.centre } else { -cam.centre });
                Some(s)
            }
            (Carry::Camera, false) => cam.hand_to_camera(s).ok(),
            (Carry::Camera, true) => cam.hand_to_world(s).ok(),
        }
    }
}

/// [`fill_gaps`] in the frame `carry` names, the camera track `cams` per frame. `None` when the
/// track has no observation at all (or, for `Camera`, a rotation does not decode).
pub fn fill_gaps_carried(
    track: &[Option<HandState>],
    cams: &[CameraPose],
    fill: GapFill,
    carry: Carry,
) -> Option<Vec<HandState>> {
    let carried: Vec<Option<HandState>> = track
        .iter()
        .zip(cams)
        .map(|(s, cam)| s.and_then(|s| carry.carry(&s, cam, false)))
        .collect();
    fill_gaps(&carried, fill)?
        .iter()
        .zip(cams)
        .map(|(s, cam)| carry.carry(s, cam, true))
        .collect()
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

    #[test]
    fn a_hand_carried_by_the_camera_is_filled_exactly_in_the_camera_frame() {
        // The camera walks along y and turns; the hand is fixed in the camera frame.
        let cams: Vec<CameraPose> = (0..8)
            .map(|t| CameraPose {
                rotation: axis_angle_to_matrix(&Vec3::new(0.0, 0.0, 0.1 * t as f64)),
                centre: Vec3::new(0.0, 0.3 * t as f64, 1.5),
            })
            .collect();
        let in_cam = at(0.4, 0.2);
        let truth: Vec<HandState> = cams
            .iter()
            .map(|c| c.hand_to_world(&in_cam).unwrap())
            .collect();
        let track: Vec<Option<HandState>> = truth
            .iter()
            .enumerate()
            .map(|(t, s)| [0, 6].contains(&t).then_some(*s))
            .collect();
        let camera = fill_gaps_carried(&track, &cams, GapFill::Interpolate, Carry::Camera).unwrap();
        for (t, (a, b)) in camera.iter().zip(&truth).enumerate() {
            assert!(
                a.0.iter().zip(&b.0).all(|(x, y)| (x - y).abs() < 1e-9),
                "frame {t}"
            );
        }
        // Carried by the translation alone, the wrist keeps its offset from the camera centre.
        let moved = fill_gaps_carried(&track, &cams, GapFill::Hold, Carry::Translation).unwrap();
        for t in 0..8 {
            let anchor = if t < 6 { 0 } else { 6 };
            let want = truth[anchor].wrist() - cams[anchor].centre + cams[t].centre;
            assert!((moved[t].wrist() - want).norm() < 1e-12, "frame {t}");
        }
        // In the world it is the paper's baseline.
        assert_eq!(
            fill_gaps_carried(&track, &cams, GapFill::Hold, Carry::World),
            fill_gaps(&track, GapFill::Hold)
        );
    }
}
