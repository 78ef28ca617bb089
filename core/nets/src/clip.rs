//! The clip data model both networks see: one clip in the world frame — observations ȳ lifted
//! with the estimated camera, detection flags δ, the camera track g, GT and GT errors, learned
//! features — with windowing, padding, augmentation and the translation base. Pure functions of
//! their inputs; the tensors built from clips are in `batch`.

use stablehand_geometry::HandModel;
use stablehand_geometry::Vec3;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::state::{HAND_DIM, HandState, P, STATE_DIM, join_hands};
use stablehand_geometry::translation_base::{BaseConfig, smooth, translation_base};
use stablehand_geometry::world::lift_to_world;
use stablehand_quality::augment::{HandClip, augment_hand};
use stablehand_quality::{Sigma, hand_errors};
use stablehand_rng::Rng;

/// One clip in the world frame, as the networks see it.
#[derive(Clone, Debug)]
pub struct WorldClip {
    pub id: String,
    /// ȳ: observations lifted to the world with the *estimated* camera; zero where undetected.
    pub obs: Vec<[HandState; 2]>,
    pub detected: Vec<[bool; 2]>,
    /// The estimated camera track (the g the networks see).
    pub camera: Vec<CameraPose>,
    pub gt: Vec<[HandState; 2]>,
    pub gt_valid: Vec<[bool; 2]>,
    pub features: Features,
    /// Frames from the source clip's first frame to this one's (0 for a whole clip; a
    /// [`WorldClip::window`] adds its start). A per-clip camera track is anchored at the
    /// source's first frame, so its drift, and the world-frame error it carries, grow with it.
    pub first_frame: usize,
    /// The true camera track, where the source has one (synthetic and annotated clips): the
    /// estimator's own error is measured with it, apart from the tracker's drift.
    pub true_camera: Option<Vec<CameraPose>>,
}

/// Learned per-frame features from upstream models, when the source has them (the paper's
/// scene token s_t and the estimator's visual feature f^h_t).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Features {
    /// s_t per frame, [T][S].
    pub scene: Option<Vec<Vec<f32>>>,
    /// f per frame and hand (left first), [T][2][V].
    pub visual: Option<Vec<[Vec<f32>; 2]>>,
    /// The estimator's confidence per frame and hand (left first), where it gives one.
    pub confidence: Option<Vec<[f32; 2]>>,
}

impl Features {
    fn window(&self, r: std::ops::Range<usize>) -> Self {
        Self {
            scene: self.scene.as_ref().map(|v| v[r.clone()].to_vec()),
            visual: self.visual.as_ref().map(|v| v[r.clone()].to_vec()),
            confidence: self.confidence.as_ref().map(|v| v[r].to_vec()),
        }
    }

    /// `extra` zero frames at the end (the release's convention for a missing feature).
    fn pad(&mut self, extra: usize) {
        if let Some(v) = &mut self.scene {
            let w = v.first().map_or(0, Vec::len);
            v.extend(std::iter::repeat_n(vec![0.0; w], extra));
        }
        if let Some(v) = &mut self.visual {
            let w = v.first().map_or(0, |f| f[0].len());
            v.extend(std::iter::repeat_n([vec![0.0; w], vec![0.0; w]], extra));
        }
        if let Some(v) = &mut self.confidence {
            v.extend(std::iter::repeat_n([0.0; 2], extra));
        }
    }
}

const ZERO: HandState = HandState([0.0; HAND_DIM]);

impl WorldClip {
    /// Lift camera-frame observations with the estimated camera track (paper Sec. 3, "the
    /// camera pose rigidly transforms each observation into the world frame").
    pub fn from_camera_frame(
        id: &str,
        obs_cam: &[[HandState; 2]],
        detected: &[[bool; 2]],
        camera: &[CameraPose],
        gt: &[[HandState; 2]],
        gt_valid: &[[bool; 2]],
    ) -> Self {
        let hand = |h: usize| {
            let o: Vec<HandState> = obs_cam.iter().map(|p| p[h]).collect();
            let d: Vec<bool> = detected.iter().map(|p| p[h]).collect();
            lift_to_world(&o, &d, camera)
        };
        let (l, r) = (hand(0), hand(1));
        let obs: Vec<[HandState; 2]> = l
            .iter()
            .zip(&r)
            .map(|(a, b)| [a.unwrap_or(ZERO), b.unwrap_or(ZERO)])
            .collect();
        let detected = l
            .iter()
            .zip(&r)
            .map(|(a, b)| [a.is_some(), b.is_some()])
            .collect();
        Self {
            id: id.to_string(),
            obs,
            detected,
            camera: camera.to_vec(),
            gt: gt.to_vec(),
            gt_valid: gt_valid.to_vec(),
            features: Features::default(),
            first_frame: 0,
            true_camera: None,
        }
    }

