//! `baseline`: SLAM projection — observations in the world frame, no prior, gaps held or
//! linearly interpolated (paper Table 1).

use super::Skipped;
use super::convert::{motion_rows, world_clip_of_world_rows};
use crate::eval::{slam_projection, smoothed};
use anyhow::Result;
use stablehand_geometry::world::GapFill;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::WorldObservation;
use std::process::ExitCode;

#[derive(Clone, Copy, clap::ValueEnum)]
enum Fill {
    Hold,
    Interp,
}

#[derive(clap::Parser)]
pub struct Args {
    /// The frame gaps are held or interpolated in: `world` (the paper's baseline), `translation`
    /// (the hand keeps its offset from the moving camera centre), `camera` (its pose relative to
    /// the camera), `walk` (the translation, turned with a walking wearer's heading).
    #[arg(long, value_enum, default_value = "world")]
    carry: super::CarryArg,
    /// How gaps (undetected frames) are filled.
    #[arg(long, value_enum, default_value = "hold")]
    fill: Fill,
    /// Method name on the motion rows (default: `slam_projection`, `slam_projection_interp`).
    #[arg(long)]
    method: Option<String>,
    /// Smooth the output in time with this cutoff in Hz (`geometry::smooth`, as the sampler's
    /// `--smooth-hz`); 0, the default, is the paper's baseline.
    #[arg(long, default_value_t = 0.0)]
    smooth_hz: f64,
    /// The clips' frame rate, for `--smooth-hz` and the `walk` gap frame.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut out = ctx.output("motion")?;
    let (fill, default) = match a.fill {
        Fill::Hold => (GapFill::Hold, "slam_projection"),
        Fill::Interp => (GapFill::Interpolate, "slam_projection_interp"),
    };
    let method = a.method.unwrap_or_else(|| default.to_string());
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        match world_clip_of_world_rows(&clip, &rows) {
            Ok(w) => {
                out.send_rows(&motion_rows(
                    &clip,
                    &method,
                    &smoothed(
                        slam_projection(&w, fill, a.carry.for_clip(a.fps, &rows)),
                        a.smooth_hz,
                        a.fps,
                    ),
                ))?;
                out.end_clip(&clip)?;
            }
            Err(e) => skipped.report(ctx.id(), e),
        }
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
