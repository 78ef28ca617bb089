//! A simulated off-the-shelf estimator and camera tracker: turns ground truth into the
//! observations a WiLoR-like per-frame hand estimator and a SLAM/geometry model would give,
//! with the paper's two failure modes — hands out of view for long spans, and occlusions that
//! degrade one hand's fingers — plus depth-scale error, wrist jitter, finger lock-in, handedness
//! flips and dropouts.

use crate::config::Difficulty;
use nalgebra::{Rotation3, UnitQuaternion};
use stablehand_geometry::Vec3;
use stablehand_geometry::camera::{CameraPose, Intrinsics};
use stablehand_geometry::kinematics::{HandModel, HandPose};
use stablehand_geometry::skeleton::{OpenSkeleton, Side};
use stablehand_geometry::state::HAND_DIM;
use stablehand_geometry::state::{HandState, THETA};
use stablehand_rng::Rng;

/// Aria-like egocentric pinhole camera (wide field of view, ~95° horizontally).
pub const INTRINSICS: Intrinsics = Intrinsics {
    fx: 240.0,
    fy: 240.0,
    cx: 256.0,
    cy: 256.0,
    width: 512.0,
    height: 512.0,
};

/// Per-frame, per-hand flags describing what happened to an observation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Events {
    pub in_view: bool,
    pub occluded: bool,
    pub locked: bool,
    pub dropped: bool,
}

/// What the simulated estimator and tracker produce for a clip.
#[derive(Clone, Debug)]
pub struct Observations {
    /// Camera-frame hand states (state layout; all-zero where undetected).
    pub obs_cam: Vec<[HandState; 2]>,
    pub detected: Vec<[bool; 2]>,
    pub confidence: Vec<[f64; 2]>,
    pub events: Vec<[Events; 2]>,
    /// Frames whose left/right observations were swapped.
    pub flipped: Vec<bool>,
    /// Estimated camera track (anchored to the GT pose at frame 0).
    pub cam_est: Vec<CameraPose>,
}

/// A second kind of estimator in the `family` preset, whose wrist errors live per detection
/// run rather than per clip: each re-detection draws a fresh depth bias and restarts AR(1)
/// errors in depth, across the viewing ray and in orientation, and its confidence follows its
/// own camera-frame position error. Every parameter is drawn per clip.
#[derive(Clone, Copy, Debug)]
struct RunEstimator {
    bias_sd: f64,
    depth: (f64, f64),
    lateral: (f64, f64),
    white: f64,
    rotation: (f64, f64),
    /// Confidence c = floor + (0.95 − floor)·exp(−e/scale)·U(0.6, 1), e in mm.
    floor: f64,
    scale_mm: f64,
}

/// One hand's state of a [`RunEstimator`] within its current detection run.
#[derive(Clone, Copy, Debug, Default)]
struct RunState {
    bias: f64,
    depth: f64,
    lateral: Vec3,
    rotation: Vec3,
}

impl RunEstimator {
    fn draw(rng: &mut Rng) -> Self {
        Self {
            bias_sd: rng.range(0.01, 0.06),
            depth: (rng.range(0.01, 0.05), rng.range(0.85, 0.97)),
            lateral: (rng.range(0.003, 0.012), rng.range(0.7, 0.95)),
            white: rng.range(0.001, 0.004),
            rotation: (rng.range(3f64, 12.0).to_radians(), rng.range(0.75, 0.95)),
            floor: rng.range(0.2, 0.5),
            scale_mm: rng.range(20.0, 80.0),
        }
    }

    /// The state at a run's first frame: a fresh bias, each AR(1) at its stationary law.
    fn start(&self, rng: &mut Rng) -> RunState {
        let v = |rng: &mut Rng, sd: f64| Vec3::from_fn(|_, _| sd * rng.normal());
        RunState {
            bias: self.bias_sd * rng.normal(),
            depth: self.depth.0 * rng.normal(),
            lateral: v(rng, self.lateral.0),
            rotation: v(rng, self.rotation.0),
        }
    }

