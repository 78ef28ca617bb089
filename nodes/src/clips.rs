//! Reading a directory of clip files, reporting and skipping malformed ones.

use stablehand_data::ClipFile;
use stablehand_data::store::Store;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::state::STATE_DIM;
use stablehand_geometry::state::{HandState, split_hands};
use stablehand_nets::clip::WorldClip;
use std::path::{Path, PathBuf};

/// The clips that loaded, and one line per file that did not.
pub struct Loaded {
    pub clips: Vec<ClipFile>,
    pub failures: Vec<String>,
}

/// The clip files (`*.npz`) in `dir`, sorted by name.
pub fn npz_paths(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "npz"))
        .collect();
    paths.sort();
    Ok(paths)
}

/// The clip files (`*.npz`) of a directory or object-store prefix, by file name, sorted.
pub fn npz_names(store: &Store) -> anyhow::Result<Vec<String>> {
    // A prefix that does not exist lists as empty; a directory that does not is an error.
    if let Some(d) = store.local_dir() {
        anyhow::ensure!(d.is_dir(), "{}: no such directory", d.display());
    }
    Ok(store
        .list(None)?
        .into_iter()
        .filter(|e| !e.dir && e.name.ends_with(".npz"))
        .map(|e| e.name)
        .collect())
}

pub fn read_dir(dir: &Path) -> anyhow::Result<Loaded> {
    let paths = npz_paths(dir)?;
    let mut out = Loaded {
        clips: Vec::new(),
        failures: Vec::new(),
    };
    for p in paths {
        match ClipFile::read(&p) {
            Ok(c) => out.clips.push(c),
            Err(e) => {
                eprintln!("skipping clip: {e}");
                out.failures.push(e.to_string());
            }
        }
    }
    Ok(out)
}

/// A clip file in the world frame with its estimated camera (cameras with a degenerate rotation
/// make the clip unusable and are reported).
pub fn world_clip_of_file(c: &ClipFile) -> Result<WorldClip, String> {
    let cams = |v: &[[f64; 9]], key: &str| -> Result<Vec<CameraPose>, String> {
        v.iter()
            .enumerate()
            .map(|(t, g)| {
                CameraPose::from_features(g).map_err(|e| format!("{}: {key}[{t}]: {e}", c.clip_id))
            })
            .collect()
    };
    let hands = |v: &[[f64; STATE_DIM]]| -> Vec<[HandState; 2]> {
        v.iter()
            .map(|x| {
                let (l, r) = split_hands(x);
                [l, r]
            })
            .collect()
    };
    let cam = cams(&c.cam_est, "cam_est")?;
    let mut w = WorldClip::from_camera_frame(
        &c.clip_id,
        &hands(&c.obs_cam),
        &c.detected,
        &cam,
        &hands(&c.gt_state),
        &c.gt_valid,
    );
    w.features.confidence = Some(c.confidence.iter().map(|v| v.map(|x| x as f32)).collect());
    if c.cam_gt.len() == c.cam_est.len() {
        w.true_camera = Some(cams(&c.cam_gt, "cam_gt")?);
    }
    Ok(w)
}

/// The clips recorded on `topic` of the MCAP recording `file` (`record:` in a graph file), in
/// recorded order, each with its observation rows; a clip id seen again continues its clip.
pub fn recorded_clips(
    file: &Path,
    topic: &str,
) -> anyhow::Result<Vec<(String, Vec<stablehand_schemas::rows::Observation>)>> {
    use anyhow::Context;
    use stablehand_schemas::rows::{Observation, Rows};
    let rec = stablehand_data::recording::read(file)?;
    let Some(batches) = rec.batches.get(topic) else {
        let have: Vec<_> = rec.batches.keys().cloned().collect();
        anyhow::bail!(
            "{}: no Arrow channel '{topic}' (recorded: {})",
            file.display(),
            have.join(", ")
        );
    };
    let mut clips: Vec<(String, Vec<Observation>)> = Vec::new();
    let mut index = std::collections::HashMap::new();
    for (i, b) in batches.iter().enumerate() {
        let rows = Observation::from_batch(b)
            .with_context(|| format!("{}: '{topic}' message {i}", file.display()))?;
        for r in rows {
            let i = *index.entry(r.clip_id.clone()).or_insert_with(|| {
                clips.push((r.clip_id.clone(), Vec::new()));
                clips.len() - 1
            });
            clips[i].1.push(r);
        }
    }
    Ok(clips)
}
