//! Sources over the raw datasets: ARCTIC sequences, HOT3D-Clips tars and Project Aria MPS
//! folders, one clip per sequence, tar or folder (long sequences are windowed downstream, by the
//! sampler).

use super::files::{by_name, by_stem};
use super::{Clip, Source};
use crate::node::convert::observations;
use stablehand_data::{ClipFile, DataError};
use stablehand_geometry::mano::ManoHands;
use stablehand_graph::shard::Shard;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// Dataset files, each read into one clip.
pub struct Files {
    paths: std::vec::IntoIter<PathBuf>,
    mano: Option<Rc<ManoHands>>,
    read: fn(&Path, Option<&ManoHands>) -> Result<ClipFile, DataError>,
}

impl Source for Files {
    fn remaining(&self) -> usize {
        self.paths.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        let p = self.paths.next()?;
        Some(
            (self.read)(&p, self.mano.as_deref())
                .map(|c| (c.clip_id.clone(), observations(&c)))
                .map_err(|e| e.to_string()),
        )
    }
}

/// `--arctic DIR`: every `*.mano.npy` under DIR.
pub fn arctic(dir: &Path, mano: Option<Rc<ManoHands>>, shard: Shard) -> anyhow::Result<Files> {
    let paths = stablehand_data::arctic::sequences(dir)?;
    anyhow::ensure!(
        !paths.is_empty(),
        "{}: no *.mano.npy sequences",
        dir.display()
    );
    Ok(Files {
        paths: by_stem(paths, shard).into_iter(),
        mano,
        read: stablehand_data::arctic::read_arctic_sequence,
    })
}

/// `--hot3d DIR`: every `*.tar` in DIR.
pub fn hot3d(dir: &Path, mano: Option<Rc<ManoHands>>, shard: Shard) -> anyhow::Result<Files> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "tar"))
        .collect();
    paths.sort();
    anyhow::ensure!(!paths.is_empty(), "{}: no *.tar clip shards", dir.display());
    Ok(Files {
        paths: by_stem(paths, shard).into_iter(),
        mano,
        read: stablehand_data::hot3d::read_hot3d_clip,
    })
}

/// `--aria DIR`: one MPS recording folder, or every such folder in DIR (by name).
pub fn aria(dir: &Path, shard: Shard) -> anyhow::Result<Files> {
    let folders = stablehand_data::aria::recordings(dir)?;
    Ok(Files {
        paths: by_name(folders, shard).into_iter(),
        mano: None,
        read: |p, _| stablehand_data::aria::read_mps(p),
    })
}
