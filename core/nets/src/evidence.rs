//! What the quality network reads: each hand's observation and the evidence of its error, in
//! quantities that are the same in any world frame. The observation is taken in the camera
//! frame (wrist position and rotation relative to the camera, θ), and beside it per frame
//! [`EVIDENCE_DIM`] cues: the estimator's confidence where it gives one, inconsistency against
//! the neighbouring frames and the clip (jumps, depth and articulation against their medians),
//! the camera's turning, the time since the camera track's anchor, the nearness of a gap, and
//! where the hand sits in the view. Every cue is a camera-frame coordinate, a distance, an angle
//! or a time, so a rigid change of the world (any rotation, any offset) leaves them unchanged
//! (the paper feeds the world-frame ȳ and g, which tie the network to the frame it was trained
//! in).

use crate::clip::WorldClip;
use candle_core::{Device, Result, Tensor};
use stablehand_geometry::rotation::geodesic_angle;
use stablehand_geometry::state::{HAND_DIM, HandState, STATE_DIM};

/// Cues per hand and frame (see [`hand_evidence`]).
pub const EVIDENCE_DIM: usize = 16;

/// Frames to the nearest gap at which the "near a gap" cue saturates.
const GAP_REACH: f64 = 30.0;

/// Frames from the camera track's anchor that make the "drift" cue 1 (5 s at 30 fps).
const ANCHOR_REACH: f64 = 150.0;

/// Half-width, in frames, of the running median the local depth cue is taken against.
const LOCAL: usize = 15;

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn norm(v: impl Iterator<Item = f64>) -> f64 {
    v.map(|x| x * x).sum::<f64>().sqrt()
}