    /// The next frame's state within the run.
    fn step(&self, rng: &mut Rng, s: &RunState) -> RunState {
        let ar =
            |x: f64, (sd, rho): (f64, f64), z: f64| rho * x + sd * (1.0 - rho * rho).sqrt() * z;
        RunState {
            bias: s.bias,
            depth: ar(s.depth, self.depth, rng.normal()),
            lateral: s.lateral.map(|x| ar(x, self.lateral, rng.normal())),
            rotation: s.rotation.map(|x| ar(x, self.rotation, rng.normal())),
        }
    }

    fn confidence(&self, rng: &mut Rng, error_m: f64) -> f64 {
        self.floor
            + (0.95 - self.floor) * (-1e3 * error_m / self.scale_mm).exp() * rng.range(0.6, 1.0)
    }
}

/// Random spans [start, end) in frames: `rate` expected spans, durations in seconds.
fn spans(rng: &mut Rng, frames: usize, fps: f64, rate: f64, dur: (f64, f64)) -> Vec<bool> {
    let mut mask = vec![false; frames];
    for _ in 0..rng.poisson(rate) {
        let start = rng.range(0.0, frames as f64) as usize;
        let len = (rng.range(dur.0, dur.1) * fps).round().max(1.0) as usize;
        mask[start..(start + len).min(frames)].fill(true);
    }
    mask
}

/// AR(1) process with stationary standard deviation `sd` and lag-1 correlation `rho`.
fn ar1(rng: &mut Rng, frames: usize, sd: f64, rho: f64) -> Vec<f64> {
    let innov = sd * (1.0 - rho * rho).sqrt();
    let mut x = sd * rng.normal();
    (0..frames)
        .map(|_| {
            x = rho * x + innov * rng.normal();
            x
        })
        .collect()
}

fn visible(cam: &CameraPose, hand: &HandState, side: Side) -> (bool, bool) {
    let Ok(pose) = HandPose::from_state(hand) else {
        return (false, false);
    };
    let kp = OpenSkeleton.forward(side, &[], &pose).keypoints;
    let uv: Vec<Option<(f64, f64)>> = kp
        .iter()
        .map(|p| INTRINSICS.project(&cam.world_to_camera(p)))
        .collect();
    let inside = uv
        .iter()
        .filter(|p| p.is_some_and(|p| INTRINSICS.contains(p)))
        .count();
    let wrist_in = uv[0].is_some_and(|p| INTRINSICS.contains(p));
    // ARCTIC's rule (datasets.md §1.1): root inside and ≥ 3 of 21 keypoints inside.
    let near_edge = uv[0].is_some_and(|(u, v)| {
        let m = 40.0;
        u < m || v < m || u > INTRINSICS.width - m || v > INTRINSICS.height - m
    });
    (wrist_in && inside >= 3, near_edge)
}

/// Simulate the estimator on ground truth `gt` seen by the GT camera track `cam`.
pub fn observe(
    rng: &mut Rng,
    gt: &[[HandState; 2]],
    cam: &[CameraPose],
    fps: f64,
    d: &Difficulty,
) -> Observations {
    let n = gt.len();
    let d = &if d.randomise { randomised(rng, d) } else { *d };
    // The family's second kind of estimator (drawn for only when it has a share, so the other
    // presets' streams are unchanged).
    let per_run =
        (d.per_run_share > 0.0 && rng.chance(d.per_run_share)).then(|| RunEstimator::draw(rng));
    let tracks = Side::BOTH.map(|side| observe_hand(rng, gt, cam, fps, d, per_run.as_ref(), side));
    let [l, r] = &tracks;
    let mut obs_cam = pairs(&l.obs, &r.obs);
    let mut detected = pairs(&l.detected, &r.detected);
    let mut confidence = pairs(&l.confidence, &r.confidence);
    let events = pairs(&l.events, &r.events);

    // Handedness flips: the estimator swaps the two labels for a few frames.
    let mut flipped = vec![false; n];
    for _ in 0..rng.poisson(d.flip_rate) {
        let start = rng.range(0.0, n as f64) as usize;
        let len = rng.range(3.0, 12.0) as usize;
        for t in start..(start + len).min(n) {
            flipped[t] = true;
            obs_cam[t].swap(0, 1);
            detected[t].swap(0, 1);
            confidence[t].swap(0, 1);
        }
    }
    debug_assert!(
        obs_cam
            .iter()
            .flatten()
            .all(|s| s.0[THETA].iter().all(|v| v.is_finite()))
    );

    Observations {
        obs_cam,
        detected,
        confidence,
        events,
        flipped,
        cam_est: track_camera(rng, cam, 1.0 / fps, d),
    }
}

