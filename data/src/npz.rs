//! NumPy `.npz` archives (zip of `.npy` members, stored or deflated) and atomic file writes.

use crate::DataError;
use crate::array::Array;
use crate::npy::{read_npy, write_npy};
use std::collections::BTreeMap;
use std::io::{Cursor, Read, Write};
use std::path::Path;

/// The arrays of one archive by key (member name without `.npy`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Npz {
    pub file: String,
    pub arrays: BTreeMap<String, Array>,
}

impl Npz {
    pub fn new(file: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            arrays: BTreeMap::new(),
        }
    }

    pub fn insert(&mut self, key: &str, a: Array) {
        self.arrays.insert(key.to_string(), a);
    }

    /// An array that must exist, with an error naming the file and the key.
    pub fn get(&self, key: &str) -> Result<&Array, DataError> {
        self.arrays.get(key).ok_or_else(|| DataError::MissingKey {
            file: self.file.clone(),
            key: key.to_string(),
        })
    }

    /// A numeric array that must have exactly `shape` (use `usize::MAX` as a wildcard).
    pub fn numbers(&self, key: &str, shape: &[usize]) -> Result<&[f64], DataError> {
        let a = self.get(key)?;
        let ok = a.shape.len() == shape.len()
            && a.shape
                .iter()
                .zip(shape)
                .all(|(&g, &e)| e == usize::MAX || g == e);
        if !ok {
            let show = |s: &[usize]| {
                s.iter()
                    .map(|&d| {
                        if d == usize::MAX {
                            "*".into()
                        } else {
                            d.to_string()
                        }
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            return Err(self.field_error(
                key,
                format!("expected shape [{}], got [{}]", show(shape), show(&a.shape)),
            ));
        }
        a.as_f64()
            .ok_or_else(|| self.field_error(key, "expected a numeric array, got strings".into()))
    }

    /// A learned-feature array of `shape` (wildcards allowed): finite, with a last axis W > 0;
    /// returned flat as f32 with W.
    pub fn features(&self, key: &str, shape: &[usize]) -> Result<(Vec<f32>, usize), DataError> {
        let v = self.numbers(key, shape)?;
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(self.field_error(key, format!("non-finite value at flat index {i}")));
        }
        let w = self.get(key)?.shape.last().copied().unwrap_or(0);
        if w == 0 {
            return Err(self.field_error(key, "feature width is 0".into()));
        }
        Ok((v.iter().map(|&x| x as f32).collect(), w))
    }

    pub fn field_error(&self, key: &str, why: String) -> DataError {
        DataError::Field {
            file: self.file.clone(),
            key: key.to_string(),
            why,
        }
    }

    /// Parse archive bytes; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, DataError> {
        let bad = |why: String| DataError::Format {
            file: name.to_string(),
            why,
        };
        let mut zip = zip::ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| bad(format!("not a readable .npz (zip) archive: {e}")))?;
        let mut out = Npz::new(name);
        for i in 0..zip.len() {
            let mut member = zip
                .by_index(i)
                .map_err(|e| bad(format!("member {i}: {e}")))?;
            let member_name = member
                .name()
                .map_err(|e| bad(format!("member {i}: {e}")))?
                .to_string();
            // The declared size is outside data: reserve at most 64 MiB up front and let the
            // real (bounded) decompressed length grow the buffer.
            let mut buf = Vec::with_capacity(member.size().min(1 << 26) as usize);
            member
                .read_to_end(&mut buf)
                .map_err(|e| bad(format!("member {member_name}: {e}")))?;
            let key = member_name
                .strip_suffix(".npy")
                .unwrap_or(&member_name)
                .to_string();
            let array = read_npy(&buf, &format!("{name}:{member_name}"))?;
            out.arrays.insert(key, array);
        }
        Ok(out)
    }

    pub fn read(path: &Path) -> Result<Self, DataError> {
        let bytes = crate::read_file(path)?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Serialise as a deflate-compressed archive (what `np.savez_compressed` writes).
    pub fn to_bytes(&self) -> Result<Vec<u8>, DataError> {
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        let err = |e: String| DataError::Format {
            file: self.file.clone(),
            why: e,
        };
        for (key, a) in &self.arrays {
            zip.start_file(format!("{key}.npy"), opts)
                .map_err(|e| err(e.to_string()))?;
            zip.write_all(&write_npy(a))
                .map_err(|e| err(e.to_string()))?;
        }
        Ok(zip.finish().map_err(|e| err(e.to_string()))?.into_inner())
    }

    /// Write atomically: a temporary file beside `path`, then a rename.
    pub fn write(&self, path: &Path) -> Result<(), DataError> {
        write_atomic(path, &self.to_bytes()?)
    }
}

