//! Evaluation metrics under three named protocols (`shared/specs/metrics.md` is the definition).
//!
//! The same predictions give different numbers under `paper`, `release` and `hawor`, so every
//! value carries its [`Protocol`]. Inputs are in metres on the **uncompacted** clip time axis with
//! a per-frame GT-valid mask; outputs are mm (MPJPE, MRRPE), m/s² (AccEr) and % (RTE).
//!
//! Every metric is accumulated as a [`Stat`] (sum and count) so that both aggregation rules —
//! a mean over (clip, hand) entries (`paper`, `release`) and one frame-weighted mean (`hawor`) —
//! can be recomputed from per-hand results.

pub mod calibration;
mod protocol;

pub use protocol::{
    evaluate_clip, evaluate_hand, mrrpe, procrustes_error_mm, wrist_relative_error_mm,
};

use stablehand_geometry::Vec3;

/// Which definition of the metrics to apply (metrics.md §2–4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// The paper's appendix: Sim(3) on the first valid frame (W), over all valid frames (WA).
    Paper,
    /// The authors' public code: W unaligned, WA wrist-relative per frame.
    Release,
    /// HaWoR/WHAM: runs ≥ 16 frames, 100-frame windows, frame-weighted pooling.
    Hawor,
}

impl Protocol {
    pub const ALL: [Protocol; 3] = [Protocol::Paper, Protocol::Release, Protocol::Hawor];

    pub fn name(self) -> &'static str {
        match self {
            Protocol::Paper => "paper",
            Protocol::Release => "release",
            Protocol::Hawor => "hawor",
        }
    }

    /// Fewest frames a clip must have for every metric of this protocol to be computable.
    pub fn min_frames(self) -> usize {
        match self {
            Protocol::Paper | Protocol::Release => 3,
            Protocol::Hawor => HAWOR_MIN_RUN,
        }
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Protocol::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown protocol '{s}' (expected paper, release or hawor)"))
    }
}

/// HaWoR drops valid runs shorter than this (`parse_chunks`, min_len 16).
pub const HAWOR_MIN_RUN: usize = 16;
/// HaWoR/WHAM re-align W and WA every this many frames of a run.
pub const HAWOR_WINDOW: usize = 100;

/// One hand of one clip: T frames × J joints, flattened frame-major, metres.
#[derive(Clone, Copy, Debug)]
pub struct Track<'a> {
    pub pred: &'a [Vec3],
    pub gt: &'a [Vec3],
    /// GT-valid mask, length T.
    pub valid: &'a [bool],
    /// Joints per frame (16, or 21 for `hawor` with tips).
    pub joints: usize,
    /// Optional MANO `transl` trajectories (pred, GT), length T, for RTE.
    pub transl: Option<(&'a [Vec3], &'a [Vec3])>,
}

impl<'a> Track<'a> {
    pub fn frames(&self) -> usize {
        self.valid.len()
    }
    pub(crate) fn pred_at(&self, t: usize) -> &'a [Vec3] {
        &self.pred[t * self.joints..(t + 1) * self.joints]
    }
    pub(crate) fn gt_at(&self, t: usize) -> &'a [Vec3] {
        &self.gt[t * self.joints..(t + 1) * self.joints]
    }
}

/// An owned [`Track`], for callers that assemble joints frame by frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointTrack {
    pub pred: Vec<Vec3>,
    pub gt: Vec<Vec3>,
    pub valid: Vec<bool>,
    pub joints: usize,
}

impl JointTrack {
    pub fn new(joints: usize) -> Self {
        Self {
            joints,
            ..Self::default()
        }
    }

    /// Append one frame.
    pub fn push(&mut self, pred: &[Vec3], gt: &[Vec3], valid: bool) {
        self.pred.extend_from_slice(pred);
        self.gt.extend_from_slice(gt);
        self.valid.push(valid);
    }

    pub fn view(&self) -> Track<'_> {
        Track {
            pred: &self.pred,
            gt: &self.gt,
            valid: &self.valid,
            joints: self.joints,
            transl: None,
        }
    }
}

