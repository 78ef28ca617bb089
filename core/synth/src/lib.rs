//! A deterministic synthetic egocentric corpus for tests, the demo and CPU training.
//!
//! **This is a synthetic test corpus, not a benchmark.** Numbers measured on it say whether the
//! system works, not how it compares on HOT3D or ARCTIC.
//!
//! Each clip is a pure function of (corpus seed, clip index, config): a scripted bimanual
//! tabletop task (reach, grasp, move, release, handover) in a z-up world, carried by a walking
//! wearer and seen by their head-turning egocentric camera, observed by a simulated per-frame
//! estimator ([`observe`]) and a drifting camera tracker. Ground truth rides along.

pub mod config;
pub mod motion;
pub mod motion_stats;
pub mod observe;
pub mod stats;

pub use config::{Difficulty, SynthConfig};
pub use stats::CorpusStats;

use observe::{Events, INTRINSICS, Observations};
use stablehand_geometry::camera::{CameraPose, Intrinsics};
use stablehand_geometry::state::HandState;
use stablehand_rng::{Rng, splitmix64};

/// Salt of the fingers' own wander stream (`Difficulty::finger_wander`), apart from the clip's.
const WANDER_STREAM: u64 = 0x57A1_DE12_F1A6_E125;

/// One synthetic clip. Per-frame arrays have one entry per frame; `[_; 2]` is (left, right).
#[derive(Clone, Debug)]
pub struct Clip {
    pub id: String,
    pub fps: f64,
    /// Ground-truth world states (wrist position, 6D columns, θ45), metres.
    pub gt: Vec<[HandState; 2]>,
    /// GT validity (the metric mask). The generator knows the truth everywhere, so all true.
    pub gt_valid: Vec<[bool; 2]>,
    pub cam_gt: Vec<CameraPose>,
    pub intrinsics: Intrinsics,
    pub observations: Observations,
}

impl Clip {
    pub fn frames(&self) -> usize {
        self.gt.len()
    }

    pub fn events(&self) -> &[[Events; 2]] {
        &self.observations.events
    }
}

/// Clip ids are `synth-<seed>-<index>` so corpora with different seeds never collide.
pub fn clip_id(seed: u64, index: usize) -> String {
    format!("synth-{seed}-{index:05}")
}

