//! Scoring methods on world-frame clips: the SLAM-projection baseline, every metric under every
//! protocol, each method's summary and its gain over the no-learning pipeline. Shared by the
//! metrics node and the benches; `crate::report` renders the results.

use stablehand_geometry::skeleton::{NUM_JOINTS, OpenSkeleton, Side};
use stablehand_geometry::smooth;
use stablehand_geometry::state::STATE_DIM;
use stablehand_geometry::world::{Carry, GapFill, fill_gaps_carried};
use stablehand_geometry::{HandModel, HandPose, HandState, Vec3};
use stablehand_metrics::{
    ClipMetrics, JointTrack, Protocol, Summary, aggregate, evaluate_clip, procrustes_error_mm,
    wrist_relative_error_mm,
};
use stablehand_nets::clip::WorldClip;

/// A method's per-frame world-space prediction for both hands, `None` where it has nothing.
pub type Prediction = Vec<[Option<HandState>; 2]>;

/// A sampler's per-frame states (108 each) as a prediction for both hands on every frame.
pub fn from_states(states: &[[f64; STATE_DIM]]) -> Prediction {
    states
        .iter()
        .map(|x| {
            let (l, r) = stablehand_geometry::state::split_hands(x);
            [Some(l), Some(r)]
        })
        .collect()
}

/// Both hands of `pred` through the temporal smoother (`smooth::smooth_hands`) at the λ of
/// `cutoff_hz` at `fps`; a cutoff of 0 returns it as it is.
pub fn smoothed(pred: Prediction, cutoff_hz: f64, fps: f64) -> Prediction {
    let lambda = smooth::lambda_for_cutoff(cutoff_hz, fps);
    if lambda > 0.0 {
        smooth::smooth_hands(&pred, lambda)
    } else {
        pred
    }
}

/// Observations lifted to the world with the estimated camera, no prior; gaps held or
/// interpolated (paper Table 1's SLAM-projection baseline) in the world, or in a frame carried
/// by the camera (`world::Carry`).
pub fn slam_projection(clip: &WorldClip, fill: GapFill, carry: Carry) -> Prediction {
    let hands: Vec<Vec<Option<HandState>>> = Side::BOTH
        .iter()
        .map(|s| {
            let h = s.index();
            let track: Vec<Option<HandState>> = clip
                .obs
                .iter()
                .zip(&clip.detected)
                .map(|(o, d)| d[h].then_some(o[h]))
                .collect();
            match fill_gaps_carried(&track, &clip.camera, fill, carry) {
                Some(filled) => filled.into_iter().map(Some).collect(),
                None => vec![None; clip.frames()],
            }
        })
        .collect();
    (0..clip.frames())
        .map(|t| [hands[0][t], hands[1][t]])
        .collect()
}

/// The 16 MANO-order joints of one hand state on the open skeleton.
pub fn joints(side: Side, s: &HandState) -> Option<[Vec3; NUM_JOINTS]> {
    let pose = HandPose::from_state(s).ok()?;
    let k = OpenSkeleton.forward(side, &[], &pose).keypoints;
    Some(std::array::from_fn(|i| k[i]))
}

/// Every metric of one clip under `protocol`.
pub fn score(clip: &WorldClip, pred: &Prediction, protocol: Protocol, fps: f64) -> ClipMetrics {
    let per_hand: Vec<Option<JointTrack>> = Side::BOTH
        .iter()
        .map(|&side| {
            let h = side.index();
            let mut track = JointTrack::new(NUM_JOINTS);
            for ((gt, p), valid) in clip.gt.iter().zip(pred).zip(&clip.gt_valid) {
                // A GT frame without a rotation (absent in the source: the release's zero
                // rows) is not scorable; the hand's other frames are.
                let Some(gt) = joints(side, &gt[h]) else {
                    let zero = [Vec3::zeros(); NUM_JOINTS];
                    track.push(&zero, &zero, false);
                    continue;
                };
                let pr = p[h].and_then(|s| joints(side, &s));
                // A frame the method cannot predict at all is not scorable for it.
                track.push(&pr.unwrap_or(gt), &gt, valid[h] && pr.is_some());
            }
            Some(track)
        })
        .collect();
    let view = |i: usize| per_hand[i].as_ref().map(JointTrack::view);
    let (l, r) = (view(0), view(1));
    evaluate_clip(protocol, &clip.id, l.as_ref(), r.as_ref(), fps)
}

