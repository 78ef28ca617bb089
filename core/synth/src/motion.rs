//! Ground-truth world motion: a scripted tabletop task for both hands and a head-mounted camera.
//!
//! World frame: metres, +z up, the wearer at the origin facing +x, +y to their left; the work
//! surface is the plane z = [`TABLE_Z`].

use nalgebra::{Rotation3, Unit, UnitQuaternion};
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::rotation::matrix_to_axis_angle;
use stablehand_geometry::skeleton::{HINGES, Hinge, Side};
use stablehand_geometry::state::HandState;
use stablehand_geometry::{Mat3, Vec3};
use stablehand_rng::Rng;

pub const TABLE_Z: f64 = 0.78;

/// Minimum-jerk blend s(u) = 10u³ − 15u⁴ + 6u⁵ (zero velocity and acceleration at both ends).
fn min_jerk(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Grip {
    Power,
    Precision,
}

/// One keyframe of a hand's task script.
#[derive(Clone, Copy, Debug)]
struct Key {
    time: f64,
    wrist: Vec3,
    rotation: UnitQuaternion<f64>,
    /// Finger closure, 0 = open, 1 = full grip.
    closure: f64,
    grip: Grip,
}

/// Palm down, fingers forward (+x), back of the hand up: the open skeleton's −Y (finger axis)
/// maps to world +x, its +Z (dorsal) to world +z. Valid for both hands because the left model is
/// the mirror image through the local x = 0 plane.
fn palm_down() -> UnitQuaternion<f64> {
    let r = Mat3::from_columns(&[Vec3::y(), -Vec3::x(), Vec3::z()]);
    stablehand_geometry::rotation::unit_quaternion(&r)
}

fn side_sign(side: Side) -> f64 {
    match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    }
}

fn random_orientation(rng: &mut Rng, side: Side) -> UnitQuaternion<f64> {
    let yaw =
        UnitQuaternion::from_axis_angle(&Vec3::z_axis(), side_sign(side) * rng.range(-0.2, 0.5));
    let pitch = UnitQuaternion::from_axis_angle(&Vec3::y_axis(), rng.range(-0.1, 0.45));
    // Roll about the forearm axis: positive for the right hand turns the thumb up.
    let roll =
        UnitQuaternion::from_axis_angle(&Vec3::x_axis(), -side_sign(side) * rng.range(-0.3, 1.2));
    yaw * pitch * roll * palm_down()
}

fn rest_key(rng: &mut Rng, side: Side, time: f64) -> Key {
    Key {
        time,
        wrist: Vec3::new(
            rng.range(0.18, 0.28),
            side_sign(side) * rng.range(0.15, 0.25),
            TABLE_Z + rng.range(0.06, 0.14),
        ),
        rotation: random_orientation(rng, side),
        closure: rng.range(0.0, 0.25),
        grip: Grip::Power,
    }
}

fn object_position(rng: &mut Rng, side: Side) -> Vec3 {
    Vec3::new(
        rng.range(0.32, 0.6),
        side_sign(side) * rng.range(-0.05, 0.35),
        TABLE_Z + rng.range(0.03, 0.09),
    )
}

/// reach → grasp → move → release cycles, with idle pauses, covering `duration` seconds.
fn hand_script(rng: &mut Rng, side: Side, duration: f64) -> Vec<Key> {
    let mut keys = vec![rest_key(rng, side, 0.0)];
    let mut t = 0.0;
    while t < duration + 1.0 {
        let grip = if rng.chance(0.5) {
            Grip::Power
        } else {
            Grip::Precision
        };
        let obj = object_position(rng, side);
        let rot = random_orientation(rng, side);
        let place = obj
            + Vec3::new(
                rng.range(-0.15, 0.15),
                rng.range(-0.15, 0.15),
                rng.range(0.05, 0.2),
            );
        let steps = [
            (rng.range(0.5, 1.0), obj, rot, 0.1),  // reach, open
            (rng.range(0.25, 0.5), obj, rot, 1.0), // grasp
            (
                rng.range(0.5, 1.0),
                place,
                random_orientation(rng, side),
                1.0,
            ), // move
            (rng.range(0.25, 0.5), place, rot, 0.1), // release
        ];
        for (dt, wrist, rotation, closure) in steps {
            t += dt;
            keys.push(Key {
                time: t,
                wrist,
                rotation,
                closure,
                grip,
            });
        }
        if rng.chance(0.4) {
            t += rng.range(0.3, 0.8);
            keys.push(rest_key(rng, side, t));
        }
    }
    keys
}

