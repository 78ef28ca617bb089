//! `stablehand demo`: the embedded-default job until the streaming pipeline lands — a
//! synthetic evaluation set, the SLAM-projection baseline on it, and every metric under every
//! protocol, written to `out/demo/`.

use crate::cmd::synth::write_corpus;
use crate::cmd::weights::Trained;
use crate::progress::bar;
use anyhow::Result;
use stablehand_geometry::skeleton::{NUM_JOINTS, OpenSkeleton, Side};
use stablehand_geometry::world::{GapFill, fill_gaps, lift_to_world};
use stablehand_geometry::{HandModel, HandPose, HandState, Vec3};
use stablehand_metrics::{ClipMetrics, JointTrack, Protocol, Summary, aggregate, evaluate_clip};
use stablehand_nets::infer::Pipeline;
use stablehand_synth::{Clip, CorpusStats, SynthConfig};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Number of synthetic evaluation clips.
    #[arg(long, default_value_t = 24)]
    pub clips: usize,
    /// Corpus seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Trained weights (`qn/`, `dit/`); the embedded default when present.
    #[arg(long, default_value = "data/weights/small")]
    pub weights: PathBuf,
    /// ODE steps of the sampler.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
}

/// Which q drives the solve: the quality network's q̂ (the method), or an ablation's.
#[derive(Clone, Copy)]
enum QualitySource {
    Network,
    /// The binary detection flag δ as q (paper Table 3).
    DetectionMask,
}

/// The method: quality network → q̂ → quality-aware solve, per clip (or an ablation's q).
fn stablehand(
    clip: &Clip,
    trained: &Trained,
    steps: usize,
    index: usize,
    source: QualitySource,
) -> Result<Prediction> {
    let file = stablehand_data::ClipFile::from_synth(clip);
    let world = crate::clips::world_clip(&file).map_err(anyhow::Error::msg)?;
    let pipe = Pipeline {
        qn: &trained.qn,
        dit: &trained.dit,
        sigma: trained.sigma,
        norm: &trained.norm,
        window: trained.window,
        steps,
        device: candle_core::Device::Cpu,
    };
    let states = match source {
        QualitySource::Network => pipe.run(&world, 42 + index as u64)?.states,
        QualitySource::DetectionMask => {
            let q: Vec<[f64; 4]> = world
                .detected
                .iter()
                .map(|d| [d[0], d[0], d[1], d[1]].map(|x| f64::from(u8::from(x))))
                .collect();
            pipe.solve(&world, &q, 42 + index as u64)?
        }
    };
    Ok(states
        .iter()
        .map(|x| {
            let (l, r) = stablehand_geometry::state::split_hands(x);
            [Some(l), Some(r)]
        })
        .collect())
}

/// A method: clip index and clip → prediction.
type Method<'a> = Box<dyn Fn(usize, &Clip) -> Result<Prediction> + 'a>;

/// A method's per-frame world-space prediction for both hands, `None` where it has nothing.
type Prediction = Vec<[Option<HandState>; 2]>;

fn slam_projection(clip: &Clip, fill: GapFill) -> Prediction {
    let o = &clip.observations;
    let hands: Vec<Vec<Option<HandState>>> = Side::BOTH
        .iter()
        .map(|s| {
            let h = s.index();
            let obs: Vec<HandState> = o.obs_cam.iter().map(|p| p[h]).collect();
            let det: Vec<bool> = o.detected.iter().map(|d| d[h]).collect();
            let lifted = lift_to_world(&obs, &det, &o.cam_est);
            match fill_gaps(&lifted, fill) {
                Some(filled) => filled.into_iter().map(Some).collect(),
                None => vec![None; clip.frames()],
            }
        })
        .collect();
    (0..clip.frames())
        .map(|t| [hands[0][t], hands[1][t]])
        .collect()
}

fn joints(side: Side, s: &HandState) -> Option<[Vec3; NUM_JOINTS]> {
    let pose = HandPose::from_state(s).ok()?;
    let k = OpenSkeleton.forward(side, &[], &pose).keypoints;
    Some(std::array::from_fn(|i| k[i]))
}