/// The true and the predicted joints of `side` at frame `t`, where the frame is GT-valid and
/// both exist (a method may not predict every frame; a GT frame without a rotation has none).
fn scored_joints(
    clip: &WorldClip,
    pred: &Prediction,
    side: Side,
    t: usize,
) -> Option<([Vec3; NUM_JOINTS], [Vec3; NUM_JOINTS])> {
    let h = side.index();
    if !clip.gt_valid.get(t).is_some_and(|v| v[h]) {
        return None;
    }
    let g = joints(side, &clip.gt[t][h])?;
    let p = pred
        .get(t)
        .and_then(|p| p[h])
        .and_then(|s| joints(side, &s))?;
    Some((g, p))
}

/// Missing-hand fraction bins of the stratified table (paper Fig. 4a), [lo, hi).
pub const MISSING_BINS: [(f64, f64); 4] = [(0.0, 0.1), (0.1, 0.25), (0.25, 0.5), (0.5, 1.01)];

/// Gap-length bins (frames, inclusive) of the by-gap table; detected frames come first.
pub const GAP_BINS: [(usize, usize); 4] = [(1, 5), (6, 15), (16, 45), (46, usize::MAX)];

/// Sum and count of per-frame joint errors (mm, 16 joints, no alignment: the `release` W of one
/// frame) over the GT-valid frames a method predicts, both hands pooled: on detected frames, then
/// inside detection gaps of each [`GAP_BINS`] length.
pub fn errors_by_gap(clip: &WorldClip, pred: &Prediction) -> [(f64, usize); 1 + GAP_BINS.len()] {
    let mut out = [(0.0, 0usize); 1 + GAP_BINS.len()];
    for side in Side::BOTH {
        let h = side.index();
        let seen: Vec<bool> = clip.detected.iter().map(|d| d[h]).collect();
        // The length of the gap each frame lies in (0 on detected frames).
        let mut gap = vec![0usize; seen.len()];
        let mut t = 0;
        while t < seen.len() {
            let end = (t..seen.len()).find(|&u| seen[u]).unwrap_or(seen.len());
            gap[t..end].fill(end - t);
            t = end + 1;
        }
        for (t, &len) in gap.iter().enumerate() {
            let Some((g, p)) = scored_joints(clip, pred, side, t) else {
                continue;
            };
            let e = g.iter().zip(&p).map(|(g, p)| (g - p).norm()).sum::<f64>() * 1000.0
                / NUM_JOINTS as f64;
            let bin = match len {
                0 => 0,
                l => {
                    1 + GAP_BINS
                        .iter()
                        .position(|&(lo, hi)| (lo..=hi).contains(&l))
                        .unwrap_or(0)
                }
            };
            out[bin].0 += e;
            out[bin].1 += 1;
        }
    }
    out
}

/// The wrist error split along the viewing ray and across it, summed over frames: `along` and
/// `across` are sums of squared error (m²), `frames` the frames counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RaySplit {
    pub along: f64,
    pub across: f64,
    pub frames: usize,
}

impl RaySplit {
    /// Root-mean-square along and across the ray (mm), `None` without frames.
    pub fn rms_mm(&self) -> Option<(f64, f64)> {
        let n = self.frames as f64;
        (self.frames > 0).then(|| {
            (
                1000.0 * (self.along / n).sqrt(),
                1000.0 * (self.across / n).sqrt(),
            )
        })
    }