    /// The clip with the two hands' labels exchanged on the frames `swap` marks (their
    /// observations, detections, visual features and q = [LW, LF, RW, RF] alike): the
    /// estimator's left/right swaps (`handedness::swapped`) undone.
    pub fn relabelled(&self, swap: &[bool], quality: &[[f64; 4]]) -> (Self, Vec<[f64; 4]>) {
        let mut clip = self.clone();
        let mut quality = quality.to_vec();
        for (t, _) in swap.iter().enumerate().filter(|(_, s)| **s) {
            clip.obs[t].swap(0, 1);
            clip.detected[t].swap(0, 1);
            if let Some(v) = clip.features.visual.as_mut().and_then(|v| v.get_mut(t)) {
                v.swap(0, 1);
            }
            if let Some(c) = clip.features.confidence.as_mut().and_then(|c| c.get_mut(t)) {
                c.swap(0, 1);
            }
            if let Some(q) = quality.get_mut(t) {
                *q = [q[2], q[3], q[0], q[1]];
            }
        }
        (clip, quality)
    }

    pub fn frames(&self) -> usize {
        self.obs.len()
    }

    /// Frames [start, start + len) of this clip (clamped to its length).
    pub fn window(&self, start: usize, len: usize) -> Self {
        let end = (start + len).min(self.frames());
        let start = start.min(end);
        Self {
            id: format!("{}[{start}..{end}]", self.id),
            obs: self.obs[start..end].to_vec(),
            detected: self.detected[start..end].to_vec(),
            camera: self.camera[start..end].to_vec(),
            gt: self.gt[start..end].to_vec(),
            gt_valid: self.gt_valid[start..end].to_vec(),
            features: self.features.window(start..end),
            first_frame: self.first_frame + start,
            true_camera: self.true_camera.as_ref().map(|c| c[start..end].to_vec()),
        }
    }

    /// GT errors e = [e^L_W, e^L_F, e^R_W, e^R_F] (mm) of the observations; `None` where the
    /// hand is undetected or unannotated.
    pub fn errors(&self, model: &dyn HandModel) -> Vec<[Option<f64>; 4]> {
        self.errors_of(model, |_, o| Some(*o))
    }

    /// The estimator's own errors: those of [`WorldClip::errors`] with each observation lifted
    /// by the true camera instead of the estimated one, so the tracker's drift is not in them
    /// (what an estimator's confidence can know of). The world-frame errors where the clip has
    /// no true camera track.
    pub fn estimator_errors(&self, model: &dyn HandModel) -> Vec<[Option<f64>; 4]> {
        let Some(truth) = &self.true_camera else {
            return self.errors(model);
        };
        self.errors_of(model, |t, o| {
            let seen = self.camera[t].hand_to_camera(o).ok()?;
            truth[t].hand_to_world(&seen).ok()
        })
    }

    fn errors_of(
        &self,
        model: &dyn HandModel,
        lift: impl Fn(usize, &HandState) -> Option<HandState>,
    ) -> Vec<[Option<f64>; 4]> {
        (0..self.frames())
            .map(|t| {
                let mut e = [None; 4];
                for side in Side::BOTH {
                    let h = side.index();
                    if self.detected[t][h]
                        && self.gt_valid[t][h]
                        && let Some(o) = lift(t, &self.obs[t][h])
                        && let Some([w, f]) = hand_errors(model, side, &[], &o, &self.gt[t][h])
                    {
                        e[2 * h] = Some(w);
                        e[2 * h + 1] = Some(f);
                    }
                }
                e
            })
            .collect()
    }

