//! `ingest`: stream clips as observation frames. Each source is a module yielding clips (or the
//! reason one was skipped) behind one trait, [`Source`]:
//! - `--synth N`: a freshly generated synthetic corpus;
//! - `--clips DIR`: clip files as written by `stablehand synth`;
//! - `--release DIR`: the StableHand release caches (`clips_gt` + WiLoR proposals, and the
//!   estimated camera, scene and visual feature caches when given);
//! - `--arctic DIR`: raw ARCTIC sequences (`*.mano.npy` + `*.egocam.dist.npy`);
//! - `--hot3d DIR`: HOT3D-Clips shards (`clip-*.tar`);
//! - `--mcap FILE`: the observations of a recorded run, replayed.
//!
//! Raw ARCTIC and HOT3D carry no hand-estimator output: their frames go out undetected, GT and
//! camera filled, for an estimator node (any language, see `graph/README.md`) to add proposals.
//!
//! Each clip is sent in chunks of `--chunk` frames, then its end-of-clip marker; a malformed
//! clip is reported and skipped, and the others go on.

mod datasets;
mod files;
mod replay;

use super::Skipped;
use anyhow::Result;
use stablehand_graph::node::NodeContext;
use stablehand_graph::shard::Shard;
use stablehand_schemas::rows::Observation;
use std::path::PathBuf;
use std::process::ExitCode;

/// The source node: reads the clips of one source (clip files, synthetic clips, release caches,
/// landmarks JSON, BVH mocap, raw ARCTIC, HOT3D-Clips, Project Aria MPS folders or an MCAP
/// recording) and publishes their camera-frame observations on `obs`, one clip at a time.
#[derive(clap::Parser)]
#[command(group = clap::ArgGroup::new("source").required(true))]
pub struct Args {
    #[command(flatten)]
    corpus: crate::corpus::Corpus,
    /// The WiLoR proposal cache directory of `--release` (default `<DIR>/wilor`).
    #[arg(long, requires = "release")]
    wilor: Option<PathBuf>,
    /// The estimated-camera cache of `--release` (VGGT-Omega `camera_extrinsics`, one
    /// `<clip>.npz` per clip; its directory is the checkpoint's `da3_train_dir`). Without it the
    /// GT camera stands in for the estimated one.
    #[arg(long, requires = "release")]
    camera: Option<PathBuf>,
    /// The scene-feature cache of `--release` (`<clip>.npz` per clip, the checkpoint's
    /// `scene_feat_dir`): [N,S] under `--scene-key`, zero-padded to the clip's T.
    #[arg(long, requires = "release")]
    scene: Option<PathBuf>,
    /// The key of the scene feature in the `--scene` cache (`scene_feat_key`).
    #[arg(long, default_value = stablehand_data::official::SCENE_KEY)]
    scene_key: String,
    /// The visual-feature cache of `--release` (`L_visual`, `R_visual` [T,V], the checkpoint's
    /// `visual_feat_dir`).
    #[arg(long, requires = "release")]
    visual: Option<PathBuf>,
    /// The depth-signal cache of `--release` (`depth_signal` [≥T,2,3], the checkpoint's
    /// `depth_signal_dir`; the release quality network's depth cues).
    #[arg(long, requires = "release")]
    depth: Option<PathBuf>,
    /// Metres per BVH unit (ManipNet: decimetres, 0.1).
    #[arg(long, default_value_t = 1.0, requires = "bvh")]
    bvh_scale: f64,
    /// The BVH world is left-handed (Unity, ManipNet): negate z.
    #[arg(long, requires = "bvh")]
    bvh_left_handed: bool,
    /// Frame rate to resample `--bvh` takes to.
    #[arg(long, default_value_t = 30.0, requires = "bvh")]
    bvh_fps: f64,
    /// A MANO model directory (`MANO_LEFT.pkl`, `MANO_RIGHT.pkl`) for `--arctic` / `--hot3d`:
    /// wrists at J0(β) + transl, HOT3D's PCA articulation decoded. Without it wrists are MANO's
    /// transl and HOT3D fingers stay at rest.
    #[arg(long)]
    mano: Option<PathBuf>,
    /// Difficulty preset of `--synth`: easy, medium, hard, real (a family of real-like
    /// estimators, randomised per clip: a training corpus toward real data; the embedded
    /// default was not trained on it), or family (real, with a second, per-run kind of
    /// estimator on half the clips).
    #[arg(long, default_value = "medium", requires = "synth",
          value_parser = crate::cmd::synth::parse_difficulty)]
    difficulty: stablehand_synth::Difficulty,
    /// Each finger hinge's own slow wander in `--synth` clips, radians (`synth --help`).
    #[arg(long, requires = "synth", value_parser = crate::cmd::synth::parse_wander)]
    finger_wander: Option<f64>,
    /// Each digit's own slow closure in `--synth` clips, units of a full grip (`synth --help`).
    #[arg(long, requires = "synth", value_parser = crate::cmd::synth::parse_wander)]
    digit_wander: Option<f64>,
    /// Frames per message (0: a whole clip per message).
    #[arg(long, default_value_t = 0)]
    chunk: usize,
    /// The largest input file read, in MiB: a larger one is reported and skipped (its clip,
    /// or the source when it is the source's only file).
    #[arg(long, default_value_t = 8192)]
    max_file_mb: u64,
    /// The most frames one clip may have (default: two hours at 30 fps); a longer clip is
    /// reported and skipped.
    #[arg(long, default_value_t = 216_000)]
    max_frames: usize,
}