    fn add(&mut self, o: RaySplit) {
        self.along += o.along;
        self.across += o.across;
        self.frames += o.frames;
    }
}

/// Each GT-valid frame's wrist error (no alignment) split along the ray from the clip's
/// (estimated) camera centre to the true wrist and across it, both hands pooled: on detected
/// frames, then in detection gaps. A monocular estimator's depth error lies along the ray; a drifting camera track adds
/// error in every direction.
pub fn wrist_error_by_ray(clip: &WorldClip, pred: &Prediction) -> [RaySplit; 2] {
    let mut out = [RaySplit::default(); 2];
    for h in 0..2 {
        for t in 0..clip.frames() {
            let (Some(p), Some(cam)) = (pred.get(t).and_then(|p| p[h]), clip.camera.get(t)) else {
                continue;
            };
            if !clip.gt_valid.get(t).is_some_and(|v| v[h]) {
                continue;
            }
            let g = clip.gt[t][h].wrist();
            let Some(ray) = (g - cam.centre).try_normalize(1e-9) else {
                continue;
            };
            let e = p.wrist() - g;
            let along = e.dot(&ray);
            let seen = clip.detected.get(t).is_some_and(|d| d[h]);
            let s = &mut out[usize::from(!seen)];
            s.along += along * along;
            s.across += e.norm_squared() - along * along;
            s.frames += 1;
        }
    }
    out
}

/// Predicted-quality bins of the by-quality table, [lo, hi): where the sampler regenerates
/// most (q̂ < 0.5), partly, hardly, and not at all (q̂ = 1 freezes a channel at the observation).
pub const QUALITY_BINS: [(f64, f64); 4] = [(0.0, 0.5), (0.5, 0.9), (0.9, 0.999), (0.999, 1.01)];

/// Sums and counts of per-frame errors per [`QUALITY_BINS`] bin of the clip's predicted quality:
/// `[0]` the wrist component's (the `release` WA of one frame: joints relative to the wrist in
/// the world's orientation, mm) by q̂_W, `[1]` the fingers' (the PA of one frame, mm) by q̂_F.
pub type QualityBins = [[(f64, usize); QUALITY_BINS.len()]; 2];

/// [`QualityBins`] of `pred` on the detected, GT-valid frames of `clip`, binned by `quality`
/// (per frame: left wrist, left fingers, right wrist, right fingers). Each method is binned by
/// the same q̂, so the rows compare the same frames: where the sampler regenerates a component,
/// whether it does better than the observation it was given.
pub fn errors_by_quality(clip: &WorldClip, pred: &Prediction, quality: &[[f64; 4]]) -> QualityBins {
    let mut out = [[(0.0, 0usize); QUALITY_BINS.len()]; 2];
    let bin = |q: f64| {
        QUALITY_BINS
            .iter()
            .position(|&(lo, hi)| (lo..hi).contains(&q))
    };
    for side in Side::BOTH {
        let h = side.index();
        for (t, q) in quality.iter().enumerate().take(clip.frames()) {
            if !clip.detected[t][h] {
                continue;
            }
            let Some((g, p)) = scored_joints(clip, pred, side, t) else {
                continue;
            };
            let errors = [
                Some(wrist_relative_error_mm(&p, &g)),
                procrustes_error_mm(&p, &g),
            ];
            for (c, e) in errors.into_iter().enumerate() {
                if let (Some(e), Some(b)) = (e, bin(q[2 * h + c])) {
                    out[c][b].0 += e;
                    out[c][b].1 += 1;
                }
            }
        }
    }
    out
}

