//! File formats for stablehand: NumPy `.npy`/`.npz`, Python pickles (the MANO model files), the
//! clip format written by `stablehand synth`, the dataset sources (StableHand release caches, raw
//! ARCTIC, HOT3D-Clips tars, Project Aria MPS folders), MCAP recordings and the Parquet motion dataset. The embedded default data set lives beside this
//! crate in `data/` (see `data/README.md`).

pub mod arctic;
pub mod aria;
pub mod array;
mod aws_profile;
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
pub mod store;
pub mod tar;
pub mod torch_pt;

pub use clip_file::ClipFile;
pub use npz::{
    Npz, create_locked, remove_stale_temps, remove_stale_temps_of, temp_path, write_atomic,
};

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
    /// An object store's answer (the object's URL; never a credential).
    #[error("{location}: {why}")]
    Store { location: String, why: String },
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

/// The largest input file read, in bytes (default 8 GiB; [`set_max_file_bytes`]).
static MAX_FILE_BYTES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(8 << 30);

/// Bound every later [`read_file`] of this process to `bytes` (the ingest's `--max-file-mb`).
pub fn set_max_file_bytes(bytes: u64) {
    MAX_FILE_BYTES.store(bytes, std::sync::atomic::Ordering::Relaxed);
}

/// The bound of [`set_max_file_bytes`] (input objects are held to it too).
pub fn max_file_bytes() -> u64 {
    MAX_FILE_BYTES.load(std::sync::atomic::Ordering::Relaxed)
}

/// The bytes of an input file, bounded: only a regular file (a link is followed) is read — a
/// FIFO, device or socket is refused before it is opened, so an endless or blocking one can
/// neither fill memory nor hang the reader — and one larger than the bound is refused, the
/// read itself stopping at the bound should the file grow meanwhile.
pub fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    read_bounded(path, max_file_bytes())
}

fn read_bounded(path: &Path, max: u64) -> Result<Vec<u8>, DataError> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| DataError::io(path, e))?;
    let refuse = |why: String| DataError::Format {
        file: path.display().to_string(),
        why,
    };
    if !meta.is_file() {
        return Err(refuse(format!(
            "not a regular file ({}): only regular files are read",
            file_kind(&meta.file_type())
        )));
    }
    if meta.len() > max {
        return Err(refuse(format!(
            "{} bytes, more than the {max}-byte limit on one input file (--max-file-mb)",
            meta.len()
        )));
    }
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    f.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| DataError::io(path, e))?;
    if bytes.len() as u64 > max {
        return Err(refuse(format!(
            "grew past the {max}-byte limit on one input file while it was read"
        )));
    }
    Ok(bytes)
}

/// [`read_file`] as UTF-8 text.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    String::from_utf8(read_file(path)?).map_err(|_| DataError::Format {
        file: path.display().to_string(),
        why: "not UTF-8 text".into(),
    })
}

fn file_kind(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_bounded_regular_files_are_read() {
        let d = std::env::temp_dir().join(format!("stablehand-read-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let file = d.join("a.npz");
        std::fs::write(&file, b"0123456789").unwrap();
        assert_eq!(read_file(&file).unwrap(), b"0123456789");
        // A link to an endless device, a FIFO and a directory: refused by kind, at once.
        let zero = d.join("zero.npz");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let fifo = d.join("fifo.npz");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        assert!(made.unwrap().success());
        for (p, kind) in [
            (&zero, "character device"),
            (&fifo, "FIFO"),
            (&d, "directory"),
        ] {
            let e = read_file(p).unwrap_err().to_string();
            assert!(
                e.contains(kind) && e.contains(&p.display().to_string()),
                "{e}"
            );
        }
        // Over the bound: refused, naming the limit.
        let e = read_bounded(&file, 4).unwrap_err().to_string();
        assert!(e.contains("4-byte limit"), "{e}");
        std::fs::remove_dir_all(d).unwrap();
    }
}
