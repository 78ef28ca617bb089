//! `baseline`: SLAM projection — observations in the world frame, no prior, gaps held or
//! linearly interpolated (paper Table 1); with `--output-stage true`, the no-learning pipeline:
//! the interpolated observation through the sampler's output stage (`OutputStage::filter`),
//! the strongest method here without a network, which every report puts first.

use super::Skipped;
use super::convert::{motion_rows, world_clip_of_world_rows};
use crate::eval::{slam_projection, smoothed};
use anyhow::{Result, bail};
use stablehand_geometry::world::GapFill;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::WorldObservation;
use std::process::ExitCode;

#[derive(Clone, Copy, clap::ValueEnum)]
enum Fill {
    Hold,
    Interp,
}

/// A method without the networks (`world` in, `motion` out): SLAM projection with gaps held or
/// interpolated, or with `--output-stage true` the no-learning pipeline.
#[derive(clap::Parser)]
pub struct Args {
    /// How gaps (undetected frames) are filled: `hold` by default; the output stage
    /// interpolates.
    #[arg(long, value_enum)]
    fill: Option<Fill>,
    /// Method name on the motion rows (default: `slam_projection`, `slam_projection_interp`;
    /// `no_learning` with `--output-stage true`).
    #[arg(long)]
    method: Option<String>,
    #[command(flatten)]
    stage: super::output_stage::StageArgs,
}

/// The method name of the no-learning pipeline.
pub const NO_LEARNING: &str = "no_learning";

/// The method name of SLAM projection with gaps held; every SLAM-projection variant's name
/// (`slam_projection_interp`, the ablations' `--method`) starts with it.
pub const SLAM_PROJECTION: &str = "slam_projection";

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut out = ctx.output("motion")?;
    a.stage.check()?;
    let on = a.stage.output_stage.unwrap_or(false);
    let (fill, default) = match (a.fill, on) {
        (Some(Fill::Hold), true) => {
            bail!("--output-stage interpolates across gaps: drop --fill hold")
        }
        (_, true) => (GapFill::Interpolate, NO_LEARNING),
        (None | Some(Fill::Hold), false) => (GapFill::Hold, SLAM_PROJECTION),
        (Some(Fill::Interp), false) => (GapFill::Interpolate, "slam_projection_interp"),
    };
    let method = a.method.unwrap_or_else(|| default.to_string());
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        let w = match world_clip_of_world_rows(&clip, &rows) {
            Ok(w) => w,
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        let pred = if on {
            a.stage.stage(true, &rows).filter(&w)
        } else {
            smoothed(
                slam_projection(&w, fill, a.stage.carry(false, &rows)),
                a.stage.smooth_hz(false),
                a.stage.fps,
            )
        };
        out.send_rows(&motion_rows(&clip, &method, &pred))?;
        out.end_clip(&clip)?;
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