/// Replace both scripts over [t0, t0 + 2.4 s] by a handover at a meeting point between the
/// hands: the giver brings a held object, the receiver closes on it, the giver lets go.
fn insert_handover(rng: &mut Rng, left: &mut Vec<Key>, right: &mut Vec<Key>, t0: f64) {
    let meet = Vec3::new(
        rng.range(0.35, 0.5),
        rng.range(-0.05, 0.05),
        TABLE_Z + rng.range(0.12, 0.22),
    );
    let giver_is_left = rng.chance(0.5);
    let face = |side: Side| {
        // Palms towards the midline: roll the hand ~80° about the forearm axis.
        UnitQuaternion::from_axis_angle(&Vec3::x_axis(), -side_sign(side) * 1.4) * palm_down()
    };
    for (keys, side) in [(&mut *left, Side::Left), (&mut *right, Side::Right)] {
        keys.retain(|k| k.time < t0 - 0.3 || k.time > t0 + 2.7);
        let giver = giver_is_left == (side == Side::Left);
        let offset = Vec3::new(0.0, side_sign(side) * 0.045, 0.0);
        let (c0, c1, c2) = if giver {
            (1.0, 1.0, 0.1)
        } else {
            (0.1, 1.0, 1.0)
        };
        let away = meet + Vec3::new(-0.1, side_sign(side) * 0.2, -0.05);
        for (dt, wrist, closure) in [
            (0.0, meet + offset, c0),
            (0.8, meet + offset, c1),
            (1.4, meet + offset, c2),
            (2.4, away, c2),
        ] {
            keys.push(Key {
                time: t0 + dt,
                wrist,
                rotation: face(side),
                closure,
                grip: Grip::Power,
            });
        }
        keys.sort_by(|a, b| a.time.total_cmp(&b.time));
    }
}

/// Hinge angles of an open hand and of the two grips (radians, clamped to the hinge ranges).
fn grip_angles(grip: Grip, closure: f64, jitter: &[f64; 20]) -> [f64; 20] {
    std::array::from_fn(|i| {
        let h = &HINGES[i];
        let open = match h.name {
            "cmc_abduction" => 0.25,
            "cmc_flexion" => 0.0,
            n if n.ends_with("abduction") => 0.0,
            _ => 0.08,
        };
        let closed = match (grip, h.name) {
            (_, n) if n.ends_with("abduction") && n.starts_with("mcp") => 0.0,
            (_, "cmc_abduction") => 0.55,
            (Grip::Power, "cmc_flexion") => 0.5,
            (Grip::Power, "mp_flexion") => 0.5,
            (Grip::Power, "ip_flexion") => 0.4,
            (Grip::Power, n) if n.starts_with("mcp") => 1.1,
            (Grip::Power, n) if n.starts_with("pm") => 1.3,
            (Grip::Power, _) => 0.9,
            (Grip::Precision, "cmc_flexion") => 0.3,
            (Grip::Precision, "mp_flexion") => 0.3,
            (Grip::Precision, "ip_flexion") => 0.2,
            (Grip::Precision, n) if n.ends_with("2_flexion") => 0.6,
            (Grip::Precision, n) if n.ends_with("3_flexion") => 0.5,
            (Grip::Precision, _) => 1.0,
        };
        (open + (closed - open) * closure + jitter[i]).clamp(h.range.0, h.range.1)
    })
}

/// Per-joint axis-angle θ (45) from the hinge angles: each joint's hinges compose in the listed
/// order about axes in the joint's local rest frame.
pub fn theta_from_hinges(side: Side, angles: &[f64; 20]) -> [f64; 45] {
    let mut local = [Mat3::identity(); 16];
    for (h, a) in HINGES.iter().zip(angles) {
        let axis = Unit::new_normalize(h.axis_for(side));
        local[h.joint] *= Rotation3::from_axis_angle(&axis, *a).into_inner();
    }
    let mut theta = [0.0; 45];
    for k in 1..16 {
        theta[3 * (k - 1)..3 * k].copy_from_slice(matrix_to_axis_angle(&local[k]).as_slice());
    }
    theta
}

/// Smooth low-amplitude wobble: a sum of three sinusoids with random phases.
struct Wobble {
    terms: [(f64, f64, f64); 3],
}