/// One method's scores of one clip: every protocol's metrics (in [`Protocol::ALL`] order) and
/// the fraction of frames each hand is missing.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipScores {
    pub missing: [f64; 2],
    pub per_protocol: Vec<ClipMetrics>,
    /// [`errors_by_gap`] (absent from ledgers written before it: empty).
    #[serde(default)]
    pub by_gap: [(f64, usize); 1 + GAP_BINS.len()],
    /// [`wrist_error_by_ray`] (absent from older ledgers: empty).
    #[serde(default)]
    pub by_ray: [RaySplit; 2],
    /// [`errors_by_quality`] (empty without a quality stream, and in older ledgers).
    #[serde(default)]
    pub by_quality: QualityBins,
    /// What the method output, for the report without ground truth (absent from older
    /// ledgers: empty).
    #[serde(default)]
    pub motion: crate::motion_report::Motion,
}

impl ClipScores {
    /// `quality`: the clip's predicted quality per frame, where the run has a quality stream.
    pub fn new(
        clip: &WorldClip,
        pred: &Prediction,
        quality: Option<&[[f64; 4]]>,
        fps: f64,
    ) -> Self {
        let t = clip.frames().max(1) as f64;
        Self {
            missing: std::array::from_fn(|h| {
                clip.detected.iter().filter(|d| !d[h]).count() as f64 / t
            }),
            per_protocol: Protocol::ALL
                .iter()
                .map(|p| score(clip, pred, *p, fps))
                .collect(),
            by_gap: errors_by_gap(clip, pred),
            by_ray: wrist_error_by_ray(clip, pred),
            by_quality: quality.map_or_else(Default::default, |q| errors_by_quality(clip, pred, q)),
            motion: crate::motion_report::Motion::new(clip, pred, fps),
        }
    }
}

#[derive(Default)]
pub struct MethodScores {
    pub per_protocol: Vec<Vec<ClipMetrics>>,
    pub missing: Vec<[f64; 2]>,
    pub by_gap: [(f64, usize); 1 + GAP_BINS.len()],
    pub by_ray: [RaySplit; 2],
    pub by_quality: QualityBins,
    pub motion: crate::motion_report::Motion,
}

impl MethodScores {
    /// Add one clip's scores (computed now, or kept from an earlier start of the run).
    pub fn push(&mut self, c: ClipScores) {
        if self.per_protocol.is_empty() {
            self.per_protocol = vec![Vec::new(); Protocol::ALL.len()];
        }
        self.missing.push(c.missing);
        self.motion.add(&c.motion);
        for (acc, (sum, n)) in self.by_gap.iter_mut().zip(c.by_gap) {
            acc.0 += sum;
            acc.1 += n;
        }
        for (acc, r) in self.by_ray.iter_mut().zip(c.by_ray) {
            acc.add(r);
        }
        for (acc, bins) in self.by_quality.iter_mut().zip(c.by_quality) {
            for (a, (sum, n)) in acc.iter_mut().zip(bins) {
                a.0 += sum;
                a.1 += n;
            }
        }
        for (k, m) in c
            .per_protocol
            .into_iter()
            .enumerate()
            .take(Protocol::ALL.len())
        {
            self.per_protocol[k].push(m);
        }
    }