fn score(clip: &Clip, pred: &Prediction, protocol: Protocol) -> ClipMetrics {
    let per_hand: Vec<Option<JointTrack>> = Side::BOTH
        .iter()
        .map(|&side| {
            let h = side.index();
            let mut track = JointTrack::new(NUM_JOINTS);
            for ((gt, p), valid) in clip.gt.iter().zip(pred).zip(&clip.gt_valid) {
                let gt = joints(side, &gt[h])?;
                let pr = p[h].and_then(|s| joints(side, &s));
                // A frame the method cannot predict at all is not scorable for it.
                track.push(&pr.unwrap_or(gt), &gt, valid[h] && pr.is_some());
            }
            Some(track)
        })
        .collect();
    let view = |i: usize| per_hand[i].as_ref().map(JointTrack::view);
    let (l, r) = (view(0), view(1));
    evaluate_clip(protocol, &clip.id, l.as_ref(), r.as_ref(), clip.fps)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let cfg = SynthConfig {
        seed: a.seed,
        ..SynthConfig::default()
    };
    let clips = write_corpus(&cfg, a.clips, &a.out.join("clips"))?;
    let trained = if a.weights.join("dit").exists() {
        Some(crate::cmd::weights::load(&a.weights)?)
    } else {
        eprintln!(
            "no weights at {}: scoring the baselines only",
            a.weights.display()
        );
        None
    };
    let mut methods: Vec<(String, Method)> = vec![
        (
            "slam_projection".into(),
            Box::new(|_, c| Ok(slam_projection(c, GapFill::Hold))),
        ),
        (
            "slam_projection_interp".into(),
            Box::new(|_, c| Ok(slam_projection(c, GapFill::Interpolate))),
        ),
    ];
    if let Some(t) = &trained {
        methods.insert(
            0,
            (
                "stablehand".into(),
                Box::new(move |i, c| stablehand(c, t, a.steps, i, QualitySource::Network)),
            ),
        );
        methods.push((
            "ablation_binary_q".into(),
            Box::new(move |i, c| stablehand(c, t, a.steps, i, QualitySource::DetectionMask)),
        ));
    }
    let pb = bar(methods.len() * clips.len(), "score");
    let mut results: Vec<(String, Vec<Summary>)> = Vec::new();
    for (name, predict) in &methods {
        pb.set_message(name.clone());
        let mut per_protocol: Vec<Vec<ClipMetrics>> = vec![Vec::new(); Protocol::ALL.len()];
        for (i, clip) in clips.iter().enumerate() {
            let pred = predict(i, clip)?;
            for (k, p) in Protocol::ALL.iter().enumerate() {
                per_protocol[k].push(score(clip, &pred, *p));
            }
            pb.inc(1);
        }
        let summaries = Protocol::ALL
            .iter()
            .zip(&per_protocol)
            .map(|(p, c)| aggregate(*p, c, &[0, 1]))
            .collect();
        results.push((name.clone(), summaries));
    }
    pb.finish_and_clear();

    let stats = CorpusStats::compute(&clips);
    let method_json = |i: usize| -> serde_json::Value {
        results
            .iter()
            .map(|(name, s)| {
                let s = &s[i];
                (name.clone(), serde_json::json!({
                    "pa_mpjpe_mm": s.pa_mpjpe_mm, "w_mpjpe_mm": s.w_mpjpe_mm, "wa_mpjpe_mm": s.wa_mpjpe_mm,
                    "accel_err_m_s2": s.accel_err_m_s2, "mrrpe_mm": s.mrrpe_mm,
                }))
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    let protocols: serde_json::Map<_, _> = Protocol::ALL
        .iter()
        .enumerate()
        .map(|(i, p)| {
            (
                p.name().to_string(),
                serde_json::json!({"methods": method_json(i)}),
            )
        })
        .collect();
    let doc = serde_json::json!({
        "note": "synthetic evaluation set generated by `stablehand synth`; these are not benchmark results",
        "protocol": "paper",
        "methods": method_json(0),
        "protocols": protocols,
        "corpus": stats,
    });
    stablehand_data::write_atomic(
        &a.out.join("metrics.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let report = report(&results, &stats);
    stablehand_data::write_atomic(&a.out.join("report.md"), report.as_bytes())?;
    print!("{report}");
    println!(
        "\nwrote {}/{{metrics.json,report.md,clips/}}",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn report(results: &[(String, Vec<Summary>)], stats: &CorpusStats) -> String {
    let mut s = String::new();
    let f = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.1}"));
    let _ = writeln!(s, "# stablehand demo — synthetic evaluation set\n");
    let _ = writeln!(
        s,
        "{} synthetic clips × {} frames (missing: left {:.1} %, right {:.1} %). **Synthetic data: not a benchmark result.**\n",
        stats.clips,
        stats.frames / stats.clips.max(1),
        100.0 * stats.missing_fraction[0],
        100.0 * stats.missing_fraction[1]
    );
    for (i, p) in Protocol::ALL.iter().enumerate() {
        let _ = writeln!(s, "## protocol `{}`\n", p.name());
        let _ = writeln!(
            s,
            "| method | PA-MPJPE (mm) | W-MPJPE (mm) | WA-MPJPE (mm) | AccEr (m/s²) | MRRPE (mm) |"
        );
        let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|");
        for (name, sums) in results {
            let m = &sums[i];
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} |",
                f(m.pa_mpjpe_mm),
                f(m.w_mpjpe_mm),
                f(m.wa_mpjpe_mm),
                f(m.accel_err_m_s2),
                f(m.mrrpe_mm)
            );
        }
        let _ = writeln!(s);
    }
    s
}