impl Wobble {
    fn new(rng: &mut Rng, amplitude: f64, max_hz: f64) -> Self {
        Self::between(rng, amplitude, 0.2, max_hz)
    }

    /// Terms of up to `amplitude` each at `min_hz`–`max_hz`.
    fn between(rng: &mut Rng, amplitude: f64, min_hz: f64, max_hz: f64) -> Self {
        Self {
            terms: std::array::from_fn(|_| {
                (
                    amplitude * rng.range(0.3, 1.0),
                    rng.range(min_hz, max_hz),
                    rng.range(0.0, std::f64::consts::TAU),
                )
            }),
        }
    }
    fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin())
            .sum()
    }
}

fn sample_script(keys: &[Key], t: f64) -> (Vec3, UnitQuaternion<f64>, f64, Grip) {
    let i = keys
        .partition_point(|k| k.time <= t)
        .clamp(1, keys.len() - 1);
    let (a, b) = (&keys[i - 1], &keys[i]);
    let u = min_jerk((t - a.time) / (b.time - a.time).max(1e-6));
    let grip = if u < 0.5 { a.grip } else { b.grip };
    (
        a.wrist.lerp(&b.wrist, u),
        a.rotation.slerp(&b.rotation, u),
        a.closure + (b.closure - a.closure) * u,
        grip,
    )
}

/// The digit a hinge moves: 0 the thumb, 1–4 the index to the little finger (MyoHand names
/// carry the digit number 2–5; the thumb's have none).
fn digit(h: &Hinge) -> usize {
    h.name
        .chars()
        .find(char::is_ascii_digit)
        .map_or(0, |c| c as usize - '1' as usize)
}

/// Frequencies of a digit's own closure (Hz): slower than the hinges' wander, as a real hand
/// shifts its grasp.
const DIGIT_HZ: (f64, f64) = (0.05, 0.25);

/// How far each hinge moves between the open hand and a full power grip (radians): one unit of a
/// digit's closure.
fn closure_span() -> [f64; 20] {
    let (open, closed) = (
        grip_angles(Grip::Power, 0.0, &[0.0; 20]),
        grip_angles(Grip::Power, 1.0, &[0.0; 20]),
    );
    std::array::from_fn(|i| closed[i] - open[i])
}

/// How the fingers move beside the scripted grips, both drawn from a stream of their own.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FingerWander {
    /// Each hinge's own slow wobble, radians per term.
    pub hinge: f64,
    /// Each digit's own slow closure, in units of the full grip per term: its joints flex
    /// together, as one digit of a real hand does.
    pub digit: f64,
}

/// Ground-truth world states of both hands for `frames` frames at `fps`. The scripted grips move
/// the fingers together; real hands also move them one by one. So each digit closes and opens on
/// its own, a slow wobble ([`DIGIT_HZ`]) of up to three times `wander.digit` of a full grip that
/// flexes its joints together, and each hinge wanders on its own (0.2–0.8 Hz) by up to three
/// times `wander.hinge` radians. Both are drawn from `wander_rng` (the hinges' first), every other
/// draw from `rng`: any wander gives the same script, wearer, camera and estimator, and none
/// gives the grips alone.
pub fn hand_motion(
    rng: &mut Rng,
    wander_rng: &mut Rng,
    wander: FingerWander,
    frames: usize,
    fps: f64,
) -> Vec<[HandState; 2]> {
    let duration = frames as f64 / fps;
    let mut left = hand_script(rng, Side::Left, duration);
    let mut right = hand_script(rng, Side::Right, duration);
    if rng.chance(0.35) && duration > 3.0 {
        let t0 = rng.range(0.5, duration - 2.5);
        insert_handover(rng, &mut left, &mut right, t0);
    }
    let per_hand: Vec<_> = [(&left, Side::Left), (&right, Side::Right)]
        .into_iter()
        .map(|(keys, side)| {
            let jitter: [f64; 20] = std::array::from_fn(|_| 0.08 * rng.normal());
            let tremor: [Wobble; 3] = std::array::from_fn(|_| Wobble::new(rng, 0.003, 1.5));
            let sway: [Wobble; 3] = std::array::from_fn(|_| Wobble::new(rng, 0.03, 0.8));
            let wiggle = Wobble::new(rng, 0.06, 1.0);
            let hinges: [Wobble; 20] =
                std::array::from_fn(|_| Wobble::new(wander_rng, wander.hinge, 0.8));
            (keys, side, jitter, tremor, sway, wiggle, hinges)
        })
        .collect();
    let digits: Vec<[Wobble; 5]> = (0..2)
        .map(|_| {
            std::array::from_fn(|_| {
                Wobble::between(wander_rng, wander.digit, DIGIT_HZ.0, DIGIT_HZ.1)
            })
        })
        .collect();
    let span = closure_span();
    (0..frames)
        .map(|f| {
            let t = f as f64 / fps;
            std::array::from_fn(|h| {
                let (keys, side, jitter, tremor, sway, wiggle, hinges) = &per_hand[h];
                let digits = &digits[h];
                let (wrist, rot, closure, grip) = sample_script(keys, t);
                let wrist = wrist + Vec3::from_fn(|i, _| tremor[i].at(t));
                let wobble = UnitQuaternion::from_scaled_axis(Vec3::from_fn(|i, _| sway[i].at(t)));
                let rotation = (wobble * rot).to_rotation_matrix().into_inner();
                let closure = (closure + wiggle.at(t)).clamp(0.0, 1.0);
                let offsets = std::array::from_fn(|i| {
                    jitter[i] + hinges[i].at(t) + digits[digit(&HINGES[i])].at(t) * span[i]
                });
                let theta = theta_from_hinges(*side, &grip_angles(grip, closure, &offsets));
                HandState::new(&wrist, &rotation, &theta)
            })
        })
        .collect()
}