/// Per frame, the left hand's value and the right's.
fn pairs<T: Copy>(left: &[T], right: &[T]) -> Vec<[T; 2]> {
    left.iter().zip(right).map(|(a, b)| [*a, *b]).collect()
}

/// A family of estimators: every knob of this clip scaled by U(0.5, 1.5).
fn randomised(rng: &mut Rng, d: &Difficulty) -> Difficulty {
    let mut k = || rng.range(0.5, 1.5);
    Difficulty {
        depth_scale_sd: d.depth_scale_sd * k(),
        wrist_rot_jitter: d.wrist_rot_jitter * k(),
        finger_noise: d.finger_noise * k(),
        lock_in_rate: d.lock_in_rate * k(),
        flip_rate: d.flip_rate * k(),
        dropout_rate: d.dropout_rate * k(),
        occlusion_rate: d.occlusion_rate * k(),
        camera_drift: d.camera_drift * k(),
        camera_rot_drift: d.camera_rot_drift * k(),
        run_depth_sd: d.run_depth_sd * k(),
        confidence_noise: (d.confidence_noise * k()).min(1.0),
        ..*d
    }
}

/// One hand's observations over a clip, before the handedness flips.
struct HandTrack {
    obs: Vec<HandState>,
    detected: Vec<bool>,
    confidence: Vec<f64>,
    events: Vec<Events>,
}

/// Hand over hand: when both wrists project close together, the far hand's fingers are hidden
/// behind the near one.
fn behind_the_other(cam: &CameraPose, hands: &[HandState; 2], h: usize) -> bool {
    let (pc, po) = (
        cam.world_to_camera(&hands[h].wrist()),
        cam.world_to_camera(&hands[1 - h].wrist()),
    );
    match (INTRINSICS.project(&pc), INTRINSICS.project(&po)) {
        (Some(a), Some(b)) => {
            ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt() < 45.0 && pc.z > po.z
        }
        _ => false,
    }
}

