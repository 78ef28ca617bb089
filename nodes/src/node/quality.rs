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

/// ê (mm) and q̂ per frame of one clip, or why the clip is skipped.
type Scored = Result<(Vec<[f32; 4]>, Vec<[f32; 4]>), String>;

/// The node's loop, the same for both paths: each clip of `world`, with its `obs` rows where
/// that input is wired, scored by `score` and sent as quality rows; a clip `score` cannot score
/// is reported and skipped, an `Err` of `score` ends the node.
fn serve(
    mut ctx: NodeContext,
    mut score: impl FnMut(&str, &[WorldObservation], Option<&[Observation]>) -> Result<Scored>,
) -> Result<ExitCode> {
    let mut world = ctx.input("world")?;
    let mut obs = optional_input(&mut ctx, "obs")?;
    let mut out = ctx.output("q")?;
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = world.next_clip_rows::<WorldObservation>()? {
        let obs_rows = take_observations(&mut obs, &clip)?;
        let (errors, quality) = match score(&clip, &rows, obs_rows.as_deref())? {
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
    let ctx = NodeContext::from_env()?;
    if let Some(dir) = &a.release {
        // The released QN on the observation stream's camera-frame proposals.
        anyhow::ensure!(
            ctx.input_names().iter().any(|n| n == "obs"),
            "{}: --release reads the `obs` input (the camera-frame proposals)",
            ctx.id()
        );
        let opts = crate::release::LoadOptions::quality(a.release_qn.as_deref(), a.sigma);
        let model = crate::release::load_model(dir, &opts, &candle_core::Device::Cpu)?;
        let release = model.release();
        return serve(ctx, |clip, rows, obs| {
            Ok(
                release_clip(clip, obs.unwrap_or_default(), rows).and_then(|c| {
                    release
                        .quality(&c)
                        .map_err(|e| format!("clip '{clip}': {e}"))
                }),
            )
        });
    }
    let trained = a.weights.open(ctx.id())?;
    serve(ctx, |clip, rows, obs| {
        let mut w = match world_clip_of_world_rows(clip, rows) {
            Ok(w) => w,
            Err(e) => return Ok(Err(e)),
        };
        add_confidence(&mut w, obs);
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
        let f32s = |v: Vec<[f64; 4]>| v.into_iter().map(|x| x.map(|y| y as f32)).collect();
        Ok(Ok((f32s(errors), f32s(quality))))
    })
}