/// Write `bytes` to `path` so that readers see either the old file or the whole new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    let tmp = temp_path(path);
    let result = (|| {
        // Locked until the file is renamed and closed: what tells `remove_stale_temps` that
        // this writer still runs, whatever its pid has become.
        let mut f = create_locked(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        // The rename itself survives a power cut only once the directory is synced.
        std::fs::File::open(dir)?.sync_all()
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        DataError::io(path, e)
    })
}

/// Create (truncate) the staging file `tmp` and lock it, so that another process's
/// [`remove_stale_temps`] leaves it alone. A sweep can remove the file between its creation and
/// the lock (it is unlocked then); so once locked, the file must still be the one at `tmp`, or
/// it is created again. Best effort on a file system without locks: the write goes on, and the
/// sweep, unable to lock either, keeps the file.
pub fn create_locked(tmp: &Path) -> std::io::Result<std::fs::File> {
    for _ in 0..8 {
        let f = std::fs::File::create(tmp)?;
        if f.lock().is_err() || is_at(&f, tmp) {
            return Ok(f);
        }
    }
    Err(std::io::Error::other(format!(
        "{}: removed while being created, again and again",
        tmp.display()
    )))
}

/// Whether the open file `f` is the one `path` names now (not removed, not replaced).
fn is_at(f: &std::fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (f.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => (a.dev(), a.ino()) == (b.dev(), b.ino()),
        _ => false,
    }
}

/// Where an atomic write of `path` stages its bytes: `.{name}.tmp-{pid}` beside it.
pub fn temp_path(path: &Path) -> std::path::PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}", std::process::id()))
}

/// Remove what atomic writes of processes that no longer run left in `dir` (a writer killed
/// between staging and rename); returns how many. Every writer locks its staged file
/// (`create_locked`) and the kernel drops the lock when the writer ends, so a staged file this
/// sweep can lock is stale and one it cannot is another writer's, live, whatever the pid in its
/// name says: the pid is the writer's in its own pid namespace (a container's) and may be
/// reused within moments. Only where the file system has no locks, and for
/// staged directories, does the pid decide: kept while a process of that pid runs.
pub fn remove_stale_temps(dir: &Path) -> usize {
    remove_stale_temps_of(dir, |_| true)
}

