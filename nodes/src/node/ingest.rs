//! `ingest`: stream clips as observation frames — from a directory of clip files, the
//! StableHand release caches (`--release`), or a freshly generated synthetic corpus. Each clip is sent in chunks of `--chunk` frames, then its
//! end-of-clip marker; a malformed clip file is reported and skipped.

use super::Skipped;
use super::convert::observations;
use anyhow::Result;
use stablehand_data::ClipFile;
use stablehand_graph::node::NodeContext;
use stablehand_synth::SynthConfig;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Parser)]
pub struct Args {
    /// A directory of clip files (`*.npz`, as written by `stablehand synth`).
    #[arg(long, conflicts_with = "synth")]
    clips: Option<PathBuf>,
    /// Generate this many synthetic clips instead.
    #[arg(long, conflicts_with = "release")]
    synth: Option<usize>,
    /// A release data directory: `<DIR>/clips_gt/<clip>.npz` (GT and camera), proposals from
    /// `<DIR>/wilor/<clip>.npz` (or `--wilor`) where present.
    #[arg(long, conflicts_with = "clips")]
    release: Option<PathBuf>,
    /// The WiLoR proposal cache directory of `--release` (default `<DIR>/wilor`).
    #[arg(long, requires = "release")]
    wilor: Option<PathBuf>,
    /// Seed of the synthetic corpus.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Frames per message (0: a whole clip per message).
    #[arg(long, default_value_t = 0)]
    chunk: usize,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let ctx = NodeContext::from_env()?;
    let mut out = ctx.output("obs")?;
    let mut skipped = Skipped::default();
    let mut send = |c: &ClipFile| -> Result<()> {
        let rows = observations(c);
        let chunk = if a.chunk == 0 {
            rows.len().max(1)
        } else {
            a.chunk
        };
        for part in rows.chunks(chunk) {
            out.send_rows(part)?;
        }
        out.end_clip(&c.clip_id)?;
        Ok(())
    };
    let mut n = 0;
    match (&a.clips, a.synth) {
        (None, None) if a.release.is_some() => {
            let dir = a.release.as_ref().expect("checked");
            let wilor = a.wilor.clone().unwrap_or_else(|| dir.join("wilor"));
            for p in crate::clips::npz_paths(&dir.join("clips_gt"))? {
                let proposals = p.file_name().map(|f| wilor.join(f)).filter(|w| w.exists());
                match stablehand_data::official::read_release_clip(&p, proposals.as_deref()) {
                    Ok(c) => {
                        send(&c)?;
                        n += 1;
                    }
                    Err(e) => skipped.report(ctx.id(), e),
                }
            }
        }
        (Some(dir), _) => {
            for p in crate::clips::npz_paths(dir)? {
                match ClipFile::read(&p) {
                    Ok(c) => {
                        send(&c)?;
                        n += 1;
                    }
                    Err(e) => skipped.report(ctx.id(), e),
                }
            }
        }
        (None, Some(count)) => {
            let cfg = SynthConfig {
                seed: a.seed,
                ..SynthConfig::default()
            };
            for i in 0..count {
                let clip = stablehand_synth::generate_clip(&cfg, i);
                send(&ClipFile::from_synth(&clip))?;
                n += 1;
            }
        }
        (None, None) => anyhow::bail!("ingest: give --clips DIR, --release DIR or --synth N"),
    }
    out.end()?;
    eprintln!("{}: sent {n} clip(s) in {} message(s)", ctx.id(), out.sent);
    Ok(skipped.exit(ctx.id()))
}