/// What every clip must be before it is sent, whatever its source: an id that is non-empty,
/// free of control characters and distinct from every earlier clip's — also once it is made a
/// file name (`parquet_out::clip_path`), so that no two clips share an output file — at least
/// one frame and at most `max_frames`, and rows the observation stream's contract accepts (so a
/// bad value skips its clip here instead of failing a node downstream). `seen` maps each file
/// name given out so far to its clip. Returns the clip's rows as one checked batch.
fn admit(
    id: &str,
    rows: &[Observation],
    seen: &mut std::collections::HashMap<std::path::PathBuf, String>,
    max_frames: usize,
) -> Result<arrow_array::RecordBatch, String> {
    use stablehand_schemas::rows::Rows;
    if id.is_empty() {
        return Err("a clip with an empty id".into());
    }
    if id.chars().any(char::is_control) {
        return Err(format!("clip {id:?}: its id has a control character"));
    }
    let file = stablehand_data::parquet_out::clip_path(std::path::Path::new(""), id);
    if let Some(first) = seen.get(&file) {
        return Err(if first == id {
            format!("clip '{id}' comes twice in the source (this is its second)")
        } else {
            format!(
                "clip '{id}' would share its output file {} with clip '{first}' (give \
                 the clips ids that differ in letters, digits, '-', '_' or '.')",
                file.display()
            )
        });
    }
    if rows.is_empty() {
        return Err(format!("clip '{id}' has no frames"));
    }
    if rows.len() > max_frames {
        return Err(format!(
            "clip '{id}' has {} frames, more than --max-frames {max_frames}",
            rows.len()
        ));
    }
    // The stream's own reader is the check; the checked batch is what a whole-clip message sends.
    let batch = Observation::to_batch(rows).map_err(|e| format!("clip '{id}': {e}"))?;
    Observation::from_batch(&batch).map_err(|e| format!("clip '{id}': {e}"))?;
    seen.insert(file, id.to_string());
    Ok(batch)
}

/// One clip's observation frames in order, or why the clip was skipped (naming its file and
/// field).
pub type Clip = Result<(String, Vec<Observation>), String>;

/// A source of clips.
pub trait Source {
    fn next_clip(&mut self) -> Option<Clip>;
    /// Clips still to come (for the launcher's progress line).
    fn remaining(&self) -> usize;
}

