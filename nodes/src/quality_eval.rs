//! The quality network measured wherever there is ground truth (the supplement's
//! "Predicted-Quality Calibration"): per channel (left/right × wrist/fingers), on the frames where
//! the hand is detected and has GT, the rank correlation ρ(q̂, q) of the predicted quality with
//! the true one (q = exp(−e/σ) of the true errors e_W, e_F, so ρ(q̂, q) = −ρ(q̂, e) for any σ), the
//! estimator's own confidence beside it (ρ(c, q)) where the source has one, the mean predicted and
//! true error, and the mean true error per decile of predicted error.

use crate::plot;
use stablehand_geometry::skeleton::{OpenSkeleton, Side};
use stablehand_metrics::calibration::{Bin, binned, rises, spearman};
use stablehand_nets::clip::WorldClip;
use stablehand_quality::{SIGMA_PERCENTILE, hand_errors, percentile};
use stablehand_schemas::rows::QualityRow;
use std::f64::consts::LN_10;
use std::fmt::Write as _;

/// The channels in the quality stream's order.
pub const CHANNELS: [&str; 4] = ["left wrist", "left fingers", "right wrist", "right fingers"];

/// Bins of predicted error in the report.
pub const DECILES: usize = 10;

/// One detected hand-frame with GT, for one channel.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sample {
    /// ê (mm), q̂, the true error e (mm), and the estimator's confidence if it gave one.
    pub predicted_mm: f32,
    pub q_hat: f32,
    pub true_mm: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f32>,
}

/// One clip's samples, per channel (as the metrics ledger keeps them).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipSamples(pub [Vec<Sample>; 4]);

impl ClipSamples {
    /// The samples of clip `w` from its quality rows (one per frame, any order), with the
    /// estimator's confidence where the clip has it.
    pub fn new(w: &WorldClip, q: &[QualityRow]) -> Self {
        let confidence = w.features.confidence.as_deref();
        let mut out = Self::default();
        for r in q {
            let f = r.frame as usize;
            if f >= w.frames() {
                continue;
            }
            for (h, side) in [Side::Left, Side::Right].into_iter().enumerate() {
                if !(w.detected[f][h] && w.gt_valid[f][h]) {
                    continue;
                }
                let Some(e) = hand_errors(&OpenSkeleton, side, &[], &w.obs[f][h], &w.gt[f][h])
                else {
                    continue;
                };
                for (k, true_mm) in e.into_iter().enumerate() {
                    let c = 2 * h + k;
                    out.0[c].push(Sample {
                        predicted_mm: r.error_mm[c],
                        q_hat: r.quality[c],
                        true_mm: true_mm as f32,
                        confidence: confidence.and_then(|cf| cf.get(f)).map(|cf| cf[h]),
                    });
                }
            }
        }
        out
    }
}

/// One channel's figures over every clip.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Channel {
    pub channel: &'static str,
    pub samples: usize,
    /// ρ(q̂, q); `None` when q̂ is constant (e.g. no network: q̂ is the detection flag).
    pub rho_q: Option<f64>,
    /// ρ(c, q) of the estimator's confidence; `None` without one, or a constant one.
    pub rho_confidence: Option<f64>,
    pub mean_predicted_mm: Option<f64>,
    pub mean_true_mm: Option<f64>,
    /// The bandwidth eq. deploy_sigma gives from the predicted errors (σ̂ = p80(ê)/ln 10) and from
    /// the true ones (this corpus's own σ = p80(e)/ln 10), mm.
    pub sigma_predicted_mm: Option<f64>,
    pub sigma_true_mm: Option<f64>,
    /// Mean predicted and true error per decile of predicted error.
    pub deciles: Vec<Bin>,
    /// Whether the true error rises across the deciles (level steps within 5 % of the mean).
    pub true_error_rises: bool,
}

/// The report over every clip's samples.
pub fn channels<'a>(clips: impl Iterator<Item = &'a ClipSamples> + Clone) -> Vec<Channel> {
    (0..4)
        .map(|c| {
            let s: Vec<&Sample> = clips.clone().flat_map(|k| &k.0[c]).collect();
            let col = |f: fn(&Sample) -> f64| s.iter().map(|x| f(x)).collect::<Vec<f64>>();
            let (q_hat, truth, pred) = (
                col(|x| f64::from(x.q_hat)),
                col(|x| f64::from(x.true_mm)),
                col(|x| f64::from(x.predicted_mm)),
            );
            // q is decreasing in e: ρ(·, q) = −ρ(·, e).
            let rho = |x: &[f64]| spearman(x, &truth).map(|r| -r);
            let conf: Option<Vec<f64>> = s
                .iter()
                .map(|x| x.confidence.map(f64::from))
                .collect::<Option<_>>()
                .filter(|v: &Vec<f64>| !v.is_empty());
            let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            let sigma = |v: &[f64]| percentile(v, SIGMA_PERCENTILE).map(|p| p / LN_10);
            let pairs: Vec<(f64, f64)> = pred.iter().copied().zip(truth.iter().copied()).collect();
            let deciles = binned(&pairs, DECILES);
            Channel {
                channel: CHANNELS[c],
                samples: s.len(),
                rho_q: rho(&q_hat),
                rho_confidence: conf.as_deref().and_then(rho),
                mean_predicted_mm: mean(&pred),
                mean_true_mm: mean(&truth),
                sigma_predicted_mm: sigma(&pred),
                sigma_true_mm: sigma(&truth),
                true_error_rises: deciles.len() > 1 && rises(&deciles, 0.05),
                deciles,
            }
        })
        .collect()
}

