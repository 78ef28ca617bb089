//! `train`: fits both networks from the streams — the world observations (with their GT) of
//! every clip, collected to the end of the stream — in the paper's order: the quality network on
//! GT errors of 𝒜-augmented observations, then the denoiser on the frozen network's q̂. Same
//! options, checkpoints and `--resume` as `stablehand train`.

use super::convert::{add_confidence, optional_input, take_observations, world_clip_of_world_rows};
use crate::training::{Opts, fit};
use anyhow::Result;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::WorldObservation;
use std::process::ExitCode;

/// The training node: fits the quality network, then the denoiser, from the world stream it
/// reads (ground truth included); checkpoints and resumes like `stablehand train`.
#[derive(clap::Parser)]
pub struct Args {
    #[command(flatten)]
    opts: Opts,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut obs = optional_input(&mut ctx, "obs")?;
    let (mut clips, mut failures) = (Vec::new(), Vec::new());
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        let obs_rows = take_observations(&mut obs, &clip)?;
        match world_clip_of_world_rows(&clip, &rows) {
            Ok(mut w) if w.gt_valid.iter().any(|v| v[0] || v[1]) => {
                add_confidence(&mut w, obs_rows.as_deref());
                clips.push(w)
            }
            Ok(_) => failures.push(format!("clip '{clip}': no ground truth to train on")),
            Err(e) => failures.push(e),
        }
    }
    drop((input, obs));
    for f in &failures {
        eprintln!("{}: skipping: {f}", ctx.id());
    }
    eprintln!("{}: {} clip(s) received", ctx.id(), clips.len());
    fit(&a.opts, clips, "input 'world'", failures)
}