    /// At least `len` frames: a shorter clip is padded at the end with masked frames (hands
    /// undetected and unannotated, the last camera and GT repeated), so windows of one length
    /// batch together. A clip of `len` frames or more is returned as it is.
    pub fn padded(&self, len: usize) -> Self {
        let mut out = self.clone();
        let (Some(&cam), Some(&gt)) = (self.camera.last(), self.gt.last()) else {
            return out;
        };
        let extra = len.saturating_sub(self.frames());
        out.obs.extend(std::iter::repeat_n([ZERO; 2], extra));
        out.detected.extend(std::iter::repeat_n([false; 2], extra));
        out.camera.extend(std::iter::repeat_n(cam, extra));
        out.gt.extend(std::iter::repeat_n(gt, extra));
        out.gt_valid.extend(std::iter::repeat_n([false; 2], extra));
        out.features.pad(extra);
        if let Some(c) = &mut out.true_camera
            && let Some(&last) = c.last()
        {
            c.extend(std::iter::repeat_n(last, extra));
        }
        out
    }

    /// A copy with the augmentation operator 𝒜 applied independently to each hand.
    pub fn augmented(&self, rng: &mut Rng, sigma: &Sigma, model: &dyn HandModel) -> Self {
        let mut out = self.clone();
        for side in Side::BOTH {
            let h = side.index();
            let mut obs: Vec<HandState> = out.obs.iter().map(|p| p[h]).collect();
            let mut det: Vec<bool> = out.detected.iter().map(|p| p[h]).collect();
            let mut q = vec![[1.0, 1.0]; obs.len()];
            let gt: Vec<HandState> = out.gt.iter().map(|p| p[h]).collect();
            let mut clip = HandClip {
                side,
                obs: &mut obs,
                detected: &mut det,
                quality: &mut q,
                gt: &gt,
                cameras: &out.camera,
            };
            augment_hand(rng, &mut clip, sigma, model);
            for t in 0..obs.len() {
                out.obs[t][h] = obs[t];
                out.detected[t][h] = det[t];
            }
        }
        out
    }

    /// The clip as a random estimator of the training family would score it: a confidence per
    /// detected hand-frame that falls with the estimator's own error (lifted by the true camera
    /// where the clip has one: an estimator knows nothing of the tracker's drift), at a random
    /// strength and scale, so a network learns to read a confidence as far as it tells the error, and
    /// no further. c = clamp(b + s·exp(−r/k)·m + n·N(0, 1), 0.01, 1) with r = a·e_W/σ_W +
    /// (1 − a)·e_F/σ_F (how much of it is about the wrist), m ~ U(u, 1) per frame; a ~ U(0, 1),
    /// k ~ U(0.3, 3), u ~ U(0.3, 1), b ~ U(0, 0.5), s ~ U(0.2, 1 − b), n ~ U(0, 0.1) per clip.
    pub fn rescored(&self, rng: &mut Rng, sigma: &Sigma, model: &dyn HandModel) -> Self {
        let a = rng.uniform();
        let k = rng.range(0.3, 3.0);
        let u = rng.range(0.3, 1.0);
        let b = rng.range(0.0, 0.5);
        let s = rng.range(0.2, 1.0 - b);
        let n = rng.range(0.0, 0.1);
        let confidence = self
            .estimator_errors(model)
            .iter()
            .map(|e| {
                std::array::from_fn(|h| match (e[2 * h], e[2 * h + 1]) {
                    (Some(w), Some(f)) => {
                        let r = a * w / sigma.wrist_mm + (1.0 - a) * f / sigma.fingers_mm;
                        let c = b + s * (-r / k).exp() * rng.range(u, 1.0) + n * rng.normal();
                        c.clamp(0.01, 1.0) as f32
                    }
                    _ => 0.0,
                })
            })
            .collect();
        let mut out = self.clone();
        out.features.confidence = Some(confidence);
        out
    }

    /// A copy whose estimator gives the same confidence `level` wherever it sees a hand (a
    /// confidence that says nothing), 0 elsewhere.
    pub fn flat_confidence(&self, level: f32) -> Self {
        let mut out = self.clone();
        out.features.confidence = Some(
            self.detected
                .iter()
                .map(|d| d.map(|seen| if seen { level } else { 0.0 }))
                .collect(),
        );
        out
    }

