//! `stablehand dataset status DIR --<source> …`: which clips of a corpus (or of one shard of it)
//! the motion dataset in DIR already holds, per method — what a rerun of a preempted or sharded
//! relabeling job still has to compute. Clips are keyed as the sources and `--shard` key them:
//! by clip file stem, or by synthetic clip id — so a clip file must be named after its clip id,
//! as `stablehand synth` and the release caches name them (the Parquet files are named by id).

use anyhow::Result;
use stablehand_data::parquet_out::clip_path;
use stablehand_graph::shard::Shard;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Done and missing clips per method; exit 1 while any clip is missing.
    Status(Status),
}

#[derive(clap::Args)]
pub struct Status {
    /// The dataset directory (`<method>/<clip>.parquet`), e.g. OUT/dataset.
    pub dir: PathBuf,
    /// The corpus: clip files (`*.npz`) in this directory.
    #[arg(long, group = "source")]
    pub clips: Option<PathBuf>,
    /// The corpus: a release cache directory (its `clips_gt/*.npz`).
    #[arg(long, group = "source")]
    pub release: Option<PathBuf>,
    /// The corpus: this many synthetic clips (with `--seed`).
    #[arg(long, group = "source")]
    pub synth: Option<usize>,
    /// The corpus: landmarks JSON files (`*.json` in this directory, or one file).
    #[arg(long, group = "source")]
    pub landmarks: Option<PathBuf>,
    /// The corpus: BVH mocap takes (one subdirectory each).
    #[arg(long, group = "source")]
    pub bvh: Option<PathBuf>,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Only this shard's clips (as `run --shard K/N` takes them).
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Only this method (default: every method directory in DIR).
    #[arg(long)]
    pub method: Option<String>,
    #[arg(long)]
    pub json: bool,
}

/// A path's file name without its extension.
fn stem(p: &Path) -> String {
    p.file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned()
}

/// The clip keys of the entries of `dir` that `keep` admits, sorted: a file's stem, a
/// directory's name.
fn names(dir: &Path, keep: &dyn Fn(&Path) -> bool) -> Result<Vec<String>> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|q| keep(q))
        .map(|q| match q.is_dir() {
            true => q
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned(),
            false => stem(&q),
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The clip keys of the corpus that `shard` takes, in source order.
fn expected(a: &Status, shard: Shard) -> Result<Vec<String>> {
    let stems = |dir: &Path| -> Result<Vec<String>> {
        Ok(crate::clips::npz_paths(dir)?
            .iter()
            .map(|p| {
                p.file_stem()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect())
    };
    let all = if let Some(dir) = &a.clips {
        stems(dir)?
    } else if let Some(dir) = &a.release {
        stems(&dir.join("clips_gt"))?
    } else if let Some(n) = a.synth {
        (0..n)
            .map(|i| stablehand_synth::clip_id(a.seed, i))
            .collect()
    } else if let Some(p) = &a.landmarks {
        if p.is_dir() {
            names(p, &|q| q.extension().is_some_and(|x| x == "json"))?
        } else {
            anyhow::ensure!(p.is_file(), "{}: no such file or directory", p.display());
            vec![stem(p)]
        }
    } else if let Some(dir) = &a.bvh {
        names(dir, &|q| q.is_dir())?
    } else {
        anyhow::bail!(
            "dataset status: give the corpus with --clips, --release, --synth, --landmarks or --bvh"
        );
    };
    Ok(all.into_iter().filter(|k| shard.keeps(k)).collect())
}

pub fn run(a: Args) -> Result<ExitCode> {
    let What::Status(a) = a.what;
    let shard = match &a.shard {
        Some(s) => Shard::parse(s).map_err(|e| anyhow::anyhow!("--shard: {e}"))?,
        None => Shard::ALL,
    };
    let keys = expected(&a, shard)?;
    let methods: Vec<String> = match &a.method {
        Some(m) => vec![m.clone()],
        None => {
            let mut m: Vec<String> = std::fs::read_dir(&a.dir)
                .map_err(|e| anyhow::anyhow!("{}: {e}", a.dir.display()))?
                .filter_map(|e| e.ok())
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect();
            m.sort();
            m
        }
    };
    anyhow::ensure!(
        !methods.is_empty(),
        "{}: no method directories (is this a dataset directory, e.g. OUT/dataset?)",
        a.dir.display()
    );
    let mut complete = true;
    let mut report = serde_json::Map::new();
    for m in &methods {
        let dir = a.dir.join(m);
        let (done, missing): (Vec<&String>, Vec<&String>) =
            keys.iter().partition(|k| clip_path(&dir, k).exists());
        complete &= missing.is_empty();
        // Done with no rows: the method's stated outcome (e.g. a sampler run with `--weights
        // none`), counted as done and said apart.
        let empty = done
            .iter()
            .filter(|k| {
                stablehand_data::parquet_out::clip_rows(&clip_path(&dir, k)).is_ok_and(|n| n == 0)
            })
            .count();
        if !a.json {
            let first: Vec<&str> = missing.iter().take(8).map(|s| s.as_str()).collect();
            println!(
                "{m:<20} {:>7} / {} done{}{}",
                done.len(),
                keys.len(),
                if empty > 0 {
                    format!(" ({empty} with no rows)")
                } else {
                    String::new()
                },
                if missing.is_empty() {
                    String::new()
                } else {
                    format!(
                        ", {} missing: {}{}",
                        missing.len(),
                        first.join(", "),
                        if missing.len() > first.len() {
                            ", …"
                        } else {
                            ""
                        }
                    )
                }
            );
        }
        report.insert(
            m.clone(),
            serde_json::json!({"done": done.len(), "empty": empty, "total": keys.len(), "missing": missing}),
        );
    }
    if a.json {
        println!(
            "{}",
            serde_json::json!({"shard": shard.to_string(), "methods": report})
        );
    }
    Ok(if complete {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
