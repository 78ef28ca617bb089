//! Camera-frame observations → world frame, and the gap handling of the SLAM-projection
//! baseline (paper Tables 1, 3: "observations to world, no prior, gaps held or interpolated").

use crate::Vec3;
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

/// Maximal runs of consecutive `true` frames (a hand's detection runs, a track's valid
/// spans), as index ranges in order.
pub fn runs(flags: &[bool]) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = None;
    for (t, &v) in flags.iter().chain(std::iter::once(&false)).enumerate() {
        match (v, start) {
            (true, None) => start = Some(t),
            (false, Some(s)) => {
                out.push(s..t);
                start = None;
            }
            _ => {}
        }
    }
    out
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
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Carry {
    /// The world: a missing hand stays where it was last seen (the paper's baseline).
    World,
    /// The camera centre's translation: a missing hand keeps its offset from the wearer's head
    /// as the wearer moves (the hands are on the body that carries the head).
    Translation,
    /// The camera: a missing hand keeps its pose relative to the head, turns included.
    Camera,
    /// The walking body ([`walking_body`], the camera track at `fps` frames per second, `up`
    /// the world's up axis where it is known): a missing hand keeps its offset from the camera
    /// centre and turns with the heading of a wearer who walks; a wearer who stands carries it
    /// as `Translation` does.
    Walk { fps: f64, up: Option<Vec3> },
}

/// Below this speed (m/s) the wearer of [`walking_body`] is taken to stand, its heading held;
/// from [`WALK_FULL`] on its body faces where it walks. Brisk indoor walking is 0.5–1 m/s; a
/// wearer at a table drifts at a few cm/s.
pub const WALK_FROM: f64 = 0.2;
/// See [`WALK_FROM`].
pub const WALK_FULL: f64 = 0.5;
/// [`walking_body`] averages the heading and the walking speed over this many seconds
/// (centred): about two strides, so each step's sway cancels.
pub const WALK_WINDOW_S: f64 = 1.0;

