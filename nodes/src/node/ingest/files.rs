//! Sources of clip files: a directory written by `stablehand synth`, the StableHand release
//! caches, and a synthetic corpus generated on the fly.

use super::{Clip, Source};
use crate::node::convert::observations;
use stablehand_data::store::Store;
use stablehand_data::{ClipFile, Npz, official};
use stablehand_graph::shard::Shard;
use stablehand_synth::{Difficulty, SynthConfig};
use std::path::{Path, PathBuf};

fn clip(c: &ClipFile) -> Clip {
    Ok((c.clip_id.clone(), observations(c)))
}

/// `--clips DIR|URL`: every `*.npz` clip file of a directory or object-store prefix, by name.
pub struct ClipDir {
    store: Store,
    names: std::vec::IntoIter<String>,
}

impl ClipDir {
    pub fn open(dir: &Path, shard: Shard) -> anyhow::Result<Self> {
        let store = Store::open_path(dir)?;
        Ok(Self {
            names: of_shard(crate::clips::npz_names(&store)?, shard).into_iter(),
            store,
        })
    }
}

/// The clip files of `shard`, keyed by their stem (a clip's file name without `.npz`).
fn of_shard(names: Vec<String>, shard: Shard) -> Vec<String> {
    names
        .into_iter()
        .filter(|n| shard.keeps(n.strip_suffix(".npz").unwrap_or(n)))
        .collect()
}

/// The directories of `shard`, keyed by their name.
pub fn by_name(dirs: Vec<PathBuf>, shard: Shard) -> Vec<PathBuf> {
    dirs.into_iter()
        .filter(|p| shard.keeps(&p.file_name().unwrap_or_default().to_string_lossy()))
        .collect()
}

/// The files of `shard`, keyed by their stem (a clip's file name without `.npz`).
pub fn by_stem(paths: Vec<PathBuf>, shard: Shard) -> Vec<PathBuf> {
    paths
        .into_iter()
        .filter(|p| shard.keeps(&p.file_stem().unwrap_or_default().to_string_lossy()))
        .collect()
}

impl Source for ClipDir {
    fn remaining(&self) -> usize {
        self.names.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let name = self.names.next()?;
        Some(
            self.store
                .npz(&name)
                .and_then(|z| ClipFile::from_npz(&z))
                .map_err(|e| e.to_string())
                .and_then(|c| clip(&c)),
        )
    }
}

/// Where a release clip's caches are, beside `clips_gt`: each `<clip>.npz` by the GT clip's name.
pub struct ReleaseCaches {
    /// WiLoR proposals (default `<DIR>/wilor`; a clip without them has no observations).
    pub wilor: Option<PathBuf>,
    /// The estimated camera (required per clip when given; else the GT camera).
    pub camera: Option<PathBuf>,
    /// Scene features under `scene_key`, and visual features (required per clip when given).
    pub scene: Option<PathBuf>,
    pub scene_key: String,
    pub visual: Option<PathBuf>,
    /// The depth-signal cache (required per clip when given).
    pub depth: Option<PathBuf>,
}

/// `--release DIR|URL`: `clips_gt/*.npz` with the caches of [`ReleaseCaches`], each a directory
/// or an object-store prefix.
pub struct Release {
    gt: Store,
    names: std::vec::IntoIter<String>,
    wilor: Store,
    /// `--wilor` was given: every clip must have proposals.
    wilor_required: bool,
    camera: Option<Store>,
    scene: Option<Store>,
    scene_key: String,
    visual: Option<Store>,
    depth: Option<Store>,
}

impl Release {
    pub fn open(dir: &Path, caches: ReleaseCaches, shard: Shard) -> anyhow::Result<Self> {
        let root = Store::open_path(dir)?;
        let gt = root.child("clips_gt");
        let cache = |p: &Option<PathBuf>| p.as_deref().map(Store::open_path).transpose();
        Ok(Self {
            names: of_shard(crate::clips::npz_names(&gt)?, shard).into_iter(),
            gt,
            wilor: cache(&caches.wilor)?.unwrap_or_else(|| root.child("wilor")),
            wilor_required: caches.wilor.is_some(),
            camera: cache(&caches.camera)?,
            scene: cache(&caches.scene)?,
            scene_key: caches.scene_key,
            visual: cache(&caches.visual)?,
            depth: cache(&caches.depth)?,
        })
    }