/// One hand of a clip: the camera-frame observation per frame (zeros where undetected) and the
/// cues (the unbounded ones squashed, [`SCALES`]), per frame:
/// 0 confidence (0 without one), 1 whether the clip has confidences, 2–3 the wrist's jump from
/// the previous and to the next detected frame relative to the head (m per frame), 4 depth minus
/// the clip's median depth (m), 5 ‖θ − median θ‖ and 6 ‖θ − θ of the previous detected frame‖
/// (rad), 7 frames since this detection run began (÷ 30, at most 1: an estimator that has just
/// found a hand again settles at a new depth), 8 the camera's rotation since the last frame
/// (rad), 9 frames to the nearest frame without the hand (÷ 30, at most 1), 10 the wrist's
/// distance from the camera (m), 11 its angle off the optical axis (tan), 12 √(frames since
/// the camera track's anchor ÷ 150) (a drifting track's error grows as a random walk's, with
/// √t: [`WorldClip::first_frame`]),
/// 13 ‖θ‖ (rad: an under-articulating estimator errs in proportion to it), 14 depth minus its
/// median over ±15 frames (m), 15 confidence minus the clip's median confidence (0 without).
pub fn hand_evidence(
    clip: &WorldClip,
    h: usize,
) -> (Vec<[f64; HAND_DIM]>, Vec<[f64; EVIDENCE_DIM]>) {
    let t = clip.frames();
    let det: Vec<bool> = clip.detected.iter().map(|d| d[h]).collect();
    let cam: Vec<Option<HandState>> = (0..t)
        .map(|f| {
            det[f]
                .then(|| clip.camera[f].hand_to_camera(&clip.obs[f][h]).ok())
                .flatten()
        })
        .collect();
    let theta = |f: usize| clip.obs[f][h].theta();
    let depth_med = median(cam.iter().flatten().map(|s| s.wrist().z).collect());
    let depth_near = |f: usize| {
        let r = f.saturating_sub(LOCAL)..(f + LOCAL + 1).min(t);
        median(cam[r].iter().flatten().map(|s| s.wrist().z).collect())
    };
    let theta_med: Vec<f64> = (0..45)
        .map(|k| median((0..t).filter(|&f| det[f]).map(|f| theta(f)[k]).collect()).unwrap_or(0.0))
        .collect();
    let prev_detected = |f: usize| (0..f).rev().find(|&g| det[g]);
    let next_detected = |f: usize| (f + 1..t).find(|&g| det[g]);
    // Relative to the head (the camera centre), so that a walking wearer's stride is no jump.
    let from_head = |f: usize| clip.obs[f][h].wrist() - clip.camera[f].centre;
    let jump = |a: usize, b: usize| {
        ((from_head(a) - from_head(b)).norm() / (a.abs_diff(b) as f64)).min(1.0)
    };
    let gaps: Vec<usize> = (0..t).filter(|&f| !det[f]).collect();
    let conf = clip.features.confidence.as_ref();
    let conf_med = conf.and_then(|v| {
        median(
            (0..t)
                .filter(|&f| det[f])
                .filter_map(|f| v.get(f))
                .map(|c| f64::from(c[h]))
                .collect(),
        )
    });
    let mut obs = vec![[0.0; HAND_DIM]; t];
    let mut cues = vec![[0.0; EVIDENCE_DIM]; t];
    for f in 0..t {
        let c = &mut cues[f];
        c[1] = f64::from(u8::from(conf.is_some()));
        c[12] = ((clip.first_frame + f) as f64 / ANCHOR_REACH).sqrt();
        if f > 0 {
            let (a, b) = (&clip.camera[f - 1], &clip.camera[f]);
            c[8] = geodesic_angle(&a.rotation, &b.rotation);
        }
        let Some(s) = cam[f] else { continue };
        let run_start = (0..f).rev().find(|&g| !det[g]).map_or(0, |g| g + 1);
        c[7] = ((f - run_start) as f64 / GAP_REACH).min(1.0);
        obs[f] = s.0;
        c[0] = conf.and_then(|v| v.get(f)).map_or(0.0, |v| f64::from(v[h]));
        c[2] = prev_detected(f).map_or(0.0, |g| jump(f, g));
        c[3] = next_detected(f).map_or(0.0, |g| jump(f, g));
        let p = s.wrist();
        c[4] = depth_med.map_or(0.0, |m| p.z - m);
        let th = theta(f);
        c[5] = norm(th.iter().zip(&theta_med).map(|(a, b)| a - b));
        c[6] = prev_detected(f).map_or(0.0, |g| norm(th.iter().zip(theta(g)).map(|(a, b)| a - b)));
        let to_gap = gaps.iter().map(|&g| g.abs_diff(f)).min();
        c[9] = to_gap.map_or(1.0, |d| (d as f64 / GAP_REACH).min(1.0));
        c[10] = p.norm();
        c[11] = if p.z > 1e-3 {
            (p.x * p.x + p.y * p.y).sqrt() / p.z
        } else {
            0.0
        };
        c[13] = norm(th.iter().copied());
        c[14] = depth_near(f).map_or(0.0, |m| p.z - m);
        c[15] = conf_med.map_or(0.0, |m| c[0] - m);
    }
    // Every unbounded cue squashed by tanh at a scale typical of it, so an estimator or a
    // camera unlike the training family's (a jittery SLAM track, a real estimator's jumps)
    // saturates a cue instead of driving the network far outside what it was trained on.
    for c in &mut cues {
        for (k, scale) in SCALES {
            c[k] = (c[k] / scale).tanh();
        }
    }
    (obs, cues)
}

/// The cues squashed by [`hand_evidence`], with their scales: jumps (m per frame), depth
/// offsets (m), articulation (rad), camera turn (rad), angle off axis (tan), time since the
/// anchor (√ of 150 frames).
const SCALES: [(usize, f64); 10] = [
    (2, 0.05),
    (3, 0.05),
    (4, 0.1),
    (5, 0.5),
    (6, 0.5),
    (8, 0.05),
    (11, 1.0),
    (12, 2.0),
    (13, 3.0),
    (14, 0.05),
];

