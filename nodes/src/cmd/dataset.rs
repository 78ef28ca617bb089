//! `stablehand dataset status DIR --<source> …`: which clips of a corpus (or of one shard of it)
//! the motion dataset in DIR already holds, per method — what a rerun of a preempted or sharded
//! relabeling job still has to compute. Clips are keyed as the sources and `--shard` key them:
//! by clip file stem, or by synthetic clip id — so a clip file must be named after its clip id,
//! as `stablehand synth` and the release caches name them (the Parquet files are named by id).

use anyhow::Result;
use stablehand_data::parquet_out::{clip_file_name, empty_file_bytes, stored_clip_rows};
use stablehand_data::store::Store;
use stablehand_graph::shard::Shard;
use std::collections::HashMap;
use std::path::Path;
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
#[command(group = clap::ArgGroup::new("source").required(true))]
pub struct Status {
    /// The dataset directory or object-store prefix (`<method>/<clip>.parquet`), e.g.
    /// OUT/dataset or s3://bucket/relabel/dataset.
    #[arg(value_name = "DIR|URL")]
    pub dir: String,
    /// The corpus (one source, as `ingest` takes it).
    #[command(flatten)]
    pub corpus: crate::corpus::Corpus,
    /// Only this shard's clips (as `run --shard K/N` takes them).
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Only this method (default: every method directory in DIR).
    #[arg(long)]
    pub method: Option<String>,
    /// One JSON object (per method: done, empty, total, missing) instead of the table.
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

/// The corpus's clips in source order, each as (shard key, clip id). The shard key is what
/// `ingest` shards by: the clip id, but for ARCTIC the file's stem (`<seq>.mano`).
fn corpus(a: &Status) -> Result<Vec<(String, String)>> {
    let same = |ids: Vec<String>| ids.into_iter().map(|k| (k.clone(), k)).collect();
    let stems = |store: Store| -> Result<Vec<String>> {
        Ok(crate::clips::npz_names(&store)?
            .iter()
            .map(|n| n.strip_suffix(".npz").unwrap_or(n).to_string())
            .collect())
    };
    Ok(if let Some(dir) = &a.corpus.clips {
        same(stems(Store::open_path(dir)?)?)
    } else if let Some(dir) = &a.corpus.release {
        same(stems(Store::open_path(dir)?.child("clips_gt"))?)
    } else if let Some(n) = a.corpus.synth {
        same(
            (0..n)
                .map(|i| stablehand_synth::clip_id(a.corpus.seed, i))
                .collect(),
        )
    } else if let Some(p) = &a.corpus.landmarks {
        if p.is_dir() {
            same(names(p, &|q| q.extension().is_some_and(|x| x == "json"))?)
        } else {
            anyhow::ensure!(p.is_file(), "{}: no such file or directory", p.display());
            same(vec![stem(p)])
        }
    } else if let Some(dir) = &a.corpus.bvh {
        same(names(dir, &|q| q.is_dir())?)
    } else if let Some(dir) = &a.corpus.arctic {
        stablehand_data::arctic::sequences(dir)?
            .iter()
            .filter_map(|p| Some((stem(p), stablehand_data::arctic::clip_id(p)?)))
            .collect()
    } else if let Some(dir) = &a.corpus.hot3d {
        same(names(dir, &|q| q.extension().is_some_and(|x| x == "tar"))?)
    } else if let Some(dir) = &a.corpus.aria {
        same(
            stablehand_data::aria::recordings(dir)?
                .iter()
                .map(|p| {
                    p.file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned()
                })
                .collect(),
        )
    } else if let Some(file) = &a.corpus.mcap {
        same(
            crate::clips::recorded_clips(file, &a.corpus.topic)?
                .into_iter()
                .map(|(id, _)| id)
                .collect(),
        )
    } else {
        anyhow::bail!(
            "dataset status: give the corpus with --clips, --release, --synth, --landmarks, \
             --bvh, --arctic, --hot3d, --aria or --mcap"
        );
    })
}

pub fn run(a: Args) -> Result<ExitCode> {
    let What::Status(a) = a.what;
    let shard = match &a.shard {
        Some(s) => Shard::parse(s).map_err(|e| anyhow::anyhow!("--shard: {e}"))?,
        None => Shard::ALL,
    };
    let all = corpus(&a)?;
    // A corpus with no clips is a wrong path or an empty source; a shard that takes none of a
    // non-empty corpus's clips is complete (as `run --shard` says).
    anyhow::ensure!(
        !all.is_empty(),
        "dataset status: {} holds no clips",
        a.corpus.describe()
    );
    let keys: Vec<String> = all
        .into_iter()
        .filter(|(key, _)| shard.keeps(key))
        .map(|(_, id)| id)
        .collect();
    if keys.is_empty() {
        eprintln!("shard {shard} holds none of this corpus's clips: nothing to do");
    }
    let store = Store::open(&a.dir)?;
    let methods: Vec<String> = match &a.method {
        Some(m) => vec![m.clone()],
        None => store
            .list(None)?
            .into_iter()
            .filter(|e| e.dir)
            .map(|e| e.name)
            .collect(),
    };
    anyhow::ensure!(
        !methods.is_empty(),
        "{}: no method directories (is this a dataset directory, e.g. OUT/dataset?)",
        store.location()
    );
    let small = 2 * empty_file_bytes();
    let mut complete = true;
    let mut report = serde_json::Map::new();
    for m in &methods {
        // One listing per method (one request per 1,000 clips in an object store).
        let dir = store.child(m);
        let files: HashMap<String, u64> = dir
            .list(None)?
            .into_iter()
            .filter(|e| !e.dir)
            .map(|e| (e.name, e.size))
            .collect();
        let (done, missing): (Vec<&String>, Vec<&String>) = keys
            .iter()
            .partition(|k| files.contains_key(&clip_file_name(k)));
        complete &= missing.is_empty();
        // Done with no rows: the method's stated outcome (e.g. a sampler run with `--weights
        // none`), counted as done and said apart. Only small files can be that.
        let empty = done
            .iter()
            .map(|k| clip_file_name(k))
            .filter(|f| files[f] <= small && stored_clip_rows(&dir, f).is_ok_and(|n| n == 0))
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