/// Generate clip `index` of the corpus described by `cfg`.
pub fn generate_clip(cfg: &SynthConfig, index: usize) -> Clip {
    let mut rng = Rng::derive(cfg.seed, index as u64);
    let mut wander_rng = Rng::derive(splitmix64(cfg.seed ^ WANDER_STREAM), index as u64);
    let d = &cfg.difficulty;
    let mut gt = motion::hand_motion(
        &mut rng,
        &mut wander_rng,
        motion::FingerWander {
            hinge: d.finger_wander,
            digit: d.digit_wander,
        },
        cfg.frames,
        cfg.fps,
    );
    let wearer = motion::Wearer::draw(&mut rng, d.walk_speed, d.eye_height);
    wearer.carry(&mut gt, cfg.fps);
    let cam_gt = motion::camera_motion(&mut rng, &wearer, &gt, cfg.fps, d.head_turn_rate);
    let observations = observe::observe(&mut rng, &gt, &cam_gt, cfg.fps, d);
    Clip {
        id: clip_id(cfg.seed, index),
        fps: cfg.fps,
        gt_valid: vec![[true; 2]; gt.len()],
        gt,
        cam_gt,
        intrinsics: INTRINSICS,
        observations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_are_deterministic_and_distinct() {
        let cfg = SynthConfig {
            seed: 5,
            frames: 60,
            ..SynthConfig::default()
        };
        let (a, b, c) = (
            generate_clip(&cfg, 0),
            generate_clip(&cfg, 0),
            generate_clip(&cfg, 1),
        );
        assert_eq!(a.gt, b.gt);
        assert_eq!(a.observations.obs_cam, b.observations.obs_cam);
        assert_ne!(a.gt, c.gt);
        assert_eq!(a.id, "synth-5-00000");
    }

    /// The body carries the hands: however far the wearer walks, both wrists stay within an
    /// arm's reach of the eye (horizontally).
    #[test]
    fn a_walking_wearer_keeps_its_hands_within_reach() {
        let cfg = SynthConfig {
            seed: 3,
            difficulty: config::Difficulty::hard(),
            ..SynthConfig::default()
        };
        let mut walked = 0.0f64;
        for i in 0..12 {
            let c = generate_clip(&cfg, i);
            let eye = |f: usize| c.cam_gt[f].centre;
            walked = walked.max((eye(c.frames() - 1) - eye(0)).xy().norm());
            for (f, pair) in c.gt.iter().enumerate() {
                for s in pair {
                    let reach = (s.wrist() - eye(f)).xy().norm();
                    assert!(
                        reach < 1.0,
                        "clip {i} frame {f}: wrist {reach:.2} m from the eye"
                    );
                }
            }
        }
        assert!(
            walked > 1.0,
            "the hard preset walks (the longest walk was {walked:.2} m)"
        );
    }

    /// The real-like family's wearers sit as well as stand: its eyes start anywhere in
    /// [1.15, 1.65] m, so some clips see the hands from nearer than any standing wearer of
    /// `medium` (eyes in [1.45, 1.65] m) does; `medium`'s clips are drawn as before.
    #[test]
    fn the_real_like_family_sees_the_hands_from_seated_and_standing_heights() {
        let clips = |difficulty| {
            let cfg = SynthConfig {
                seed: 5,
                difficulty,
                ..SynthConfig::default()
            };
            (0..16).map(move |i| generate_clip(&cfg, i))
        };
        // The eye at t = 0 (the gait bob adds at most 3 cm) and the median eye-to-wrist distance.
        let view = |c: Clip| {
            let eye = c.cam_gt[0].centre.z;
            let mut d: Vec<f64> = (c.gt.iter().zip(&c.cam_gt))
                .flat_map(|(pair, cam)| pair.map(|s| (s.wrist() - cam.centre).norm()))
                .collect();
            d.sort_by(f64::total_cmp);
            (eye, d[d.len() / 2])
        };
        let medium: Vec<_> = clips(config::Difficulty::medium()).map(view).collect();
        let real: Vec<_> = clips(config::Difficulty::real()).map(view).collect();
        for (eye, _) in &medium {
            assert!((1.42..=1.68).contains(eye), "a medium eye at {eye:.2} m");
        }
        let seated = real.iter().filter(|(eye, _)| *eye < 1.42).count();
        assert!(
            seated >= 4,
            "{seated} of 16 real-like clips have an eye below 1.42 m"
        );
        let nearest = |v: &[(f64, f64)]| v.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
        assert!(
            nearest(&real) + 0.1 < nearest(&medium),
            "the nearest median hand distance: real-like {:.2} m, medium {:.2} m",
            nearest(&real),
            nearest(&medium)
        );
    }

    /// The fingers' own wander changes the fingers and nothing else: wrists, camera and the
    /// estimator's events are the same clip's. Each hinge's wander makes the finger joints move
    /// faster (the scripted grips alone give about 0.12 rad/s; real takes 0.27); each digit's
    /// own closure spreads the articulation over more synergies (real takes hold 0.70 of its
    /// variance in two components, the grips alone about 0.9).
    #[test]
    fn finger_and_digit_wander_move_the_fingers_of_the_same_clip() {
        let clips = |finger_wander, digit_wander| {
            let cfg = SynthConfig {
                seed: 9,
                difficulty: config::Difficulty {
                    finger_wander,
                    digit_wander,
                    ..config::Difficulty::medium()
                },
                ..SynthConfig::default()
            };
            (0..6).map(|i| generate_clip(&cfg, i)).collect::<Vec<_>>()
        };
        let (still, hinges, digits) = (clips(0.0, 0.0), clips(0.1, 0.0), clips(0.0, 0.35));
        let stats = |c: &[Clip]| {
            let tracks: Vec<_> = c
                .iter()
                .map(|c| (c.gt.clone(), c.gt_valid.clone()))
                .collect();
            motion_stats::MotionStats::compute(&tracks, 30.0)
        };
        for lively in [&hinges, &digits] {
            for (a, b) in still.iter().zip(lively) {
                assert_eq!(a.cam_gt, b.cam_gt);
                assert_eq!(a.events(), b.events());
                for (x, y) in a.gt.iter().zip(&b.gt) {
                    for h in 0..2 {
                        assert_eq!(x[h].wrist(), y[h].wrist());
                    }
                }
                assert_ne!(a.gt, b.gt);
            }
        }
        let (s, h, d) = (stats(&still), stats(&hinges), stats(&digits));
        let (s_speed, h_speed) = (s.finger_speed_rad_s[0], h.finger_speed_rad_s[0]);
        assert!(
            h_speed > 1.8 * s_speed && h_speed > 0.2,
            "finger speed p50: {s_speed:.3} → {h_speed:.3} rad/s"
        );
        assert!(
            d.synergy_pc2 < s.synergy_pc2 - 0.05,
            "variance in PC1–2: {:.3} → {:.3}",
            s.synergy_pc2,
            d.synergy_pc2
        );
    }

    /// The per-run kind of estimator scores its own error: over its clips, the hand-frames
    /// whose camera-frame wrist error is above the median have the lower mean confidence.
    #[test]
    fn the_per_run_estimator_is_less_confident_where_it_errs_more() {
        let cfg = SynthConfig {
            seed: 21,
            difficulty: config::Difficulty {
                per_run_share: 1.0,
                ..config::Difficulty::family()
            },
            ..SynthConfig::default()
        };
        let mut seen = Vec::new();
        for i in 0..4 {
            let c = generate_clip(&cfg, i);
            let o = &c.observations;
            for t in 0..c.frames() {
                for h in 0..2 {
                    if o.detected[t][h] && !o.flipped[t] {
                        let truth = c.cam_gt[t].hand_to_camera(&c.gt[t][h]).unwrap();
                        let error = (o.obs_cam[t][h].wrist() - truth.wrist()).norm();
                        seen.push((error, o.confidence[t][h]));
                    }
                }
            }
        }
        assert!(seen.len() > 500, "{} hand-frames", seen.len());
        seen.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mean = |v: &[(f64, f64)]| v.iter().map(|p| p.1).sum::<f64>() / v.len() as f64;
        let (low, high) = seen.split_at(seen.len() / 2);
        assert!(
            mean(high) < mean(low) - 0.05,
            "confidence {:.3} above the median error, {:.3} below",
            mean(high),
            mean(low)
        );
        assert!(high.last().unwrap().0 > 0.01, "errors are there");
    }

    /// The real-like family under-articulates fingers, which the medium preset does not.
    #[test]
    fn the_real_like_family_under_articulates_fingers() {
        let (medium, real) = (
            SynthConfig {
                seed: 12,
                ..SynthConfig::default()
            },
            SynthConfig {
                seed: 12,
                difficulty: config::Difficulty::real(),
                ..SynthConfig::default()
            },
        );
        let ratio = |cfg: &SynthConfig| {
            let (mut obs, mut gt) = (0.0, 0.0);
            for i in 0..6 {
                let c = generate_clip(cfg, i);
                let o = &c.observations;
                for t in 0..c.frames() {
                    for h in 0..2 {
                        if o.detected[t][h] && !o.flipped[t] {
                            let cam = c.cam_gt[t].hand_to_camera(&c.gt[t][h]).unwrap();
                            // The least-squares slope of observed on true angles: the
                            // under-articulation factor, which zero-mean noise leaves alone.
                            let (o, g) = (o.obs_cam[t][h].theta(), cam.theta());
                            obs += o.iter().zip(g.iter()).map(|(o, g)| o * g).sum::<f64>();
                            gt += g.iter().map(|g| g * g).sum::<f64>();
                        }
                    }
                }
            }
            obs / gt
        };
        let (rm, rr) = (ratio(&medium), ratio(&real));
        assert!(
            rr < rm - 0.05,
            "finger slope obs/GT: real {rr} vs medium {rm}"
        );
        // That the other presets' random streams are unchanged is checked by
        // `the_evaluation_set_is_the_demo_corpus` (tests/): the committed corpus regenerates.
    }

    #[test]
    fn undetected_frames_are_zero_and_detected_are_finite() {
        let cfg = SynthConfig {
            seed: 9,
            ..SynthConfig::default()
        };
        for i in 0..4 {
            let clip = generate_clip(&cfg, i);
            let o = &clip.observations;
            for t in 0..clip.frames() {
                for h in 0..2 {
                    let s = &o.obs_cam[t][h].0;
                    if o.detected[t][h] {
                        assert!(s.iter().all(|v| v.is_finite()));
                        assert!(o.confidence[t][h] > 0.0);
                    } else {
                        assert!(s.iter().all(|&v| v == 0.0));
                        assert_eq!(o.confidence[t][h], 0.0);
                    }
                }
            }
        }
    }
}