/// The frame of a walking body, per frame of a camera track at `fps`: centred on the camera and
/// turned about the up axis ū (`up` where the world's is known, else the mean of the cameras'
/// image-up axes, −y in OpenCV axes: a head rolls little) from one frame to the next by the
/// change of the body's heading, scaled by how fast the wearer walks (none below [`WALK_FROM`],
/// all of it from [`WALK_FULL`]). The heading is the camera's forward axis averaged over
/// [`WALK_WINDOW_S`] centred on the frame (narrower near the clip's ends, so it does not lag)
/// and projected off ū: a walker's torso follows where the head looks over a
/// second or so, and the hands go with the torso; a wearer standing at a task turns its head
/// alone. Frame 0's rotation is the identity. Built from the track alone (without `up`, no
/// gravity or axis convention is needed), it turns with any rigid change of the world that
/// turns `up` with it.
pub fn walking_body(cams: &[CameraPose], fps: f64, up: Option<Vec3>) -> Vec<CameraPose> {
    let n = cams.len();
    let half = ((WALK_WINDOW_S * fps / 2.0).round() as usize).max(1);
    let window = |t: usize| (t.saturating_sub(half), (t + half).min(n - 1));
    let up = up.unwrap_or_else(|| {
        -cams
            .iter()
            .map(|c| c.rotation.column(1).into_owned())
            .sum::<Vec3>()
    });
    let Some(up) = up.try_normalize(1e-9) else {
        return cams.to_vec();
    };
    let flat = |v: Vec3| v - up * up.dot(&v);
    let gate = |v: f64| ((v - WALK_FROM) / (WALK_FULL - WALK_FROM)).clamp(0.0, 1.0);
    // Per frame: the heading, and how far the wearer walks (the speed's gate), over the window.
    let (headings, walking): (Vec<Vec3>, Vec<f64>) = (0..n)
        .map(|t| {
            let (a, b) = window(t);
            // The heading's window stays centred on t (it narrows near the clip's ends, where a
            // one-sided window would lag behind the head); the speed's spans the whole window.
            let m = half.min(t).min(n - 1 - t);
            let forward: Vec3 = (t - m..=t + m)
                .map(|k| cams[k].rotation.column(2).into_owned())
                .sum();
            let speed = flat(cams[b].centre - cams[a].centre).norm() * fps / (b - a).max(1) as f64;
            (flat(forward), gate(speed))
        })
        .unzip();
    let mut yaw = 0.0;
    (0..n)
        .map(|t| {
            if t > 0 {
                let (last, h) = (headings[t - 1], headings[t]);
                let turn = up.dot(&last.cross(&h)).atan2(last.dot(&h));
                yaw += turn * walking[t - 1].min(walking[t]);
            }
            CameraPose {
                rotation: crate::rotation::axis_angle_to_matrix(&(up * yaw)),
                centre: cams[t].centre,
            }
        })
        .collect()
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
            (Carry::Camera | Carry::Walk { .. }, false) => cam.hand_to_camera(s).ok(),
            (Carry::Camera | Carry::Walk { .. }, true) => cam.hand_to_world(s).ok(),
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
    let body;
    let cams = match carry {
        Carry::Walk { fps, up } => {
            body = walking_body(cams, fps, up);
            &body[..]
        }
        _ => cams,
    };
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

    /// A camera on a circle of `radius` m at `speed` m/s, looking along its path, image-up +z.
    fn circling(n: usize, radius: f64, speed: f64) -> Vec<CameraPose> {
        (0..n)
            .map(|t| {
                let a = speed / radius * t as f64 / 30.0;
                let forward = Vec3::new(-a.sin(), a.cos(), 0.0);
                let up = Vec3::z();
                CameraPose {
                    rotation: Mat3::from_columns(&[forward.cross(&up), -up, forward]),
                    centre: Vec3::new(radius * a.cos(), radius * a.sin(), 1.6),
                }
            })
            .collect()
    }

    #[test]
    fn a_walker_takes_an_unseen_hand_round_its_turns() {
        // Walking a circle at 1 m/s facing the path: a hand fixed to the walker is bridged and
        // held exactly, to the clip's last frame: the heading's window stays centred there (a
        // one-sided window would lag behind the turn).
        let cams = circling(150, 2.0, 1.0);
        let in_body = at(0.3, 0.4);
        let truth: Vec<HandState> = cams
            .iter()
            .map(|c| c.hand_to_world(&in_body).unwrap())
            .collect();
        let track: Vec<Option<HandState>> = (0..150)
            .map(|t| [20, 100].contains(&t).then_some(truth[t]))
            .collect();
        let walk = Carry::Walk {
            fps: 30.0,
            up: None,
        };
        let filled = fill_gaps_carried(&track, &cams, GapFill::Interpolate, walk).unwrap();
        for t in 20..150 {
            let d = filled[t].0.iter().zip(&truth[t].0);
            assert!(
                d.into_iter().all(|(x, y)| (x - y).abs() < 1e-9),
                "frame {t}"
            );
        }
        // Carried by the translation alone it would stay behind the turn by metres' worth.
        let still = fill_gaps_carried(&track, &cams, GapFill::Interpolate, Carry::Translation);
        assert!((still.unwrap()[149].wrist() - truth[149].wrist()).norm() > 0.1);
    }

    #[test]
    fn a_standing_wearer_turns_its_head_alone() {
        // Head turns at a standstill (and a slow shuffle below the walking speed) leave an
        // unseen hand where the translation carry puts it.
        let mut cams = circling(90, 0.05, 0.05);
        for (t, c) in cams.iter_mut().enumerate() {
            c.rotation = axis_angle_to_matrix(&Vec3::new(0.0, 0.0, 0.8 * (t as f64 / 20.0).sin()))
                * c.rotation;
        }
        let track: Vec<Option<HandState>> = (0..90)
            .map(|t| {
                [10, 70]
                    .contains(&t)
                    .then(|| at(0.1 * t as f64, 0.02 * t as f64))
            })
            .collect();
        let walk = fill_gaps_carried(
            &track,
            &cams,
            GapFill::Interpolate,
            Carry::Walk {
                fps: 30.0,
                up: None,
            },
        );
        let translation =
            fill_gaps_carried(&track, &cams, GapFill::Interpolate, Carry::Translation);
        for (a, b) in walk.unwrap().iter().zip(&translation.unwrap()) {
            assert!(a.0.iter().zip(&b.0).all(|(x, y)| (x - y).abs() < 1e-9));
        }
    }

    #[test]
    fn runs_are_maximal() {
        let v = [true, true, false, true, false, false, true];
        assert_eq!(runs(&v), vec![0..2, 3..4, 6..7]);
        assert!(runs(&[false, false]).is_empty());
    }

    #[test]
    fn the_walking_body_turns_with_the_world() {
        // Any rigid change of the world (an axis change, a turn and an offset) moves the bridge
        // with it: the walking body needs no gravity or axis convention.
        let cams = circling(120, 1.5, 0.8);
        let track: Vec<Option<HandState>> = (0..120)
            .map(|t| {
                [5, 40, 90]
                    .contains(&t)
                    .then(|| at(0.2 + 0.01 * t as f64, 0.1))
            })
            .collect();
        let q = axis_angle_to_matrix(&Vec3::new(0.3, 1.2, -0.7));
        let c = Vec3::new(2.0, -1.0, 0.5);
        let moved = |s: &HandState| {
            HandState::new(
                &(q * s.wrist() + c),
                &(q * s.rotation().unwrap()),
                &s.theta(),
            )
        };
        let moved_cams: Vec<CameraPose> = cams.iter().map(|p| p.moved(&q, &c)).collect();
        let moved_track: Vec<_> = track.iter().map(|s| s.map(|s| moved(&s))).collect();
        // Up from the cameras, or given (and turned with the world).
        for up in [None, Some(Vec3::z())] {
            let walk = |up| Carry::Walk { fps: 30.0, up };
            let a = fill_gaps_carried(&track, &cams, GapFill::Interpolate, walk(up)).unwrap();
            let moved_up = walk(up.map(|u| q * u));
            let b = fill_gaps_carried(&moved_track, &moved_cams, GapFill::Interpolate, moved_up);
            for (t, (a, b)) in a.iter().zip(&b.unwrap()).enumerate() {
                let a = moved(a);
                assert!(
                    a.0.iter().zip(&b.0).all(|(x, y)| (x - y).abs() < 1e-9),
                    "frame {t}"
                );
            }
        }
    }
}