    /// The denoiser's view of this clip: wrist positions minus the residual translation base
    /// built from its observations (official-release.md §7), on the GT everywhere and on the
    /// observations where detected, with the base to add back after sampling. Built over the
    /// whole clip, so a gap is bridged from both sides; a hand never detected in the clip is
    /// based on the camera centre (the head), not on the world origin.
    pub fn residual(&self, cfg: &BaseConfig) -> (Self, Vec<[Vec3; 2]>) {
        let base = self.translation_base(cfg);
        (self.minus_base(&base), base)
    }

    /// The per-frame base of [`WorldClip::residual`].
    pub fn translation_base(&self, cfg: &BaseConfig) -> Vec<[Vec3; 2]> {
        let wrists: Vec<[Option<Vec3>; 2]> = self
            .obs
            .iter()
            .zip(&self.detected)
            .map(|(o, d)| [0, 1].map(|h| d[h].then(|| o[h].wrist())))
            .collect();
        let mut base = translation_base(&wrists, cfg);
        for h in 0..2 {
            if self.detected.iter().all(|d| !d[h]) {
                let head: Vec<Vec3> = self.camera.iter().map(|c| c.centre).collect();
                for (b, c) in base
                    .iter_mut()
                    .zip(smooth(&head, cfg.smooth_win, cfg.zero_pad))
                {
                    b[h] = c;
                }
            }
        }
        base
    }

    /// This clip with `base` subtracted from the GT wrists and the detected observed wrists.
    pub fn minus_base(&self, base: &[[Vec3; 2]]) -> Self {
        let mut out = self.clone();
        for (t, b) in base.iter().enumerate().take(self.frames()) {
            for (h, b) in b.iter().enumerate() {
                out.gt[t][h].shift_wrist(&-b);
                if self.detected[t][h] {
                    out.obs[t][h].shift_wrist(&-b);
                }
            }
        }
        out
    }

    pub(crate) fn rows(states: &[[HandState; 2]]) -> Vec<f32> {
        states
            .iter()
            .flat_map(|p| join_hands(&p[0], &p[1]))
            .map(|v| v as f32)
            .collect()
    }
}

