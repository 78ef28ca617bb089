//! `calibrate`: the deployment bandwidth of q̂ = exp(−ê/σ) for a trained pair, chosen on clips
//! with ground truth by the joint-position metric — the selection rule of the paper's bandwidth
//! sweep (supplement, "Sensitivity to the RBF bandwidth σ": select σ on W-MPJPE, report AccEr
//! beside it). The sweep starts from the σ̂ = p80(ê)/ln 10 recorded with the weights (eq.
//! deploy_sigma) and scales its wrist bandwidth by each of `--scales` (the fingers keep σ̂_F);
//! every clip is solved at each bandwidth and scored under `--protocol` (`paper` by default; the
//! protocol the calibrated pair will be judged by, e.g. `release` for release caches). The best goes to
//! `calibration.json` beside the weights, written atomically; the quality and sampler nodes use
//! it in place of σ̂ from then on. Calibrate on clips that are not the evaluation set. The solve
//! is the sampler's default (start noise temperature 0).

use super::convert::{add_confidence, optional_input, take_observations, world_clip_of_world_rows};
use crate::eval::{from_states, score};
use crate::progress::bar;
use crate::weights::{CALIBRATION, Calibration, SweepPoint, load, resolve};
use anyhow::{Result, bail};
use stablehand_graph::node::NodeContext;
use stablehand_metrics::{Protocol, aggregate};
use stablehand_nets::clip::WorldClip;
use stablehand_quality::{Sigma, predicted_quality, select_bandwidth};
use stablehand_schemas::rows::WorldObservation;
use std::path::PathBuf;
use std::process::ExitCode;

/// Chooses the deployment bandwidth σ of a trained pair on clips with ground truth (the
/// paper's bandwidth sweep, selected on W-MPJPE) and writes it to the weights' calibration.
#[derive(clap::Parser)]
pub struct Args {
    /// Trained weights (`qn/`, `dit/`); `calibration.json` is written here.
    #[arg(long, default_value = crate::weights::DEFAULT)]
    weights: PathBuf,
    /// Multiples of σ̂_W to try.
    #[arg(long, value_delimiter = ',', default_value = "1,1.5,2,3,4,6,8")]
    scales: Vec<f64>,
    /// Where W-MPJPE is flat, take the smallest bandwidth within this fraction of the best
    /// (closest to the paper's σ̂, and smoother: AccEr grows with σ).
    #[arg(long, default_value_t = 0.01)]
    tolerance: f64,
    /// ODE steps of the sampler (as it will run).
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Frame rate of the clips (for AccEr).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// The metrics protocol W-MPJPE is selected under (paper, release, hawor): the one the
    /// calibrated pair will be judged by.
    #[arg(long, default_value = "paper")]
    protocol: Protocol,
}

/// Solve every clip with q̂ under `sigma` (ê given per clip) and score under `protocol`.
fn sweep_point(
    p: &stablehand_nets::infer::Pipeline,
    clips: &[(WorldClip, Vec<[f64; 4]>)],
    sigma: &Sigma,
    (protocol, fps): (Protocol, f64),
    progress: &indicatif::ProgressBar,
) -> Result<stablehand_metrics::Summary> {
    let mut scored = Vec::with_capacity(clips.len());
    for (w, errors) in clips {
        let q: Vec<[f64; 4]> = errors
            .iter()
            .zip(&w.detected)
            .map(|(e, d)| predicted_quality(e, d, sigma))
            .collect();
        let pred = from_states(&p.solve(w, &q, 0)?);
        scored.push(score(w, &pred, protocol, fps));
        progress.inc(1);
    }
    Ok(aggregate(protocol, &scored, &[0, 1]))
}