/// [`remove_stale_temps`] for the staged files of the outputs `owns` names (by the output's
/// file name): a writer sharing its directory with another's sweeps only its own.
pub fn remove_stale_temps_of(dir: &Path, owns: impl Fn(&str) -> bool) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix('.')
            .and_then(|n| n.rsplit_once(".tmp-"))
            .filter(|(output, _)| owns(output))
            .and_then(|(_, p)| p.parse::<u32>().ok())
        else {
            continue;
        };
        let p = e.path();
        let alive = || Path::new(&format!("/proc/{pid}")).exists();
        let gone = if p.is_dir() {
            if alive() {
                continue;
            }
            std::fs::remove_dir_all(&p)
        } else {
            let Ok(f) = std::fs::File::open(&p) else {
                continue;
            };
            match f.try_lock() {
                // Held through the removal, so a writer that is just locking its fresh file
                // gets it only once it is gone, and makes another (`create_locked`). The file
                // locked must still be the one the name gives: a writer that has just renamed
                // it away may already have staged its next one under the same name.
                Ok(()) if is_at(&f, &p) => std::fs::remove_file(&p),
                Ok(()) => continue,
                Err(std::fs::TryLockError::WouldBlock) => continue,
                Err(std::fs::TryLockError::Error(_)) if alive() => continue,
                Err(std::fs::TryLockError::Error(_)) => std::fs::remove_file(&p),
            }
        };
        removed += usize::from(gone.is_ok());
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_named_errors() {
        let mut z = Npz::new("clip.npz");
        z.insert("a", Array::f64(&[2, 2], vec![1.0, 2.0, 3.0, 4.0]));
        z.insert("id", Array::string("x"));
        let back = Npz::from_bytes(&z.to_bytes().unwrap(), "clip.npz").unwrap();
        assert_eq!(back, z);
        assert_eq!(
            back.numbers("a", &[2, usize::MAX]).unwrap(),
            &[1.0, 2.0, 3.0, 4.0]
        );
        let e = back.numbers("a", &[3, 2]).unwrap_err().to_string();
        assert!(
            e.contains("clip.npz") && e.contains("'a'") && e.contains("[3, 2]"),
            "{e}"
        );
        let e = back.get("missing").unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
    }

    #[test]
    fn truncated_archive_is_an_error() {
        let mut z = Npz::new("t.npz");
        z.insert("a", Array::f64(&[100], vec![0.5; 100]));
        let b = z.to_bytes().unwrap();
        assert!(Npz::from_bytes(&b[..b.len() / 2], "t.npz").is_err());
    }

    #[test]
    fn atomic_write_leaves_no_temporaries() {
        let dir = std::env::temp_dir().join(format!("sh-npz-{}", std::process::id()));
        let p = dir.join("x.npz");
        let mut z = Npz::new("x.npz");
        z.insert("v", Array::f64(&[1], vec![1.0]));
        z.write(&p).unwrap();
        assert_eq!(Npz::read(&p).unwrap().arrays, z.arrays);
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1);
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// A sweep running beside a live writer never takes its staged file: thousands of atomic
    /// writes with another thread sweeping the directory all the while all land.
    #[test]
    fn a_sweep_beside_a_live_writer_loses_no_write() {
        let dir = std::env::temp_dir().join(format!("sweep-race-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let sweeper = {
            let (dir, stop) = (dir.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    remove_stale_temps(&dir);
                }
            })
        };
        let failed = (0..3000)
            .filter(|i| write_atomic(&dir.join("m.json"), format!("{i}").as_bytes()).is_err())
            .count();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        sweeper.join().unwrap();
        assert_eq!(failed, 0, "writes lost to the sweep");
        assert_eq!(std::fs::read_to_string(dir.join("m.json")).unwrap(), "2999");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn stale_temps_of_dead_writers_are_removed_and_live_ones_kept() {
        let dir = std::env::temp_dir().join(format!("stale-temps-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Beyond pid_max (2²² on Linux): never a live process; ours is alive.
        let dead = dir.join(".a.parquet.tmp-999999999");
        let live = super::temp_path(&dir.join("b.parquet"));
        // A live pid whose staged file nobody locks: a dead writer whose pid was reused.
        let reused = super::temp_path(&dir.join("d.parquet"));
        std::fs::write(&dead, b"x").unwrap();
        std::fs::write(&live, b"x").unwrap();
        let writing = std::fs::File::open(&live).unwrap();
        writing.lock().unwrap();
        std::fs::write(&reused, b"x").unwrap();
        // A live writer in another pid namespace: its pid means nothing here, its lock does.
        let sandboxed = dir.join(".e.mcap.tmp-999999997");
        std::fs::write(&sandboxed, b"x").unwrap();
        let recording = std::fs::File::open(&sandboxed).unwrap();
        recording.lock().unwrap();
        std::fs::create_dir_all(dir.join(".ckpt.tmp-999999998")).unwrap();
        std::fs::write(dir.join("c.parquet"), b"x").unwrap();
        assert_eq!(super::remove_stale_temps(&dir), 3);
        assert!(!dead.exists() && !reused.exists());
        assert!(live.exists() && sandboxed.exists() && dir.join("c.parquet").exists());
        drop((writing, recording));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