/// OpenCV-convention look-at: camera z towards `target`, x to the right, y down, world +z up.
pub fn look_at(eye: &Vec3, target: &Vec3) -> Mat3 {
    let f = (target - eye).normalize();
    let x = f.cross(&Vec3::z()).normalize();
    let y = f.cross(&x);
    Mat3::from_columns(&[x, y, f])
}

/// Fast head turns: a yaw (and upward pitch) offset that ramps in over ~0.25 s, holds, and ramps
/// back, taking the hands out of view.
struct HeadTurn {
    start: f64,
    hold: f64,
    yaw: f64,
    pitch: f64,
}

impl HeadTurn {
    const RAMP_IN: f64 = 0.25;
    const RAMP_OUT: f64 = 0.35;

    fn offset(&self, t: f64) -> f64 {
        let u = t - self.start;
        if u < 0.0 || u > Self::RAMP_IN + self.hold + Self::RAMP_OUT {
            0.0
        } else if u < Self::RAMP_IN {
            min_jerk(u / Self::RAMP_IN)
        } else if u < Self::RAMP_IN + self.hold {
            1.0
        } else {
            1.0 - min_jerk((u - Self::RAMP_IN - self.hold) / Self::RAMP_OUT)
        }
    }
}

/// The wearer: where they stand and how they walk. The body carries the hands, so a walking
/// wearer's task moves with them ([`Wearer::carry`]); the head rides on the body
/// ([`camera_motion`]).
pub struct Wearer {
    /// The eye at t = 0, world metres.
    head0: Vec3,
    /// Walking velocity, m/s (horizontal).
    walk: Vec3,
}

impl Wearer {
    /// A point near the table's edge, the eye at a height in `eye_height` (m), and a walk of up
    /// to `walk_speed` m/s in a random heading.
    pub fn draw(rng: &mut Rng, walk_speed: f64, eye_height: [f64; 2]) -> Self {
        let head0 = Vec3::new(
            rng.range(-0.12, 0.0),
            rng.range(-0.05, 0.05),
            rng.range(eye_height[0], eye_height[1]),
        );
        let heading = rng.range(0.0, std::f64::consts::TAU);
        let walk = Vec3::new(heading.cos(), heading.sin(), 0.0) * rng.range(0.0, walk_speed);
        Self { head0, walk }
    }

    /// How far the body has walked at time t (s).
    pub fn walked(&self, t: f64) -> Vec3 {
        self.walk * t
    }

    /// Move a task scripted in the body's frame at t = 0 along with the walking body.
    pub fn carry(&self, hands: &mut [[HandState; 2]], fps: f64) {
        for (f, pair) in hands.iter_mut().enumerate() {
            let d = self.walked(f as f64 / fps);
            for s in pair {
                s.shift_wrist(&d);
            }
        }
    }
}