/// The report's section.
pub fn markdown(ch: &[Channel]) -> String {
    let f = |v: Option<f64>, p: usize| v.map_or("—".to_string(), |x| format!("{x:.p$}"));
    let mut s = String::from(
        "## The quality network\n\nPer channel, on detected hand-frames with GT: the rank \
         correlation of the predicted quality q̂ with the true quality q (from the true errors), \
         the estimator's confidence beside it, and the mean true error per decile of predicted \
         error ([quality-wrist.svg](quality-wrist.svg), [quality-fingers.svg](quality-fingers.svg); \
         PNG beside each).\n\n\
         σ̂ and σ are eq. deploy_sigma's p80/ln 10 of the predicted and of the true errors.\n\n\
         | channel | hand-frames | ρ(q̂, q) | ρ(confidence, q) | mean ê (mm) | mean e (mm) | σ̂ (mm) | σ (mm) | e rises over the deciles |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---|\n",
    );
    for c in ch {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            c.channel,
            c.samples,
            f(c.rho_q, 2),
            f(c.rho_confidence, 2),
            f(c.mean_predicted_mm, 1),
            f(c.mean_true_mm, 1),
            f(c.sigma_predicted_mm, 1),
            f(c.sigma_true_mm, 1),
            if c.true_error_rises { "yes" } else { "no" }
        );
    }
    s.push_str(
        "\nMean true error (mm) per decile of predicted error, lowest first:\n\n| channel |",
    );
    for k in 1..=DECILES {
        let _ = write!(s, " {k} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(DECILES));
    s.push('\n');
    for c in ch {
        let _ = write!(s, "| {} |", c.channel);
        for b in &c.deciles {
            let _ = write!(s, " {:.1} |", b.truth);
        }
        s.push('\n');
    }
    s
}

/// `quality-wrist` and `quality-fingers` (figure names, without extension): mean predicted and true error per decile of
/// predicted error, both hands (a calibrated network's two lines coincide).
pub fn figures(ch: &[Channel]) -> Vec<(&'static str, String)> {
    let bins: Vec<String> = (1..=DECILES).map(|k| k.to_string()).collect();
    [
        ("quality-wrist", 0, "Wrist"),
        ("quality-fingers", 1, "Fingers"),
    ]
    .into_iter()
    .map(|(name, k, part)| {
        let series: Vec<(String, Vec<Option<f64>>)> = [k, 2 + k]
            .iter()
            .flat_map(|&c| {
                let d = &ch[c].deciles;
                [
                    (
                        format!("{}: true", ch[c].channel),
                        d.iter().map(|b| Some(b.truth)).collect(),
                    ),
                    (
                        format!("{}: predicted", ch[c].channel),
                        d.iter().map(|b| Some(b.predicted)).collect(),
                    ),
                ]
            })
            .collect();
        let title = format!("{part} error per decile of predicted error");
        (name, plot::lines(&title, &bins, &series, "error (mm)"))
    })
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(pred: f32, q: f32, truth: f32, conf: Option<f32>) -> Sample {
        Sample {
            predicted_mm: pred,
            q_hat: q,
            true_mm: truth,
            confidence: conf,
        }
    }

    #[test]
    fn a_network_that_ranks_the_errors_gets_rho_one_and_a_constant_one_none() {
        // q̂ = exp(−ê/20) with ê = e: ρ(q̂, q) = 1; the confidence ranks them backwards: −1.
        let good: Vec<Sample> = (0..40)
            .map(|i| {
                let e = 5.0 + i as f32;
                sample(e, (-e / 20.0).exp(), e, Some(e / 100.0))
            })
            .collect();
        let clip = ClipSamples([good.clone(), good.clone(), good.clone(), vec![]]);
        let ch = channels(std::iter::once(&clip));
        assert_eq!(ch[0].rho_q, Some(1.0));
        assert_eq!(ch[0].rho_confidence, Some(-1.0));
        assert_eq!(ch[0].deciles.len(), DECILES);
        assert!(ch[0].true_error_rises);
        assert_eq!(ch[0].mean_true_mm, Some(24.5));
        // Errors 5, 6, …, 44: numpy's p80 is 5 + 0.8 · 39 = 36.2, and σ = p80 / ln 10.
        assert!((ch[0].sigma_true_mm.unwrap() - 36.2 / 10f64.ln()).abs() < 1e-9);
        assert_eq!(ch[0].sigma_predicted_mm, ch[0].sigma_true_mm);
        assert_eq!(ch[3].samples, 0);
        assert_eq!(ch[3].rho_q, None);
        // The detection flag as q̂ (no network): constant on detected frames, no ρ.
        let flat: Vec<Sample> = good
            .iter()
            .map(|s| sample(0.0, 1.0, s.true_mm, None))
            .collect();
        let clip = ClipSamples([flat.clone(), flat.clone(), flat.clone(), flat]);
        let ch = channels(std::iter::once(&clip));
        assert_eq!((ch[1].rho_q, ch[1].rho_confidence), (None, None));
        let md = markdown(&ch);
        assert!(
            md.contains("| left fingers | 40 | — | — | 0.0 | 24.5 |"),
            "{md}"
        );
    }
}
