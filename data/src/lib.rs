//! File formats for stablehand: NumPy `.npy`/`.npz`, Python pickles (the MANO model files), the
//! clip format written by `stablehand synth`, the dataset sources (StableHand release caches, raw
//! ARCTIC, HOT3D-Clips tars), MCAP recordings and the Parquet motion dataset. The embedded default data set lives beside this
//! crate in `data/` (see `data/README.md`).

pub mod arctic;
pub mod array;
pub mod bvh;
pub mod clip_file;
pub mod hot3d;
pub mod landmarks;
pub mod mano_file;
pub mod npy;
pub mod npz;
pub mod official;
pub mod parquet_out;
pub mod pickle;
pub mod recording;
pub mod tar;
pub mod torch_pt;

pub use clip_file::ClipFile;
pub use npz::{Npz, remove_stale_temps, temp_path, write_atomic};

use std::path::Path;

/// Errors name the file, and where it applies the key, so a user can find what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{file}: {why}")]
    Format { file: String, why: String },
    #[error("{file}: missing key '{key}'")]
    MissingKey { file: String, key: String },
    #[error("{file}: key '{key}': {why}")]
    Field {
        file: String,
        key: String,
        why: String,
    },
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

impl DataError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        DataError::Io {
            file: path.display().to_string(),
            source,
        }
    }
}