/// The source of `a`, taking `shard`'s clips.
fn open(a: &Args, shard: Shard) -> Result<Box<dyn Source>> {
    // Every source kind treats a missing path alike: one error naming it, before any clip.
    if let Some((flag, p)) = a.corpus.path() {
        let url = stablehand_data::store::is_url(&p.to_string_lossy());
        if url && !["--clips", "--release"].contains(&flag) {
            anyhow::bail!(
                "ingest: {flag} {}: reads local files only (--clips and --release read from \
                 object stores)",
                p.display()
            );
        }
        if !url && !p.exists() {
            anyhow::bail!("ingest: {flag} {}: no such file or directory", p.display());
        }
    }
    let mano = || -> Result<Option<std::rc::Rc<_>>> {
        let Some(dir) = &a.mano else {
            eprintln!("ingest: no --mano: wrists are MANO's transl (J0(β) unknown)");
            return Ok(None);
        };
        // ARCTIC and HOT3D both use flat_hand_mean=False; HOT3D patches the left shapedirs.
        let patch_left = a.corpus.hot3d.is_some();
        let hands = stablehand_data::mano_file::read_mano_hands(dir, false, patch_left)?;
        Ok(Some(std::rc::Rc::new(hands)))
    };
    Ok(if let Some(dir) = &a.corpus.clips {
        Box::new(files::ClipDir::open(dir, shard)?)
    } else if let Some(n) = a.corpus.synth {
        Box::new(files::Synthetic::new(
            n,
            a.corpus.seed,
            crate::cmd::synth::with_wander(a.difficulty, a.finger_wander, a.digit_wander),
            shard,
        ))
    } else if let Some(dir) = &a.corpus.release {
        Box::new(files::Release::open(
            dir,
            files::ReleaseCaches {
                wilor: a.wilor.clone(),
                camera: a.camera.clone(),
                scene: a.scene.clone(),
                scene_key: a.scene_key.clone(),
                visual: a.visual.clone(),
                depth: a.depth.clone(),
            },
            shard,
        )?)
    } else if let Some(path) = &a.corpus.landmarks {
        Box::new(files::Landmarks::open(path, shard)?)
    } else if let Some(dir) = &a.corpus.bvh {
        let frame = stablehand_data::bvh::Frame {
            scale: a.bvh_scale,
            flip_z: a.bvh_left_handed,
        };
        Box::new(files::Mocap::open(dir, frame, a.bvh_fps, shard)?)
    } else if let Some(dir) = &a.corpus.arctic {
        Box::new(datasets::arctic(dir, mano()?, shard)?)
    } else if let Some(dir) = &a.corpus.hot3d {
        Box::new(datasets::hot3d(dir, mano()?, shard)?)
    } else if let Some(dir) = &a.corpus.aria {
        Box::new(datasets::aria(dir, shard)?)
    } else if let Some(file) = &a.corpus.mcap {
        Box::new(replay::Replay::open(file, &a.corpus.topic, shard)?)
    } else {
        anyhow::bail!(
            "ingest: give one of --clips, --synth, --release, --landmarks, --bvh, --arctic, --hot3d, --aria, --mcap"
        )
    })
}

pub fn run(a: Args) -> Result<ExitCode> {
    let ctx = NodeContext::from_env()?;
    let mut out = ctx.output("obs")?;
    let mut skipped = Skipped::default();
    // A sharded run (`stablehand run --shard K/N`) takes only its shard's clips.
    let shard = Shard::from_env().map_err(|e| anyhow::anyhow!("ingest: {e}"))?;
    stablehand_data::set_max_file_bytes(a.max_file_mb.saturating_mul(1 << 20));
    let mut source = open(&a, shard)?;
    if source.remaining() == 0 {
        // An empty shard of a corpus is a fine outcome (a 64-way job over 20 clips); a source
        // with no clips at all is a mistake, said at once, the same for every kind.
        if shard.is_all() || open(&a, Shard::ALL)?.remaining() == 0 {
            anyhow::bail!("ingest: {} holds no clips", a.corpus.describe());
        }
        eprintln!(
            "{}: shard {shard} holds none of this corpus's clips: nothing to do",
            ctx.id()
        );
    }
    stablehand_graph::ledger::note_total(source.remaining());
    // A resumed run (or a new start after a failure) does not send clips again that every sink
    // has finished, nor poison clips (`stablehand_graph::ledger`).
    let done = stablehand_graph::ledger::skipped_clips();
    if !done.is_empty() {
        eprintln!(
            "{}: {} clip(s) finished already: not sent again",
            ctx.id(),
            done.len()
        );
    }
    let mut n = 0;
    let mut seen = std::collections::HashMap::new();
    while let Some(clip) = source.next_clip() {
        let (id, rows, batch) = match clip {
            Ok((id, _)) if done.contains(&id) => {
                let file = stablehand_data::parquet_out::clip_path(std::path::Path::new(""), &id);
                seen.insert(file, id);
                continue;
            }
            Ok((id, rows)) => match admit(&id, &rows, &mut seen, a.max_frames) {
                Ok(batch) => (id, rows, batch),
                Err(e) => {
                    skipped.report(ctx.id(), e);
                    continue;
                }
            },
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        if a.chunk == 0 || a.chunk >= rows.len() {
            out.send(&batch)?;
        } else {
            for part in rows.chunks(a.chunk) {
                out.send_rows(part)?;
            }
        }
        out.end_clip(&id)?;
        n += 1;
    }
    out.end()?;
    eprintln!("{}: sent {n} clip(s) in {} message(s)", ctx.id(), out.sent);
    Ok(skipped.exit(ctx.id()))
}