/// The estimator on one hand: misses, occlusions and lock-ins as events, then per detected
/// frame the wrist error of its kind (per clip and run, or per run only), the fingers' errors
/// and its confidence.
fn observe_hand(
    rng: &mut Rng,
    gt: &[[HandState; 2]],
    cam: &[CameraPose],
    fps: f64,
    d: &Difficulty,
    per_run: Option<&RunEstimator>,
    side: Side,
) -> HandTrack {
    let (n, h) = (gt.len(), side.index());
    let mut track = HandTrack {
        obs: vec![HandState([0.0; HAND_DIM]); n],
        detected: vec![false; n],
        confidence: vec![0.0; n],
        events: vec![Events::default(); n],
    };
    let occl = spans(rng, n, fps, d.occlusion_rate, (0.3, 1.5));
    let occl_drops = rng.chance(0.3);
    let lock = spans(rng, n, fps, d.lock_in_rate, (0.5, 2.0));
    let drop = spans(rng, n, fps, d.dropout_rate, (0.07, 0.6));
    let depth_bias = d.depth_scale_sd * rng.normal();
    let depth = ar1(rng, n, d.depth_scale_sd * 0.5, 0.97);
    let jit: [Vec<f64>; 3] = std::array::from_fn(|_| ar1(rng, n, d.wrist_rot_jitter, 0.9));
    let finger_bias: Vec<f64> = (0..45)
        .map(|_| 0.5 * d.finger_noise * rng.normal())
        .collect();
    let mut locked_theta: Option<[f64; 45]> = None;
    // Per detection run (drawn only when the knobs are on, so the other presets' streams
    // are unchanged): a depth re-lock bias and a finger under-articulation factor.
    let (mut run_bias, mut finger_scale, mut in_run) = (0.0, 1.0, false);
    let mut run = RunState::default();
    for t in 0..n {
        let (in_view, near_edge) = visible(&cam[t], &gt[t][h], side);
        let occluded = in_view && (occl[t] || behind_the_other(&cam[t], &gt[t], h));
        let dropped = drop[t] || (occl[t] && occl_drops);
        track.events[t] = Events {
            in_view,
            occluded,
            locked: lock[t],
            dropped,
        };
        if !lock[t] {
            locked_theta = None;
        }
        if !in_view || dropped {
            in_run = false;
            continue;
        }
        track.detected[t] = true;
        if let Some(e) = per_run {
            run = if in_run {
                e.step(rng, &run)
            } else {
                e.start(rng)
            };
        }
        if !in_run {
            in_run = true;
            if d.run_depth_sd > 0.0 {
                run_bias = d.run_depth_sd * rng.normal();
            }
            if d.finger_scale_min < 1.0 {
                finger_scale = rng.range(d.finger_scale_min, 1.0);
            }
        }
        let Ok(truth) = cam[t].hand_to_camera(&gt[t][h]) else {
            continue;
        };
        let Ok(true_rot) = truth.rotation() else {
            continue;
        };
        let boost = if occluded { 3.0 } else { 1.0 };
        // Depth-scale error scales the whole camera-frame position along its viewing ray.
        let (wrist, xi) = match per_run {
            None => {
                let scale = (1.0 + depth_bias + run_bias + depth[t]).clamp(0.6, 1.5);
                let wrist = truth.wrist() * scale + Vec3::from_fn(|_, _| 0.002 * rng.normal());
                let xi = Vec3::new(jit[0][t], jit[1][t], jit[2][t]) * boost
                    + Vec3::from_fn(|_, _| 0.3 * d.wrist_rot_jitter * rng.normal());
                (wrist, xi)
            }
            Some(e) => {
                let ray = truth.wrist().normalize();
                let across = run.lateral - ray * run.lateral.dot(&ray);
                let scale = (1.0 + run.bias + run.depth).clamp(0.6, 1.5);
                let white = Vec3::from_fn(|_, _| e.white * rng.normal());
                (truth.wrist() * scale + across + white, run.rotation)
            }
        };
        let rotation = Rotation3::new(xi).into_inner() * true_rot;
        let mut theta = truth.theta();
        for (i, th) in theta.iter_mut().enumerate() {
            *th = *th * finger_scale + finger_bias[i] + boost * d.finger_noise * rng.normal();
        }
        if lock[t] {
            theta = *locked_theta.get_or_insert(theta);
        }
        track.obs[t] = HandState::new(&wrist, &rotation, &theta);
        let c = 0.92 - if occluded { 0.35 } else { 0.0 } - if near_edge { 0.15 } else { 0.0 }
            + 0.04 * rng.normal();
        let c = match per_run {
            Some(e) => e.confidence(rng, (wrist - truth.wrist()).norm()),
            None if d.confidence_noise > 0.0 => c - d.confidence_noise * rng.range(0.0, 1.0),
            None => c,
        };
        track.confidence[t] = c.clamp(0.05, 1.0);
    }
    track
}

/// A drifting camera tracker: random-walk translation and rotation drift from an exact frame 0,
/// with extra rotation error during fast head motion.
fn track_camera(rng: &mut Rng, cam: &[CameraPose], dt: f64, d: &Difficulty) -> Vec<CameraPose> {
    let mut drift_t = Vec3::zeros();
    let mut drift_r = UnitQuaternion::identity();
    let bias = Vec3::from_fn(|_, _| 0.3 * d.camera_drift * rng.normal());
    let mut out = Vec::with_capacity(cam.len());
    for (t, c) in cam.iter().enumerate() {
        if t > 0 {
            let ang_speed =
                stablehand_geometry::geodesic_angle(&cam[t - 1].rotation, &c.rotation) / dt;
            drift_t += bias * dt + Vec3::from_fn(|_, _| d.camera_drift * dt.sqrt() * rng.normal());
            let sd = d.camera_rot_drift * dt.sqrt() * (1.0 + 0.5 * ang_speed);
            drift_r =
                UnitQuaternion::from_scaled_axis(Vec3::from_fn(|_, _| sd * rng.normal())) * drift_r;
        }
        out.push(CameraPose {
            rotation: drift_r.to_rotation_matrix().into_inner() * c.rotation,
            centre: c.centre + drift_t,
        });
    }
    out
}