/// Add a translation base back onto sampled state rows: the inverse of [`WorldClip::residual`].
pub fn add_base(rows: &mut [[f64; STATE_DIM]], base: &[[Vec3; 2]]) {
    for (x, b) in rows.iter_mut().zip(base) {
        for (h, b) in b.iter().enumerate() {
            for (v, d) in x[h * HAND_DIM..][P].iter_mut().zip(b.iter()) {
                *v += d;
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use stablehand_geometry::OpenSkeleton;
    use stablehand_geometry::rotation::axis_angle_to_matrix;
    use stablehand_geometry::{Mat3, Vec3};

    /// A six-frame clip with one missed right hand (shared with `batch`'s tests).
    pub(crate) fn clip() -> WorldClip {
        let cam = CameraPose {
            rotation: axis_angle_to_matrix(&Vec3::new(0.1, 0.2, 0.3)),
            centre: Vec3::new(0.0, 0.0, 1.5),
        };
        let hand = |x: f64| HandState::new(&Vec3::new(x, 0.1, 0.8), &Mat3::identity(), &[0.1; 45]);
        let gt: Vec<[HandState; 2]> = (0..6)
            .map(|i| [hand(0.3 + 0.01 * i as f64), hand(0.5)])
            .collect();
        let obs_cam: Vec<[HandState; 2]> = gt
            .iter()
            .map(|p| {
                [
                    cam.hand_to_camera(&p[0]).unwrap(),
                    cam.hand_to_camera(&p[1]).unwrap(),
                ]
            })
            .collect();
        let mut det = vec![[true, true]; 6];
        det[2][1] = false;
        WorldClip::from_camera_frame("c", &obs_cam, &det, &vec![cam; 6], &gt, &[[true, true]; 6])
    }

    /// The training family's confidence falls with the clip's own error: over many draws a
    /// frame 5 cm off scores lower than an exact one; undetected frames score 0.
    #[test]
    fn a_rescored_confidence_follows_the_error() {
        let mut c = clip();
        c.obs[4][0].0[0] += 0.05;
        let sigma = Sigma {
            wrist_mm: 20.0,
            fingers_mm: 2.0,
        };
        let mut rng = Rng::new(5);
        let (mut exact, mut off) = (0.0, 0.0);
        for _ in 0..400 {
            let r = c.rescored(&mut rng, &sigma, &OpenSkeleton);
            let conf = r.features.confidence.unwrap();
            assert_eq!(conf[2][1], 0.0, "undetected");
            assert!(conf.iter().flatten().all(|&v| (0.0..=1.0).contains(&v)));
            exact += f64::from(conf[3][0]);
            off += f64::from(conf[4][0]);
        }
        assert!(off < exact - 0.05 * 400.0, "{off} vs {exact}");
    }

    #[test]
    fn lifting_with_the_true_camera_gives_zero_error() {
        let c = clip();
        let e = c.errors(&OpenSkeleton);
        assert!(e[0][0].unwrap() < 1e-6 && e[0][1].unwrap() < 1e-6);
        assert_eq!(e[2][2], None, "undetected hand has no error");
        assert!(c.obs[2][1].0.iter().all(|&v| v == 0.0));
    }

    /// An exact estimator seen through a tracker that drifted 4 cm: the world-frame error is the
    /// drift's, the estimator's own error is none — through windows and padding alike.
    #[test]
    fn the_estimators_own_error_leaves_the_trackers_drift_out() {
        let exact = clip();
        let drift = Vec3::new(0.04, 0.0, 0.0);
        let drifted: Vec<CameraPose> = exact
            .camera
            .iter()
            .map(|c| CameraPose {
                centre: c.centre + drift,
                ..*c
            })
            .collect();
        let obs_cam: Vec<[HandState; 2]> = exact
            .gt
            .iter()
            .map(|p| p.map(|h| exact.camera[0].hand_to_camera(&h).unwrap()))
            .collect();
        let mut c = WorldClip::from_camera_frame(
            "c",
            &obs_cam,
            &exact.detected,
            &drifted,
            &exact.gt,
            &exact.gt_valid,
        );
        assert_eq!(c.estimator_errors(&OpenSkeleton), c.errors(&OpenSkeleton));
        c.true_camera = Some(exact.camera.clone());
        let c = c.window(1, 5).padded(7);
        let (world, own) = (c.errors(&OpenSkeleton), c.estimator_errors(&OpenSkeleton));
        assert!((world[0][0].unwrap() - 40.0).abs() < 1e-6, "{:?}", world[0]);
        assert!(own[0][0].unwrap() < 1e-6 && own[0][1].unwrap() < 1e-6);
        assert_eq!((own[1][2], own[6][0]), (None, None), "undetected, padded");
    }

    #[test]
    fn padding_masks_the_added_frames_and_keeps_the_rest() {
        let c = clip();
        let p = c.padded(9);
        assert_eq!(p.frames(), 9);
        assert_eq!(p.obs[..6], c.obs[..]);
        assert_eq!(p.gt_valid[..6], c.gt_valid[..]);
        assert!((6..9).all(|t| p.detected[t] == [false; 2] && p.gt_valid[t] == [false; 2]));
        assert!(
            p.errors(&OpenSkeleton)[6..]
                .iter()
                .all(|e| e.iter().all(Option::is_none))
        );
        assert_eq!(c.padded(4).frames(), 6, "never cut");
    }

    #[test]
    fn relabelling_exchanges_the_hands_on_the_marked_frames_only() {
        let c = clip();
        let q: Vec<[f64; 4]> = (0..6).map(|t| [0.1, 0.2, 0.3, t as f64]).collect();
        let swap = [false, false, true, true, false, false];
        let (r, rq) = c.relabelled(&swap, &q);
        for t in 0..6 {
            if swap[t] {
                assert_eq!(
                    (r.obs[t], r.detected[t]),
                    (
                        [c.obs[t][1], c.obs[t][0]],
                        [c.detected[t][1], c.detected[t][0]]
                    )
                );
                assert_eq!(rq[t], [0.3, t as f64, 0.1, 0.2]);
            } else {
                assert_eq!(
                    (r.obs[t], r.detected[t], rq[t]),
                    (c.obs[t], c.detected[t], q[t])
                );
            }
        }
        assert_eq!(
            (r.gt, r.camera),
            (c.gt.clone(), c.camera.clone()),
            "the truth and camera stay"
        );
    }
}