/// Ground-truth head-mounted camera poses of `wearer`, whose hands are `hands` (already
/// carried): walking, gait bob, gaze that follows the hands with a lag, and `head_turn_rate`
/// expected fast head turns.
pub fn camera_motion(
    rng: &mut Rng,
    wearer: &Wearer,
    hands: &[[HandState; 2]],
    fps: f64,
    head_turn_rate: f64,
) -> Vec<CameraPose> {
    let duration = hands.len() as f64 / fps;
    let bob = Wobble::new(rng, 0.01, 2.0);
    let micro: [Wobble; 3] = std::array::from_fn(|_| Wobble::new(rng, 0.004, 3.0));
    let turns: Vec<HeadTurn> = (0..rng.poisson(head_turn_rate))
        .map(|_| HeadTurn {
            start: rng.range(0.0, duration - 0.5),
            hold: rng.range(0.5, 2.0),
            yaw: rng.range(0.9, 1.5) * if rng.chance(0.5) { 1.0 } else { -1.0 },
            pitch: rng.range(0.1, 0.35),
        })
        .collect();
    let mut gaze = (hands[0][0].wrist() + hands[0][1].wrist()) / 2.0;
    hands
        .iter()
        .enumerate()
        .map(|(f, pair)| {
            let t = f as f64 / fps;
            // Gaze follows the midpoint of the hands with a ~0.5 s lag.
            let mid = (pair[0].wrist() + pair[1].wrist()) / 2.0;
            gaze += (mid - gaze) * (1.0 / (0.5 * fps)).min(1.0);
            let eye = wearer.head0 + wearer.walked(t) + Vec3::new(0.0, 0.0, bob.at(t));
            let base = look_at(&eye, &gaze);
            let (yaw, pitch) = turns.iter().fold((0.0, 0.0), |(y, p), turn| {
                let o = turn.offset(t);
                (y + o * turn.yaw, p + o * turn.pitch)
            });
            let turn = Rotation3::from_axis_angle(&Vec3::z_axis(), yaw).into_inner();
            // Pitch about the camera's own x axis; positive tilts the optical axis up (−y).
            let tilt = Rotation3::from_axis_angle(&Vec3::x_axis(), pitch).into_inner();
            let jitter = Rotation3::new(Vec3::from_fn(|i, _| micro[i].at(t))).into_inner();
            CameraPose {
                rotation: jitter * turn * base * tilt,
                centre: eye,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::skeleton::{NUM_KEYPOINTS, OpenSkeleton};
    use stablehand_geometry::{HandModel, HandPose};

    #[test]
    fn min_jerk_endpoints() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn flexion_bends_fingers_towards_the_palm() {
        // Closing the hand brings every fingertip closer to the wrist, for both hands.
        for side in Side::BOTH {
            let open = theta_from_hinges(side, &grip_angles(Grip::Power, 0.0, &[0.0; 20]));
            let shut = theta_from_hinges(side, &grip_angles(Grip::Power, 1.0, &[0.0; 20]));
            let fk = |theta| {
                OpenSkeleton
                    .forward(
                        side,
                        &[],
                        &HandPose {
                            theta,
                            ..HandPose::rest()
                        },
                    )
                    .keypoints
            };
            let (a, b) = (fk(open), fk(shut));
            for tip in 17..NUM_KEYPOINTS {
                assert!(b[tip].norm() < a[tip].norm() - 0.02, "{side:?} tip {tip}");
            }
        }
    }

    #[test]
    fn motion_is_smooth_and_above_the_table() {
        let (mut rng, mut wander) = (Rng::new(11), Rng::new(12));
        let m = hand_motion(
            &mut rng,
            &mut wander,
            FingerWander {
                hinge: 0.1,
                digit: 0.1,
            },
            300,
            30.0,
        );
        for h in 0..2 {
            for w in m.windows(2) {
                let v = (w[1][h].wrist() - w[0][h].wrist()).norm() * 30.0;
                assert!(v < 2.0, "wrist speed {v} m/s");
            }
            assert!(m.iter().all(|s| s[h].wrist().z > TABLE_Z));
        }
    }

    #[test]
    fn look_at_points_the_optical_axis() {
        let r = look_at(&Vec3::new(0.0, 0.0, 1.5), &Vec3::new(0.5, 0.0, 0.8));
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        assert!(r.column(1).z < 0.0, "image y must point down in the world");
    }
}
