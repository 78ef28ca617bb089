//! `stablehand train`: fit both networks from a directory of clips (`crate::training`).

use crate::clips::{read_dir, world_clip_of_file};
use crate::training::{Opts, fit};
use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Directory of clip files (`stablehand synth` output, or any source in the clip format).
    #[arg(long)]
    pub clips: PathBuf,
    #[command(flatten)]
    pub opts: Opts,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let loaded = read_dir(&a.clips)?;
    let mut failures = loaded.failures;
    let mut clips = Vec::new();
    for c in &loaded.clips {
        match world_clip_of_file(c) {
            Ok(w) => clips.push(w),
            Err(e) => {
                eprintln!("skipping clip: {e}");
                failures.push(e);
            }
        }
    }
    fit(&a.opts, clips, &a.clips.display().to_string(), failures)
}
