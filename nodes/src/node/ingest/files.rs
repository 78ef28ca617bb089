//! Sources of clip files: a directory written by `stablehand synth`, the StableHand release
//! caches, and a synthetic corpus generated on the fly.

use super::{Clip, Source};
use crate::node::convert::observations;
use stablehand_data::ClipFile;
use stablehand_synth::SynthConfig;
use std::path::{Path, PathBuf};

fn clip(c: &ClipFile) -> Clip {
    Ok((c.clip_id.clone(), observations(c)))
}

/// `--clips DIR`: every `*.npz` clip file, by name.
pub struct ClipDir {
    paths: std::vec::IntoIter<PathBuf>,
}

impl ClipDir {
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        Ok(Self {
            paths: crate::clips::npz_paths(dir)?.into_iter(),
        })
    }
}

impl Source for ClipDir {
    fn next_clip(&mut self) -> Option<Clip> {
        let p = self.paths.next()?;
        Some(
            ClipFile::read(&p)
                .map_err(|e| e.to_string())
                .and_then(|c| clip(&c)),
        )
    }
}

/// `--release DIR`: `clips_gt/*.npz` with the WiLoR proposals of the same name where present,
/// and the estimated camera of the same name from `--camera` when given (required then).
pub struct Release {
    paths: std::vec::IntoIter<PathBuf>,
    wilor: PathBuf,
    camera: Option<PathBuf>,
}

impl Release {
    pub fn open(dir: &Path, wilor: Option<&Path>, camera: Option<&Path>) -> anyhow::Result<Self> {
        Ok(Self {
            paths: crate::clips::npz_paths(&dir.join("clips_gt"))?.into_iter(),
            wilor: wilor.map_or_else(|| dir.join("wilor"), Path::to_path_buf),
            camera: camera.map(Path::to_path_buf),
        })
    }
}

impl Source for Release {
    fn next_clip(&mut self) -> Option<Clip> {
        let p = self.paths.next()?;
        let name = p.file_name().unwrap_or_default();
        let proposals = Some(self.wilor.join(name)).filter(|w| w.exists());
        let camera = self.camera.as_ref().map(|d| d.join(name));
        if let Some(c) = camera.as_ref().filter(|c| !c.exists()) {
            return Some(Err(format!(
                "{}: no estimated camera {} (--camera)",
                p.display(),
                c.display()
            )));
        }
        Some(
            stablehand_data::official::read_release_clip(
                &p,
                proposals.as_deref(),
                camera.as_deref(),
            )
            .map_err(|e| e.to_string())
            .and_then(|c| clip(&c)),
        )
    }
}

/// `--synth N`: clips of the synthetic corpus with `seed`, generated one at a time.
pub struct Synthetic {
    cfg: SynthConfig,
    next: usize,
    count: usize,
}

impl Synthetic {
    pub fn new(count: usize, seed: u64) -> Self {
        let cfg = SynthConfig {
            seed,
            ..SynthConfig::default()
        };
        Self {
            cfg,
            next: 0,
            count,
        }
    }
}

impl Source for Synthetic {
    fn next_clip(&mut self) -> Option<Clip> {
        (self.next < self.count).then(|| {
            let c = stablehand_synth::generate_clip(&self.cfg, self.next);
            self.next += 1;
            clip(&ClipFile::from_synth(&c))
        })
    }
}