pub fn run(a: Args) -> Result<ExitCode> {
    if !(a.tolerance.is_finite() && a.tolerance >= 0.0) {
        bail!("--tolerance: a fraction ≥ 0, e.g. 0.01");
    }
    if a.scales.is_empty() || a.scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        bail!("--scales: positive multiples of σ̂_W, e.g. 1,2,4");
    }
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut obs = optional_input(&mut ctx, "obs")?;
    let dir = resolve(&a.weights);
    let trained = load(&dir)?;
    let p = trained.pipeline(a.steps, 0.0);
    let mut clips = Vec::new();
    let mut skipped = super::Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        let obs_rows = take_observations(&mut obs, &clip)?;
        match world_clip_of_world_rows(&clip, &rows) {
            Ok(mut w) if w.gt_valid.iter().any(|v| v[0] || v[1]) => {
                add_confidence(&mut w, obs_rows.as_deref());
                let (errors, _) = p.quality(&w)?;
                clips.push((w, errors));
            }
            Ok(_) => skipped.report(ctx.id(), format!("clip '{clip}': no ground truth")),
            Err(e) => skipped.report(ctx.id(), e),
        }
    }
    drop((input, obs));
    if clips.is_empty() {
        bail!("{}: no clips with ground truth to calibrate on", ctx.id());
    }

    let sigma_hat = trained.sigma_hat;
    let progress = bar(a.scales.len() * clips.len(), "calibrate");
    let mut sweep = Vec::new();
    for &k in &a.scales {
        let sigma = Sigma {
            wrist_mm: k * sigma_hat.wrist_mm,
            ..sigma_hat
        };
        progress.set_message(format!("σ_W = {:.1} mm", sigma.wrist_mm));
        let s = sweep_point(&p, &clips, &sigma, (a.protocol, a.fps), &progress)?;
        sweep.push(SweepPoint {
            wrist_scale: k,
            sigma_wrist_mm: sigma.wrist_mm,
            pa_mpjpe_mm: s.pa_mpjpe_mm,
            w_mpjpe_mm: s.w_mpjpe_mm,
            wa_mpjpe_mm: s.wa_mpjpe_mm,
            accel_err_m_s2: s.accel_err_m_s2,
        });
    }
    progress.finish_and_clear();

    let points: Vec<_> = sweep
        .iter()
        .map(|s| (s.wrist_scale, s.w_mpjpe_mm))
        .collect();
    let Some(best) = select_bandwidth(&points, a.tolerance).map(|i| sweep[i].clone()) else {
        bail!(
            "{}: no W-MPJPE on any clip (no valid ground truth)",
            ctx.id()
        );
    };
    let fmt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.1}"));
    println!("`{}` protocol:", a.protocol.name());
    println!("| σ_W / σ̂_W | σ_W (mm) | PA | W | WA | AccEr |");
    println!("|---:|---:|---:|---:|---:|---:|");
    for s in &sweep {
        println!(
            "| {}{} | {:.1} | {} | {} | {} | {} |",
            s.wrist_scale,
            if s.wrist_scale == best.wrist_scale {
                " ←"
            } else {
                ""
            },
            s.sigma_wrist_mm,
            fmt(s.pa_mpjpe_mm),
            fmt(s.w_mpjpe_mm),
            fmt(s.wa_mpjpe_mm),
            fmt(s.accel_err_m_s2),
        );
    }
    let calibration = Calibration {
        sigma: Sigma {
            wrist_mm: best.sigma_wrist_mm,
            ..sigma_hat
        },
        sigma_hat,
        wrist_scale: best.wrist_scale,
        selected_by: format!(
            "w_mpjpe_mm ({} protocol): the smallest σ_W within {} % of the lowest",
            a.protocol.name(),
            100.0 * a.tolerance
        ),
        clips: clips.iter().map(|(w, _)| w.id.clone()).collect(),
        sweep,
    };
    let path = dir.join(CALIBRATION);
    stablehand_data::write_atomic(&path, &serde_json::to_vec_pretty(&calibration)?)?;
    eprintln!(
        "{}: σ_W = {:.1} mm ({}× σ̂_W) on {} clip(s) → {}",
        ctx.id(),
        calibration.sigma.wrist_mm,
        best.wrist_scale,
        calibration.clips.len(),
        path.display()
    );
    Ok(skipped.exit(ctx.id()))
}