    /// Mean W-MPJPE (mm) of the (clip, hand) entries in each [`MISSING_BINS`] bin under
    /// protocol `k`, with the number of entries.
    pub fn stratified(&self, k: usize) -> Vec<(Option<f64>, usize)> {
        let clips = self.per_protocol.get(k).map_or(&[][..], |v| v);
        MISSING_BINS
            .iter()
            .map(|&(lo, hi)| {
                let v: Vec<f64> = clips
                    .iter()
                    .zip(&self.missing)
                    .flat_map(|(c, m)| (0..2).map(move |h| (c, m[h], h)))
                    .filter(|(_, m, _)| (lo..hi).contains(m))
                    .filter_map(|(c, _, h)| c.hands[h].as_ref())
                    .filter(|hm| hm.w_mpjpe_mm.count > 0)
                    .map(|hm| hm.w_mpjpe_mm.sum / hm.w_mpjpe_mm.count as f64)
                    .collect();
                let mean = (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
                (mean, v.len())
            })
            .collect()
    }

    /// Summaries per protocol over `hands` (0 left, 1 right).
    pub fn summaries(&self, hands: &[usize]) -> Vec<Summary> {
        Protocol::ALL
            .iter()
            .enumerate()
            .map(|(k, p)| aggregate(*p, self.per_protocol.get(k).map_or(&[][..], |v| v), hands))
            .collect()
    }
}

/// One method's summaries per protocol: both hands, and each hand alone.
pub struct MethodResult {
    pub name: String,
    pub both: Vec<Summary>,
    pub per_hand: [Vec<Summary>; 2],
    /// Per protocol: W-MPJPE by missing-hand fraction bin.
    pub stratified: Vec<Vec<(Option<f64>, usize)>>,
    /// The frame-weighted mean per-frame error (mm) on detected frames, then in each gap-length
    /// bin, with the frames counted.
    pub by_gap: Vec<(Option<f64>, usize)>,
    /// The wrist error along the viewing ray and across it: detected frames, gaps.
    pub by_ray: [RaySplit; 2],
    /// Per component (wrist, fingers) and [`QUALITY_BINS`] bin of q̂: the frame-weighted mean
    /// per-frame error (mm, as [`errors_by_quality`]) with the frames counted.
    pub by_quality: [Vec<(Option<f64>, usize)>; 2],
}

impl MethodResult {
    pub fn new(name: &str, scores: &MethodScores) -> Self {
        Self {
            name: name.to_string(),
            both: scores.summaries(&[0, 1]),
            per_hand: [scores.summaries(&[0]), scores.summaries(&[1])],
            stratified: (0..Protocol::ALL.len())
                .map(|k| scores.stratified(k))
                .collect(),
            by_gap: scores
                .by_gap
                .iter()
                .map(|&(sum, n)| ((n > 0).then(|| sum / n as f64), n))
                .collect(),
            by_ray: scores.by_ray,
            by_quality: scores.by_quality.map(|bins| {
                bins.iter()
                    .map(|&(sum, n)| ((n > 0).then(|| sum / n as f64), n))
                    .collect()
            }),
        }
    }
}

/// The method whose gain every report states, and the method it is stated against: the
/// no-learning pipeline (`baseline --output-stage true`), the same output stage with the
/// observation in place of the learned prior.
pub const GAIN: (&str, &str) = ("stablehand", "no_learning");

/// The relative change (%) of `method` against `against` under protocol `k` on PA-, W-,
/// WA-MPJPE and AccEr (negative: lower error), where both have the metric.
pub fn gain(results: &[MethodResult], k: usize) -> Option<[Option<f64>; 4]> {
    let find = |n: &str| results.iter().find(|r| r.name == n).map(|r| &r.both[k]);
    let (m, b) = (find(GAIN.0)?, find(GAIN.1)?);
    let pick = |s: &Summary| [s.pa_mpjpe_mm, s.w_mpjpe_mm, s.wa_mpjpe_mm, s.accel_err_m_s2];
    let (m, b) = (pick(m), pick(b));
    Some(std::array::from_fn(|i| match (m[i], b[i]) {
        (Some(m), Some(b)) if b > 0.0 => Some(100.0 * (m - b) / b),
        _ => None,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::Mat3;
    use stablehand_geometry::camera::CameraPose;
    use stablehand_geometry::rotation::axis_angle_to_matrix;

    /// A clip observed exactly (observations = GT) with the given detections, GT mask and camera.
    fn clip_of(
        gt: &[[HandState; 2]],
        detected: Vec<[bool; 2]>,
        gt_valid: Vec<[bool; 2]>,
        camera: Vec<CameraPose>,
    ) -> WorldClip {
        WorldClip {
            id: "c".into(),
            obs: gt.to_vec(),
            detected,
            camera,
            gt: gt.to_vec(),
            gt_valid,
            features: Default::default(),
            first_frame: 0,
            true_camera: None,
        }
    }

    #[test]
    fn frame_errors_land_in_the_bin_of_their_gap_length() {
        let t = 60;
        let hand = |f: usize| {
            HandState::new(
                &Vec3::new(0.01 * f as f64, 0.2, 0.4),
                &axis_angle_to_matrix(&Vec3::new(0.1, 0.02 * f as f64, 0.0)),
                &[0.1; 45],
            )
        };
        let gt: Vec<[HandState; 2]> = (0..t).map(|f| [hand(f), hand(f)]).collect();
        // Left: a 3-frame gap (10..13) and a 20-frame gap running off the end (40..60); right: all
        // seen but GT-invalid on 5 frames.
        let detected: Vec<[bool; 2]> = (0..t)
            .map(|f| [!((10..13).contains(&f) || f >= 40), true])
            .collect();
        let mut gt_valid = vec![[true, true]; t];
        for v in gt_valid.iter_mut().take(5) {
            v[1] = false;
        }
        let clip = clip_of(&gt, detected, gt_valid, vec![CameraPose::IDENTITY; t]);
        // Every joint off by 3 mm along x: every frame's error is 3 mm.
        let pred: Prediction = gt
            .iter()
            .map(|f| {
                f.map(|mut s| {
                    s.shift_wrist(&Vec3::new(0.003, 0.0, 0.0));
                    Some(s)
                })
            })
            .collect();
        let b = errors_by_gap(&clip, &pred);
        let counts: Vec<usize> = b.iter().map(|(_, n)| *n).collect();
        // Detected: left 60 − 3 − 20, right 60 − 5; gaps 1–5: 3; 16–45: 20.
        assert_eq!(counts, vec![37 + 55, 3, 0, 20, 0]);
        for (sum, n) in b.iter().filter(|(_, n)| *n > 0) {
            assert!((sum / *n as f64 - 3.0).abs() < 1e-9);
        }
        // A frame the method does not predict is not counted.
        let mut partial = pred.clone();
        partial[11][0] = None;
        assert_eq!(errors_by_gap(&clip, &partial)[1].1, 2);
    }

    #[test]
    fn component_errors_land_in_the_bin_of_their_predicted_quality() {
        let t = 30;
        let rot = |f: usize| axis_angle_to_matrix(&Vec3::new(0.1, 0.02 * f as f64, 0.0));
        let hand =
            |f: usize| HandState::new(&Vec3::new(0.01 * f as f64, 0.2, 0.4), &rot(f), &[0.1; 45]);
        let gt: Vec<[HandState; 2]> = (0..t).map(|f| [hand(f), hand(f)]).collect();
        // The left hand turned by 0.2 rad about its wrist on frames 0..10 (a pure orientation
        // error: WA grows, PA stays 0), and moved by 3 mm on every other frame (WA and PA 0).
        let turn = axis_angle_to_matrix(&Vec3::new(0.0, 0.0, 0.2));
        let pred: Prediction = gt
            .iter()
            .enumerate()
            .map(|(f, g)| {
                let left = match f < 10 {
                    true => HandState::new(&g[0].wrist(), &(turn * rot(f)), &[0.1; 45]),
                    false => {
                        let mut s = g[0];
                        s.shift_wrist(&Vec3::new(0.003, 0.0, 0.0));
                        s
                    }
                };
                [Some(left), Some(g[1])]
            })
            .collect();
        // Left wrist quality 0.3 on frames 0..10, 0.95 after; fingers trusted; the right hand
        // missed on frames 20..30 and without a quality row on frames 0..5.
        let quality: Vec<[f64; 4]> = (0..t)
            .map(|f| {
                let right = if f < 5 { f64::NAN } else { 0.6 };
                [if f < 10 { 0.3 } else { 0.95 }, 1.0, right, right]
            })
            .collect();
        let detected: Vec<[bool; 2]> = (0..t).map(|f| [true, f < 20]).collect();
        let clip = clip_of(
            &gt,
            detected,
            vec![[true, true]; t],
            vec![CameraPose::IDENTITY; t],
        );
        let [wrist, fingers] = errors_by_quality(&clip, &pred, &quality);
        let counts = |b: &[(f64, usize); 4]| b.map(|(_, n)| n);
        // Wrist: left 10 frames at q̂ 0.3, 20 at 0.95; right 15 frames (5..20) at 0.6.
        assert_eq!(counts(&wrist), [10, 15, 20, 0]);
        // Fingers: left 30 at q̂ 1; right 15 at 0.6.
        assert_eq!(counts(&fingers), [0, 15, 0, 30]);
        // The turned frames' WA: each joint's offset from the wrist turned by 0.2 rad.
        let expected: f64 = (0..10)
            .map(|f| {
                let g = joints(Side::Left, &gt[f][0]).unwrap();
                g.iter()
                    .map(|j| ((turn - Mat3::identity()) * (j - g[0])).norm())
                    .sum::<f64>()
                    / g.len() as f64
                    * 1000.0
            })
            .sum::<f64>()
            / 10.0;
        assert!(expected > 1.0, "{expected}");
        assert!(
            (wrist[0].0 / 10.0 - expected).abs() < 1e-6,
            "{wrist:?} {expected}"
        );
        // Everything else is exact up to a translation or a rotation about the wrist.
        for (sum, n) in wrist[1..].iter().chain(&fingers) {
            assert!(*sum < 1e-6 * (*n).max(1) as f64, "{sum} over {n}");
        }
    }

    #[test]
    fn the_wrist_error_splits_along_the_viewing_ray_and_across_it() {
        let t = 10;
        let at = |p: Vec3| HandState::new(&p, &axis_angle_to_matrix(&Vec3::zeros()), &[0.0; 45]);
        // The camera at (0, 0.1, 0); the left wrist 0.5 m ahead of it, the right one along the
        // unit ray (0.6, 0, 0.8).
        let cam = CameraPose {
            centre: Vec3::new(0.0, 0.1, 0.0),
            ..CameraPose::IDENTITY
        };
        let ray = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.6, 0.0, 0.8)];
        let gt: Vec<[HandState; 2]> =
            vec![[at(cam.centre + 0.5 * ray[0]), at(cam.centre + 0.5 * ray[1])]; t];
        // Left: 4 mm along its ray, 3 mm across; right: 5 mm along, 2 mm across (along y, ⊥ ray).
        let err = [
            0.004 * ray[0] + Vec3::new(0.003, 0.0, 0.0),
            0.005 * ray[1] + Vec3::new(0.0, 0.002, 0.0),
        ];
        let pred: Prediction = gt
            .iter()
            .map(|f| std::array::from_fn(|h| Some(at(f[h].wrist() + err[h]))))
            .collect();
        // Left missed on frames 6..10; right seen throughout, its GT invalid on frame 0.
        let detected: Vec<[bool; 2]> = (0..t).map(|f| [f < 6, true]).collect();
        let mut gt_valid = vec![[true, true]; t];
        gt_valid[0][1] = false;
        let clip = clip_of(&gt, detected, gt_valid, vec![cam; t]);
        let [seen, gaps] = wrist_error_by_ray(&clip, &pred);
        assert_eq!((seen.frames, gaps.frames), (6 + 9, 4));
        // Detected: 6 left frames (4, 3 mm) and 9 right ones (5, 2 mm), pooled in quadrature.
        let (along, across) = seen.rms_mm().unwrap();
        assert!((along - ((6.0 * 16.0 + 9.0 * 25.0) / 15.0_f64).sqrt()).abs() < 1e-6);
        assert!((across - ((6.0 * 9.0 + 9.0 * 4.0) / 15.0_f64).sqrt()).abs() < 1e-6);
        let (along, across) = gaps.rms_mm().unwrap();
        assert!((along - 4.0).abs() < 1e-6 && (across - 3.0).abs() < 1e-6);
        assert_eq!(RaySplit::default().rms_mm(), None);
    }
}
