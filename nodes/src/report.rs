//! Rendering an evaluation's results (`crate::eval`): `metrics.json` and the Markdown report.

use crate::eval::{GAIN, GAP_BINS, MISSING_BINS, MethodResult, QUALITY_BINS, RaySplit, gain};
use serde::Serialize;
use stablehand_metrics::{Protocol, Summary};
use std::fmt::Write as _;

#[derive(Serialize)]
struct MethodJson {
    pa_mpjpe_mm: Option<f64>,
    w_mpjpe_mm: Option<f64>,
    wa_mpjpe_mm: Option<f64>,
    accel_err_m_s2: Option<f64>,
    mrrpe_mm: Option<f64>,
    clips: usize,
}

fn method_json(s: &Summary) -> MethodJson {
    MethodJson {
        pa_mpjpe_mm: s.pa_mpjpe_mm,
        w_mpjpe_mm: s.w_mpjpe_mm,
        wa_mpjpe_mm: s.wa_mpjpe_mm,
        accel_err_m_s2: s.accel_err_m_s2,
        mrrpe_mm: s.mrrpe_mm,
        clips: s.n_clips,
    }
}

/// `metrics.json`: `methods` under the `paper` protocol, then every protocol, per hand too.
pub fn metrics_json(results: &[MethodResult], note: &str) -> serde_json::Value {
    let at = |k: usize| -> serde_json::Map<String, serde_json::Value> {
        results
            .iter()
            .map(|r| (r.name.clone(), serde_json::json!(method_json(&r.both[k]))))
            .collect()
    };
    let per_hand = |k: usize| -> serde_json::Value {
        results
            .iter()
            .map(|r| {
                (
                    r.name.clone(),
                    serde_json::json!({"left": method_json(&r.per_hand[0][k]), "right": method_json(&r.per_hand[1][k])}),
                )
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    let stratified = |k: usize| -> serde_json::Value {
        results
            .iter()
            .map(|r| {
                let bins: Vec<serde_json::Value> = MISSING_BINS
                    .iter()
                    .zip(&r.stratified[k])
                    .map(|((lo, hi), (v, n))| {
                        serde_json::json!({"missing_from": lo, "missing_to": hi.min(1.0), "w_mpjpe_mm": v, "hands": n})
                    })
                    .collect();
                (r.name.clone(), serde_json::Value::from(bins))
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    // The method against the no-learning pipeline (null where either is missing).
    let gain_json = |k: usize| {
        gain(results, k).map(|[pa, w, wa, acc]| {
            serde_json::json!({
                "method": GAIN.0, "against": GAIN.1,
                "pa_mpjpe": pa, "w_mpjpe": w, "wa_mpjpe": wa, "accel_err": acc,
            })
        })
    };
    let protocols: serde_json::Map<_, _> = Protocol::ALL
        .iter()
        .enumerate()
        .map(|(k, p)| {
            (
                p.name().to_string(),
                serde_json::json!({
                    "methods": at(k),
                    "per_hand": per_hand(k),
                    "stratified_by_missing": stratified(k),
                    "gain_over_no_learning_pct": gain_json(k),
                }),
            )
        })
        .collect();
    let by_gap: serde_json::Map<_, _> = results
        .iter()
        .map(|r| {
            let bins: Vec<serde_json::Value> = r
                .by_gap
                .iter()
                .enumerate()
                .map(|(i, (v, n))| match i.checked_sub(1).map(|b| GAP_BINS[b]) {
                    None => serde_json::json!({"frames": "detected", "w_mpjpe_mm": v, "count": n}),
                    Some((lo, hi)) => serde_json::json!({
                        "frames": "gap", "gap_from": lo, "gap_to": (hi < usize::MAX).then_some(hi),
                        "w_mpjpe_mm": v, "count": n
                    }),
                })
                .collect();
            (r.name.clone(), serde_json::Value::from(bins))
        })
        .collect();
    let by_ray: serde_json::Map<_, _> = results
        .iter()
        .map(|r| {
            let part = |k: &RaySplit| {
                let (along, across) = k.rms_mm().unzip();
                serde_json::json!({"along_rms_mm": along, "across_rms_mm": across, "frames": k.frames})
            };
            let v = serde_json::json!({"detected": part(&r.by_ray[0]), "gaps": part(&r.by_ray[1])});
            (r.name.clone(), v)
        })
        .collect();
    let by_quality: serde_json::Map<_, _> = results
        .iter()
        .filter(|r| has_quality_bins(r))
        .map(|r| {
            let part = |c: usize, error: &str| -> Vec<serde_json::Value> {
                r.by_quality[c]
                    .iter()
                    .zip(QUALITY_BINS)
                    .map(|((v, n), (lo, hi))| {
                        serde_json::json!({"q_from": lo, "q_to": hi.min(1.0), error: v, "count": n})
                    })
                    .collect()
            };
            let v = serde_json::json!({
                "wrist": part(0, "wa_mpjpe_mm"),
                "fingers": part(1, "pa_mpjpe_mm"),
            });
            (r.name.clone(), v)
        })
        .collect();
    let mut doc = serde_json::json!({
        "note": note,
        "protocol": Protocol::ALL[0].name(),
        "methods": at(0),
        "protocols": protocols,
        "w_by_gap_length": by_gap,
        "wrist_error_by_ray": by_ray,
    });
    if !by_quality.is_empty() {
        doc["error_by_quality"] = by_quality.into();
    }
    doc
}

/// Whether a method was scored by predicted quality (the run has a quality stream).
fn has_quality_bins(r: &MethodResult) -> bool {
    r.by_quality.iter().flatten().any(|(_, n)| *n > 0)
}

/// What a summary's `n` counts under `protocol`: (clip, hand) entries under `paper` and
/// `release`, which average per hand, and hand-frames under `hawor`, which weights every frame.
pub fn count_label(protocol: Protocol) -> &'static str {
    match protocol {
        Protocol::Hawor => "hand-frames",
        Protocol::Paper | Protocol::Release => "hands",
    }
}

/// The summary table, one section per protocol, in the paper's column order, with each hand's
/// table and the W-MPJPE stratified by the fraction of frames a hand is missing.
pub fn report(title: &str, preamble: &str, results: &[MethodResult]) -> String {
    let mut s = String::new();
    let f = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.1}"));
    let _ = writeln!(s, "# {title}\n\n{preamble}\n");
    for (k, p) in Protocol::ALL.iter().enumerate() {
        let _ = writeln!(s, "## protocol `{}`\n", p.name());
        let _ = writeln!(
            s,
            "| method | PA-MPJPE (mm) | W-MPJPE (mm) | WA-MPJPE (mm) | AccEr (m/s²) | MRRPE (mm) | clips |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|");
        // PA, W, WA, AccEr: the columns both tables share.
        let cells = |m: &Summary| {
            [m.pa_mpjpe_mm, m.w_mpjpe_mm, m.wa_mpjpe_mm, m.accel_err_m_s2]
                .map(f)
                .join(" | ")
        };
        for r in results {
            let m = &r.both[k];
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                r.name,
                cells(m),
                f(m.mrrpe_mm),
                m.n_clips
            );
        }
        if let Some(g) = gain(results, k) {
            let pct = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:+.1} %"));
            let _ = writeln!(
                s,
                "\n`{}` against the no-learning pipeline `{}` (the interpolated observation \
                 through the same output stage, no network): PA {}, W {}, WA {}, AccEr {} \
                 (negative: lower error).",
                GAIN.0,
                GAIN.1,
                pct(g[0]),
                pct(g[1]),
                pct(g[2]),
                pct(g[3])
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "Per hand:\n\n| method | hand | PA-MPJPE (mm) | W-MPJPE (mm) | WA-MPJPE (mm) | AccEr (m/s²) | {} |\n|---|---|---:|---:|---:|---:|---:|",
            count_label(*p)
        );
        for r in results {
            for (hand, m) in ["left", "right"].iter().zip(&r.per_hand) {
                let m = &m[k];
                let _ = writeln!(s, "| {} | {hand} | {} | {} |", r.name, cells(m), m.n);
            }
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "W-MPJPE (mm) by the fraction of frames a hand is missing (paper Fig. 4a; hands in the bin):\n"
        );
        let head: Vec<String> = MISSING_BINS
            .iter()
            .map(|(lo, hi)| format!("{:.0}–{:.0} %", lo * 100.0, hi.min(1.0) * 100.0))
            .collect();
        let _ = writeln!(s, "| method | {} |", head.join(" | "));
        let _ = writeln!(s, "|---|{}", "---:|".repeat(head.len()));
        for r in results {
            let cells: Vec<String> = r.stratified[k]
                .iter()
                .map(|(v, n)| format!("{} ({n})", f(*v)))
                .collect();
            let _ = writeln!(s, "| {} | {} |", r.name, cells.join(" | "));
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "Figures: [bars.svg](bars.svg) (every method under the `paper` protocol), \
         [stratified.svg](stratified.svg) (W-MPJPE by the fraction of frames a hand is missing), \
         [trajectory.svg](trajectory.svg) (the first clip's left wrist, top-down); a PNG beside \
         each, for viewers that show no SVG.\n"
    );
    let _ = writeln!(
        s,
        "## Per-frame W-MPJPE by frame kind\n\nThe mean per-frame joint error (mm, no alignment, as `release` W) on detected frames and inside detection gaps by the gap's length; frames in brackets:\n"
    );
    let head: Vec<String> = GAP_BINS
        .iter()
        .map(|&(lo, hi)| match hi {
            usize::MAX => format!("gaps of ≥ {lo}"),
            _ => format!("gaps of {lo}–{hi}"),
        })
        .collect();
    let _ = writeln!(s, "| method | detected | {} |", head.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(head.len() + 1));
    for r in results {
        let cells: Vec<String> = r
            .by_gap
            .iter()
            .map(|(v, n)| format!("{} ({n})", f(*v)))
            .collect();
        let _ = writeln!(s, "| {} | {} |", r.name, cells.join(" | "));
    }
    let _ = writeln!(
        s,
        "\n## Wrist error along the viewing ray and across it\n\nThe root-mean-square wrist error (mm, no alignment), split along the ray from the camera centre to the true wrist and across it; a monocular estimator's depth error lies along the ray, a drifting camera track adds error in every direction; frames in brackets:\n"
    );
    let _ = writeln!(
        s,
        "| method | detected: along | detected: across | gaps: along | gaps: across |\n|---|---:|---:|---:|---:|"
    );
    for r in results {
        let cells: Vec<String> = r
            .by_ray
            .iter()
            .flat_map(|k| {
                let (a, c) = k.rms_mm().unzip();
                [format!("{} ({})", f(a), k.frames), f(c)]
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", r.name, cells.join(" | "));
    }
    if results.iter().any(has_quality_bins) {
        let _ = writeln!(
            s,
            "\n## Error by predicted quality\n\nOn detected frames, by the quality network's q̂ of each component: the wrist's per-frame `release` WA (joints relative to the wrist, in the world's orientation, mm) by q̂_W, the fingers' per-frame PA (mm) by q̂_F. Every method is binned by the same q̂, so a row against the no-learning pipeline's says whether what the sampler regenerates beats the observation it was given; frames in brackets:\n"
        );
        let head: Vec<String> = ["wrist", "fingers"]
            .iter()
            .flat_map(|c| {
                QUALITY_BINS.iter().map(move |&(lo, hi)| match hi >= 1.0 {
                    true => format!("{c}: q̂ ≥ {lo}"),
                    false => format!("{c}: {lo}–{hi}"),
                })
            })
            .collect();
        let _ = writeln!(s, "| method | {} |", head.join(" | "));
        let _ = writeln!(s, "|---|{}", "---:|".repeat(head.len()));
        for r in results.iter().filter(|r| has_quality_bins(r)) {
            let cells: Vec<String> = r
                .by_quality
                .iter()
                .flatten()
                .map(|(v, n)| format!("{} ({n})", f(*v)))
                .collect();
            let _ = writeln!(s, "| {} | {} |", r.name, cells.join(" | "));
        }
    }
    s
}