/// The quality network's inputs for a batch of equal-length clips: camera-frame observations
/// [B,T,108], δ [B,T,2], cues [B,T,2·EVIDENCE_DIM] (left hand's, then the right's).
pub fn evidence_inputs(clips: &[&WorldClip], device: &Device) -> Result<(Tensor, Tensor, Tensor)> {
    let (b, t) = (clips.len(), clips[0].frames());
    let (mut obs, mut det, mut cues) = (
        Vec::with_capacity(b * t * STATE_DIM),
        Vec::with_capacity(b * t * 2),
        Vec::with_capacity(b * t * 2 * EVIDENCE_DIM),
    );
    for c in clips {
        let (l, r) = (hand_evidence(c, 0), hand_evidence(c, 1));
        for f in 0..t {
            obs.extend(l.0[f].iter().chain(&r.0[f]).map(|&x| x as f32));
            det.extend(c.detected[f].map(|x| f32::from(u8::from(x))));
            cues.extend(l.1[f].iter().chain(&r.1[f]).map(|&x| x as f32));
        }
    }
    Ok((
        Tensor::from_vec(obs, (b, t, STATE_DIM), device)?,
        Tensor::from_vec(det, (b, t, 2), device)?,
        Tensor::from_vec(cues, (b, t, 2 * EVIDENCE_DIM), device)?,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::Vec3;
    use stablehand_geometry::camera::CameraPose;
    use stablehand_geometry::rotation::axis_angle_to_matrix;

    /// `clip` after the rigid change of the world x ↦ R x + t (observations and cameras alike).
    fn moved(clip: &WorldClip, r: &stablehand_geometry::Mat3, t: &Vec3) -> WorldClip {
        let mut out = clip.clone();
        let world = CameraPose::IDENTITY.moved(r, t);
        for f in 0..clip.frames() {
            out.camera[f] = clip.camera[f].moved(r, t);
            for h in (0..2).filter(|&h| clip.detected[f][h]) {
                out.obs[f][h] = world.hand_to_world(&clip.obs[f][h]).unwrap();
            }
        }
        out
    }

    /// The quality network's q̂ inputs are the evidence: a y-up ↔ z-up change with a heading
    /// and metres of offset leaves its predictions unchanged (to 1e-4 mm), whatever its weights.
    #[test]
    fn predicted_errors_are_the_same_in_any_world() {
        let clip = wandering_clip();
        let vm = candle_nn::VarMap::new();
        let dev = Device::Cpu;
        let cfg = crate::QualityNetConfig {
            inputs: crate::quality_net::QnInputs::Evidence,
            ..crate::QualityNetConfig::small()
        };
        let qn =
            crate::QualityNet::new(&cfg, crate::seeded::seeded_var_builder(&vm, 3, &dev)).unwrap();
        // z-up → y-up (x ↦ (x, z, −y)), then a heading of 1.3 rad about the new up, then offsets.
        let up = axis_angle_to_matrix(&Vec3::new(-std::f64::consts::FRAC_PI_2, 0.0, 0.0));
        let heading = axis_angle_to_matrix(&Vec3::new(0.0, 1.3, 0.0));
        let other = moved(&clip, &(heading * up), &Vec3::new(-8.0, 2.5, 10.0));
        let a = crate::batch::predicted_errors(&qn, &[&clip], &dev).unwrap();
        let b = crate::batch::predicted_errors(&qn, &[&other], &dev).unwrap();
        let worst = a[0]
            .iter()
            .zip(&b[0])
            .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs()))
            .fold(0.0, f64::max);
        assert!(worst < 1e-4, "q̂ moved with the world by {worst} mm");
        assert!(a[0].iter().any(|e| e.iter().any(|&v| v > 0.0)));
    }

    /// The shared test clip with a moving, turning camera, wandering wrists and changing
    /// fingers, and a confidence per frame (so that every cue is non-zero somewhere).
    fn wandering_clip() -> WorldClip {
        let mut clip = crate::clip::tests::clip();
        for f in 0..clip.frames() {
            let k = f as f64;
            clip.camera[f] = CameraPose {
                rotation: axis_angle_to_matrix(&Vec3::new(0.1, 0.2 + 0.05 * k, 0.3)),
                centre: Vec3::new(0.02 * k, 0.0, 1.5 - 0.01 * k * k),
            };
            clip.obs[f][0].0[0] += 0.03 * (k * 1.3).sin();
            clip.obs[f][1].0[9 + (f % 45)] += 0.2;
        }
        clip.features.confidence = Some(
            (0..clip.frames())
                .map(|f| [0.5 + 0.05 * f as f32, 0.9])
                .collect(),
        );
        clip
    }

    /// Time since the camera track's anchor, the age of the detection run and the jump against
    /// the head, in closed form: a window keeps its place in the source clip (the anchor cue),
    /// a detection run's age restarts after a miss, a wearer who walks 3 cm a frame carrying a
    /// hand makes no jump, and a hand moving 1 cm a frame against the head makes that jump.
    #[test]
    fn the_anchor_the_run_and_the_jump_against_the_head_in_closed_form() {
        let mut clip = crate::clip::tests::clip();
        for f in 0..clip.frames() {
            let stride = Vec3::new(0.03 * f as f64, 0.0, 0.0);
            clip.camera[f].centre += stride;
            for h in 0..2 {
                let w = clip.obs[f][h].wrist() + stride;
                clip.obs[f][h].0[stablehand_geometry::state::P].copy_from_slice(w.as_slice());
            }
        }
        let squash = |x: f64, k: usize| (x / SCALES.iter().find(|s| s.0 == k).unwrap().1).tanh();
        let (_, right) = hand_evidence(&clip, 1);
        for f in [1, 4, 5] {
            assert!(right[f][2].abs() < 1e-9, "the stride made a jump at {f}");
        }
        let age: Vec<f64> = right.iter().map(|c| c[7] * GAP_REACH).collect();
        for (f, want) in [(0, 0.0), (1, 1.0), (3, 0.0), (4, 1.0), (5, 2.0)] {
            assert!((age[f] - want).abs() < 1e-9, "run age {} at {f}", age[f]);
        }
        let (_, left) = hand_evidence(&clip, 0);
        assert!((left[1][2] - squash(0.01, 2)).abs() < 1e-9);
        let window = clip.window(2, 3);
        assert_eq!(window.first_frame, 2);
        let (_, w) = hand_evidence(&window, 0);
        assert_eq!(w.len(), 3);
        for (f, cue) in w.iter().enumerate() {
            let want = squash(((2 + f) as f64 / ANCHOR_REACH).sqrt(), 12);
            assert!((cue[12] - want).abs() < 1e-12, "anchor cue at {f}");
        }
    }

    /// A flat confidence reads as a level with nothing relative to it; a varying one as its
    /// offset from the clip's median.
    #[test]
    fn the_confidence_is_read_against_the_clips_median() {
        let clip = wandering_clip();
        let flat = clip.flat_confidence(0.9);
        let (_, cues) = hand_evidence(&flat, 0);
        assert!(
            cues.iter()
                .all(|c| (c[0] - 0.9).abs() < 1e-6 && c[15].abs() < 1e-6)
        );
        let (_, cues) = hand_evidence(&clip, 0);
        // 0.5 + 0.05 f over frames 0–5: the median is 0.625.
        for (f, c) in cues.iter().enumerate() {
            assert!(
                (c[15] - (0.05 * f as f64 - 0.125)).abs() < 1e-6,
                "frame {f}"
            );
        }
    }

    /// A rigid change of the world (a rotation about any axis, metres of offset) moves the
    /// observations and the camera track alike and leaves every input unchanged.
    #[test]
    fn the_inputs_are_the_same_in_any_world() {
        let clip = wandering_clip();
        let r = axis_angle_to_matrix(&Vec3::new(0.6, -2.0, 0.8));
        let moved = moved(&clip, &r, &Vec3::new(7.0, -3.5, 9.0));
        for h in 0..2 {
            let (a, b) = (hand_evidence(&clip, h), hand_evidence(&moved, h));
            assert!(
                a.1.iter()
                    .any(|c| (c[2] > 0.0 || c[6] > 0.0) && c[7] > 0.0 && c[8] > 0.0)
            );
            for f in 0..clip.frames() {
                for k in 0..HAND_DIM {
                    assert!((a.0[f][k] - b.0[f][k]).abs() < 1e-9, "obs {h} {f} {k}");
                }
                for k in 0..EVIDENCE_DIM {
                    assert!(
                        (a.1[f][k] - b.1[f][k]).abs() < 1e-9,
                        "cue {k} of hand {h} at {f}"
                    );
                }
            }
        }
    }
}
