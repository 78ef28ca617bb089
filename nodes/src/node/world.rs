//! `world`: camera-frame proposals → the world frame with the camera track (ȳ, δ, g), per clip.

use super::Skipped;
use super::convert::{world_clip, world_rows};
use anyhow::Result;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::Observation;
use std::process::ExitCode;

#[derive(clap::Parser)]
pub struct Args {}

pub fn run(_: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("obs")?;
    let mut out = ctx.output("world")?;
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<Observation>()? {
        match world_clip(&clip, &rows) {
            Ok(w) => {
                out.send_rows(&world_rows(&w))?;
                out.end_clip(&clip)?;
            }
            Err(e) => skipped.report(ctx.id(), e),
        }
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