/// A running mean: the metric value is `sum / count`, undefined when `count == 0`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stat {
    pub sum: f64,
    pub count: usize,
}

impl Stat {
    pub fn push(&mut self, v: f64) {
        self.sum += v;
        self.count += 1;
    }
    pub fn merge(&mut self, o: &Stat) {
        self.sum += o.sum;
        self.count += o.count;
    }
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// Per-hand, per-clip results with the counts needed to re-aggregate.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandMetrics {
    pub pa_mpjpe_mm: Stat,
    pub w_mpjpe_mm: Stat,
    pub wa_mpjpe_mm: Stat,
    pub accel_err_m_s2: Stat,
    /// RTE (% of GT path length, the `hawor` formula); empty without `transl` input.
    pub rte_pct: Stat,
    /// Frames scored by W/WA.
    pub n_frames: usize,
    /// Valid acceleration triples (or HaWoR per-run values) scored by AccEr.
    pub n_triples: usize,
    /// HaWoR runs skipped by the static-hand guard of RTE.
    pub rte_static_runs: usize,
}

/// Both hands of one clip plus the two-hand MRRPE.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipMetrics {
    pub clip_id: String,
    /// Index 0 = left, 1 = right; `None` when the hand was not scored.
    pub hands: [Option<HandMetrics>; 2],
    pub mrrpe_mm: Stat,
}

/// Aggregated metrics over clips and hands under one protocol.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub protocol: String,
    pub pa_mpjpe_mm: Option<f64>,
    pub w_mpjpe_mm: Option<f64>,
    pub wa_mpjpe_mm: Option<f64>,
    pub accel_err_m_s2: Option<f64>,
    pub mrrpe_mm: Option<f64>,
    pub rte_pct: Option<f64>,
    /// Number of (clip, hand) entries that had a W value (`paper`/`release`), or frames (`hawor`).
    pub n: usize,
    pub n_clips: usize,
}

/// Aggregate per-clip results (metrics.md §2–4, "Aggregation").
///
/// `paper`, `release`: the plain mean over all (clip, hand) entries where the metric is defined;
/// MRRPE is the mean over clips. `hawor`: one frame-weighted mean of every per-frame value.
/// `hands` selects which hands count (both, or e.g. right only as HaWoR publishes).
pub fn aggregate(protocol: Protocol, clips: &[ClipMetrics], hands: &[usize]) -> Summary {
    type Pick = fn(&HandMetrics) -> &Stat;
    let picks: [Pick; 5] = [
        |h| &h.pa_mpjpe_mm,
        |h| &h.w_mpjpe_mm,
        |h| &h.wa_mpjpe_mm,
        |h| &h.accel_err_m_s2,
        |h| &h.rte_pct,
    ];
    let entries = || {
        clips
            .iter()
            .flat_map(|c| hands.iter().filter_map(|&h| c.hands[h].as_ref()))
    };
    let reduce = |stats: &mut dyn Iterator<Item = Stat>| -> Option<f64> {
        match protocol {
            Protocol::Hawor => stats
                .fold(Stat::default(), |mut a, s| {
                    a.merge(&s);
                    a
                })
                .mean(),
            Protocol::Paper | Protocol::Release => {
                let mut m = Stat::default();
                stats.filter_map(|s| s.mean()).for_each(|v| m.push(v));
                m.mean()
            }
        }
    };
    let [pa, w, wa, acc, rte] = picks.map(|p| reduce(&mut entries().map(|h| *p(h))));
    let n = match protocol {
        Protocol::Hawor => entries().map(|h| h.w_mpjpe_mm.count).sum(),
        _ => entries().filter(|h| h.w_mpjpe_mm.count > 0).count(),
    };
    Summary {
        protocol: protocol.name().to_string(),
        pa_mpjpe_mm: pa,
        w_mpjpe_mm: w,
        wa_mpjpe_mm: wa,
        accel_err_m_s2: acc,
        mrrpe_mm: reduce(&mut clips.iter().map(|c| c.mrrpe_mm)),
        rte_pct: rte,
        n,
        n_clips: clips.len(),
    }
}
