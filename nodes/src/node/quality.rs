//! `quality`: the quality network → ê, q̂ per frame (σ from the weights' `calibration.json`, else
//! the σ̂ recorded at training; δ overrides). With `--weights none` it emits the detection mask
//! as q (the binary-q ablation), ê = 0; a weights path that holds no trained pair is an error.
//!
//! Input `obs` (optional) brings the estimator's confidence to the network (`evidence`).
//!
//! With `--release DIR` it runs the authors' released QN instead (`release::clip`): inputs
//! `world` and `obs` (the camera-frame proposals, confidences and depth cues the released QN
//! reads), q = exp(−max(expm1(o), 0)/σ) with the release's fixed σ, no override.

use super::Skipped;
use super::convert::{
    add_confidence, optional_input, release_clip, take_observations, world_clip_of_world_rows,
};
use crate::weights::WeightsArg;
use anyhow::Result;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::{Observation, QualityRow, WorldObservation};
use std::path::PathBuf;
use std::process::ExitCode;

/// The quality network: the predicted error ê and quality q̂ ∈ [0, 1]⁴ per frame (wrist and
/// fingers of each hand) from the world observations (`world`, `obs` in; `q` out).
#[derive(clap::Parser)]
pub struct Args {
    /// Trained weights (`qn/`, `dit/` as `stablehand train` writes them; default: the embedded
    /// pair), or `none` for a graph that runs the baselines only. A path that holds no trained
    /// pair is an error.
    #[arg(long, default_value = crate::weights::DEFAULT)]
    weights: WeightsArg,
    /// A released DiT checkpoint directory (`save/dit_hot3d/`: model.pt, args.json, mean.pt,
    /// std.pt); its QN is `../qn/model.pt` unless `--release-qn` names it.
    #[arg(long)]
    release: Option<PathBuf>,
    /// The released QN checkpoint (`save/qn/model.pt`).
    #[arg(long, requires = "release")]
    release_qn: Option<PathBuf>,
    /// σ of the released QN: hot3d, arctic, W,F in mm, or auto (the checkpoint's benchmark,
    /// from `gravity_canonical`; the default).
    #[arg(long, requires = "release", default_value = "auto")]
    sigma: crate::release::ReleaseSigma,
}

/// The release path: the released QN on the observation stream's camera-frame proposals.
fn run_release(a: &Args, dir: &std::path::Path) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut world = ctx.input("world")?;
    let mut obs = ctx.input("obs")?;
    let mut out = ctx.output("q")?;
    let opts = crate::release::LoadOptions::quality(a.release_qn.as_deref(), a.sigma);
    let model = crate::release::load_model(dir, &opts, &candle_core::Device::Cpu)?;
    let release = model.release();
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = world.next_clip_rows::<WorldObservation>()? {
        let obs_rows = obs
            .take_clip_rows::<Observation>(&clip)?
            .unwrap_or_default();
        let result = release_clip(&clip, &obs_rows, &rows).and_then(|c| {
            release
                .quality(&c)
                .map_err(|e| format!("clip '{clip}': {e}"))
        });
        let (errors, quality) = match result {
            Ok(r) => r,
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        let rows: Vec<QualityRow> = (0..rows.len())
            .map(|t| QualityRow {
                clip_id: clip.clone(),
                frame: t as u32,
                error_mm: errors[t],
                quality: quality[t],
            })
            .collect();
        out.send_rows(&rows)?;
        out.end_clip(&clip)?;
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}

/// Before the graph starts: the weights are there (the release path checks its own).
pub fn preflight(a: &Args) -> Result<()> {
    if a.release.is_none() {
        a.weights.checked()?;
    }
    Ok(())
}

pub fn run(a: Args) -> Result<ExitCode> {
    if let Some(dir) = &a.release {
        return run_release(&a, dir);
    }
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut obs = optional_input(&mut ctx, "obs")?;
    let mut out = ctx.output("q")?;
    let trained = a.weights.open(ctx.id())?;
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        let obs_rows = take_observations(&mut obs, &clip)?;
        let w = match world_clip_of_world_rows(&clip, &rows) {
            Ok(mut w) => {
                add_confidence(&mut w, obs_rows.as_deref());
                w
            }
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        let (errors, quality) = match &trained {
            Some(t) => t.pipeline(0, 1.0).quality(&w)?,
            None => (
                vec![[0.0; 4]; w.frames()],
                w.detected
                    .iter()
                    .map(stablehand_quality::binary_quality)
                    .collect(),
            ),
        };
        let rows: Vec<QualityRow> = (0..w.frames())
            .map(|t| QualityRow {
                clip_id: clip.clone(),
                frame: t as u32,
                error_mm: errors[t].map(|x| x as f32),
                quality: quality[t].map(|x| x as f32),
            })
            .collect();
        out.send_rows(&rows)?;
        out.end_clip(&clip)?;
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