    fn read(&self, name: &str) -> Result<ClipFile, String> {
        let gt = self.gt.npz(name).map_err(|e| e.to_string())?;
        // A cache given on the command line must hold every clip.
        let required = |cache: &Option<Store>, flag: &str| -> Result<Option<Npz>, String> {
            let Some(c) = cache else { return Ok(None) };
            match c.exists(name).map_err(|e| e.to_string())? {
                true => c.npz(name).map(Some).map_err(|e| e.to_string()),
                false => Err(format!(
                    "{}: no {flag} cache file {}",
                    self.gt.describe(name),
                    c.describe(name)
                )),
            }
        };
        let camera = required(&self.camera, "--camera")?;
        let scene = required(&self.scene, "--scene")?;
        let visual = required(&self.visual, "--visual")?;
        let depth = required(&self.depth, "--depth")?;
        // WiLoR proposals: required per clip when `--wilor` was given, optional in the default
        // `<DIR>/wilor` (a clip without them has no detections).
        let proposals = match self.wilor_required {
            true => required(&Some(self.wilor.clone()), "--wilor")?,
            false => match self.wilor.exists(name).map_err(|e| e.to_string())? {
                true => Some(self.wilor.npz(name).map_err(|e| e.to_string())?),
                false => None,
            },
        };
        let mut c = official::decode_release_clip(&gt, proposals.as_ref(), camera.as_ref())
            .map_err(|e| e.to_string())?;
        official::decode_release_features(
            &mut c,
            scene.as_ref().map(|z| (z, self.scene_key.as_str())),
            visual.as_ref(),
            depth.as_ref(),
        )
        .map_err(|e| e.to_string())?;
        Ok(c)
    }
}

impl Source for Release {
    fn remaining(&self) -> usize {
        self.names.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let name = self.names.next()?;
        Some(self.read(&name).and_then(|c| clip(&c)))
    }
}

/// `--landmarks PATH`: a landmarks JSON file, or every `*.json` in a directory, one clip each.
pub struct Landmarks {
    paths: std::vec::IntoIter<PathBuf>,
}

impl Landmarks {
    pub fn open(path: &Path, shard: Shard) -> anyhow::Result<Self> {
        let mut paths: Vec<PathBuf> = if path.is_dir() {
            std::fs::read_dir(path)
                .map_err(|e| anyhow::anyhow!("--landmarks {}: {e}", path.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "json"))
                .collect()
        } else {
            vec![path.to_path_buf()]
        };
        paths.sort();
        Ok(Self {
            paths: paths
                .into_iter()
                .filter(|p| shard.keeps(&p.file_stem().unwrap_or_default().to_string_lossy()))
                .collect::<Vec<_>>()
                .into_iter(),
        })
    }
}

impl Source for Landmarks {
    fn remaining(&self) -> usize {
        self.paths.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let p = self.paths.next()?;
        Some(
            stablehand_data::landmarks::read_landmarks(&p)
                .map_err(|e| e.to_string())
                .and_then(|c| clip(&c)),
        )
    }
}

/// `--bvh DIR`: one mocap take per subdirectory ([`stablehand_data::bvh::read_take`]).
pub struct Mocap {
    takes: std::vec::IntoIter<PathBuf>,
    frame: stablehand_data::bvh::Frame,
    fps: f64,
}

impl Mocap {
    pub fn open(
        dir: &Path,
        frame: stablehand_data::bvh::Frame,
        fps: f64,
        shard: Shard,
    ) -> anyhow::Result<Self> {
        if fps.is_nan() || fps <= 0.0 || frame.scale.is_nan() || frame.scale <= 0.0 {
            anyhow::bail!("--bvh-fps and --bvh-scale must be positive");
        }
        let mut takes: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| anyhow::anyhow!("--bvh {}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .filter(|p| shard.keeps(&p.file_name().unwrap_or_default().to_string_lossy()))
            .collect();
        takes.sort();
        Ok(Self {
            takes: takes.into_iter(),
            frame,
            fps,
        })
    }
}

impl Source for Mocap {
    fn remaining(&self) -> usize {
        self.takes.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let dir = self.takes.next()?;
        Some(
            stablehand_data::bvh::read_take(&dir, self.frame, self.fps)
                .map_err(|e| e.to_string())
                .and_then(|(c, fits)| {
                    for (side, fit) in ["left", "right"].iter().zip(&fits) {
                        let mut r = fit.residual_m.clone();
                        r.sort_by(f64::total_cmp);
                        eprintln!(
                            "ingest: {} {side}: {} frames, skeleton scale {:.3}, fit residual median {:.1} mm, max {:.1} mm",
                            c.clip_id,
                            r.len(),
                            fit.scale,
                            r.get(r.len() / 2).copied().unwrap_or(0.0) * 1e3,
                            r.last().copied().unwrap_or(0.0) * 1e3
                        );
                    }
                    clip(&c)
                }),
        )
    }
}

/// `--synth N`: clips of the synthetic corpus with `seed`, generated one at a time.
pub struct Synthetic {
    cfg: SynthConfig,
    indices: std::vec::IntoIter<usize>,
}

impl Synthetic {
    /// Clips 0..count of the corpus with `seed` and `difficulty`, those of `shard` (by clip id).
    pub fn new(count: usize, seed: u64, difficulty: Difficulty, shard: Shard) -> Self {
        let cfg = SynthConfig {
            seed,
            difficulty,
            ..SynthConfig::default()
        };
        let indices: Vec<usize> = (0..count)
            .filter(|&i| shard.keeps(&stablehand_synth::clip_id(seed, i)))
            .collect();
        Self {
            cfg,
            indices: indices.into_iter(),
        }
    }
}

impl Source for Synthetic {
    fn remaining(&self) -> usize {
        self.indices.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let i = self.indices.next()?;
        Some(clip(&ClipFile::from_synth(
            &stablehand_synth::generate_clip(&self.cfg, i),
        )))
    }
}
