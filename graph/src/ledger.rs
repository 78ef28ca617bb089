//! A run's state on disk: what makes a graph's output exactly-once through node failures and
//! through a new launcher after the old one died (graph/README.md, "Failures and resume").
//!
//! - **Ledgers.** A sink that writes per-clip results (`parquet`, `metrics`) appends one JSON
//!   line per finished clip to `<state>/<node>.jsonl`, after its output for that clip is durable
//!   (fsync). A torn last line (the sink was killed while writing it) is ignored: that clip is
//!   simply not finished.
//! - **Complete clips** are those every ledger sink of the graph has. Each start of the graph
//!   (a generation) writes them, and the poisoned ones, to `<state>/skip`; the source reads it
//!   and does not send them again.
//! - **Current clip.** Every node marks the clip it is working on in `<state>/<node>.current`
//!   (the SDK does it as a clip is handed over, and clears it at the clip's end), so a node that
//!   dies on the same clip again and again — a poison clip — is told apart from one that was
//!   merely killed.
//! - **`run.json`** keeps the run id (a resumed run writes the same one), the generation, and
//!   the failure count and verdict of each blamed clip.
//!
//! Without [`STATE_ENV`] (a node started by hand) every function here does nothing.

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The environment variable that carries the state directory to every node.
pub const STATE_ENV: &str = "STABLEHAND_STATE";

/// The run's state directory as the node was given it.
fn state_dir() -> Option<PathBuf> {
    std::env::var_os(STATE_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

fn node_id() -> Option<String> {
    std::env::var("STABLEHAND_NODE_ID").ok()
}

/// How often a node under a launcher touches its heartbeat file.
pub const HEARTBEAT_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// The heartbeat file of `node` under a state directory (`<state>/heartbeat/<node>`): its
/// modification time is the node's last sign of life.
pub fn heartbeat_path(dir: &Path, node: &str) -> PathBuf {
    dir.join("heartbeat").join(node)
}

/// Start this process's heartbeat (once; a no-op outside a launcher): a thread that touches
/// [`heartbeat_path`] every [`HEARTBEAT_EVERY`], so the launcher can tell a node that stopped
/// (SIGSTOP, a hung machine) from one that waits for input.
pub fn start_heartbeat() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    let (Some(dir), Some(node)) = (state_dir(), node_id()) else {
        return;
    };
    STARTED.call_once(|| {
        let path = heartbeat_path(&dir, &node);
        let _ = std::fs::create_dir_all(path.parent().unwrap_or(&dir));
        std::thread::spawn(move || {
            loop {
                let touched = std::fs::File::options()
                    .create(true)
                    .truncate(false)
                    .write(true)
                    .open(&path)
                    .and_then(|f| f.set_modified(std::time::SystemTime::now()));
                if touched.is_err() {
                    return; // the state is gone: the run is over
                }
                std::thread::sleep(HEARTBEAT_EVERY);
            }
        });
    });
}

/// Seconds since the heartbeat of `node` under `dir` was last touched (`None`: it has none).
pub fn heartbeat_age(dir: &Path, node: &str) -> Option<std::time::Duration> {
    let m = std::fs::metadata(heartbeat_path(dir, node))
        .ok()?
        .modified()
        .ok()?;
    Some(m.elapsed().unwrap_or_default())
}

/// The clips a source must not send again (complete or poisoned), from `<state>/skip`.
pub fn skipped_clips() -> BTreeSet<String> {
    state_dir()
        .and_then(|d| std::fs::read_to_string(d.join("skip")).ok())
        .map(|t| t.lines().map(str::to_string).collect())
        .unwrap_or_default()
}

/// Write `text` to `path` through a temporary file and a rename.
fn replace(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

/// The number of clips of this run's source (`<state>/total`), for the launcher's progress line.
pub fn note_total(clips: usize) {
    if let Some(dir) = state_dir() {
        let _ = replace(&dir.join("total"), &clips.to_string());
    }
}

/// How many clips this node's `output` has ended (`<state>/<node>.<output>.ended`), for the
/// progress line of a host whose work leaves it (a replica's host has no sink).
pub fn note_ended(output: &str, clips: u64) {
    if let (Some(dir), Some(node)) = (state_dir(), node_id()) {
        let _ = replace(
            &dir.join(format!("{node}.{output}.ended")),
            &clips.to_string(),
        );
    }
}

/// Fault injection for tests: `STABLEHAND_FAILPOINT=<node>:<clip>` aborts that node as it
/// takes that clip, every time (a poison clip).
pub const FAILPOINT_ENV: &str = "STABLEHAND_FAILPOINT";

/// Mark the clip this node is working on (`None`: between clips).
pub fn mark_current(clip: Option<&str>) {
    if let (Some(dir), Some(node)) = (state_dir(), node_id()) {
        let _ = replace(
            &dir.join(format!("{node}.current")),
            clip.unwrap_or_default(),
        );
    }
    if let (Some(c), Ok(point), Some(node)) = (clip, std::env::var(FAILPOINT_ENV), node_id())
        && point.split_once(':') == Some((node.as_str(), c))
    {
        eprintln!("{node}: {FAILPOINT_ENV}: aborting on clip '{c}'");
        std::process::abort();
    }
}

/// One line of a ledger.
#[derive(Serialize, Deserialize)]
struct Line<T> {
    clip: String,
    value: T,
}

/// A sink's ledger: what it has finished, and anything it needs to remember of each clip.
pub struct Ledger {
    path: PathBuf,
}

impl Ledger {
    /// This node's ledger, when it runs under a launcher with a state directory.
    pub fn from_env() -> Option<Self> {
        let (dir, node) = (state_dir()?, node_id()?);
        Some(Self {
            path: dir.join(format!("{node}.jsonl")),
        })
    }

    /// The ledger of `node` under `dir`.
    pub fn at(dir: &Path, node: &str) -> Self {
        Self {
            path: dir.join(format!("{node}.jsonl")),
        }
    }

    /// Every entry recorded so far, in order; the first one of a clip recorded twice. Lines
    /// that do not parse as `T` (a torn last line) are left out.
    pub fn entries<T: DeserializeOwned>(&self) -> Vec<(String, T)> {
        let Ok(text) = std::fs::read_to_string(&self.path) else {
            return Vec::new();
        };
        let mut seen = BTreeSet::new();
        text.lines()
            .filter_map(|l| serde_json::from_str::<Line<T>>(l).ok())
            .filter(|l| seen.insert(l.clip.clone()))
            .map(|l| (l.clip, l.value))
            .collect()
    }

    /// The clips recorded so far.
    pub fn clips(&self) -> BTreeSet<String> {
        self.entries::<serde_json::Value>()
            .into_iter()
            .map(|(c, _)| c)
            .collect()
    }

    /// Record `clip` as finished, durably, and clear the node's current clip.
    pub fn commit<T: Serialize>(&self, clip: &str, value: &T) -> std::io::Result<()> {
        let mut line = serde_json::to_string(&Line {
            clip: clip.to_string(),
            value,
        })?;
        line.push('\n');
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(&self.path)?;
        // A torn last line (a writer killed mid-line) is ended first, or this line would join
        // it and be lost with it.
        if ends_torn(&mut f)? {
            line.insert(0, '\n');
        }
        // One write of the whole line: a kill leaves at most a torn last line.
        f.write_all(line.as_bytes())?;
        f.sync_data()?;
        mark_current(None);
        Ok(())
    }
}

/// Whether `f` is non-empty and does not end with a newline.
fn ends_torn(f: &mut std::fs::File) -> std::io::Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    if f.metadata()?.len() == 0 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-1))?;
    let mut last = [0u8];
    f.read_exact(&mut last)?;
    Ok(last[0] != b'\n')
}

/// What `run.json` keeps across generations and launchers.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunMeta {
    pub run_id: String,
    /// Starts of the graph so far (0 before the first).
    pub generation: u32,
    /// Failures each clip was blamed for (the clip a node was working on when it died) since
    /// a clip last finished.
    pub blamed: BTreeMap<String, u32>,
    /// Clips skipped as poison, with the node that kept dying on them.
    pub poison: BTreeMap<String, String>,
    /// The fleet generation of the last start in a coordinated multi-host graph
    /// (`coordinate`; 0 elsewhere).
    #[serde(default)]
    pub fleet: u32,
}

/// The launcher's side of the state directory, held by one launcher at a time.
pub struct RunState {
    pub dir: PathBuf,
    /// The open lock file: its `flock` is the claim, released by the kernel however the
    /// launcher ends (a `kill -9` included), so a lock is never stale.
    _lock: std::fs::File,
}

/// The lock file in a state directory; it holds the holder's pid, host and start time.
pub const LOCK_FILE: &str = "launcher.lock";

impl RunState {
    /// Open (creating) the state directory and claim it: a second launcher on the same
    /// directory is refused with the first one's pid and host (`ErrorKind::WouldBlock`).
    pub fn open(dir: &Path) -> std::io::Result<Self> {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        std::fs::create_dir_all(dir)?;
        let path = dir.join(LOCK_FILE);
        let mut lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            return Err(std::io::Error::new(
                std::io::ErrorKind::WouldBlock,
                format!(
                    "another launcher is running on this state directory ({}): wait for it to \
                     end, stop it, or give this run its own --state",
                    holder.trim()
                ),
            ));
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let since = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        lock.set_len(0)?;
        write!(
            lock,
            "pid {} on host {}, since Unix time {since}",
            std::process::id(),
            host.trim()
        )?;
        Ok(Self {
            dir: dir.to_path_buf(),
            _lock: lock,
        })
    }

    /// The state a previous launcher left, if any.
    pub fn load(&self) -> Option<RunMeta> {
        let text = std::fs::read_to_string(self.dir.join("run.json")).ok()?;
        serde_json::from_str(&text).ok()
    }

    pub fn save(&self, meta: &RunMeta) -> std::io::Result<()> {
        replace(
            &self.dir.join("run.json"),
            &serde_json::to_string_pretty(meta)?,
        )
    }

    /// Clips every one of `sinks` has finished (none when there is no sink).
    pub fn complete(&self, sinks: &[&str]) -> BTreeSet<String> {
        let mut sets = sinks.iter().map(|s| Ledger::at(&self.dir, s).clips());
        let Some(first) = sets.next() else {
            return BTreeSet::new();
        };
        sets.fold(first, |acc, s| acc.intersection(&s).cloned().collect())
    }

    /// The clip `node` was working on when it stopped, if any.
    pub fn current(&self, node: &str) -> Option<String> {
        std::fs::read_to_string(self.dir.join(format!("{node}.current")))
            .ok()
            .filter(|c| !c.is_empty())
    }

    /// Whether `node` has taken or sent a clip since this generation started (its mark exists).
    pub fn took_a_clip(&self, node: &str) -> bool {
        self.dir.join(format!("{node}.current")).exists()
    }

    /// Forget every node's current clip (before a new generation starts).
    pub fn clear_current(&self, nodes: &[&str]) {
        for n in nodes {
            let _ = std::fs::remove_file(self.dir.join(format!("{n}.current")));
        }
    }

    /// What the sources of the next generation skip.
    pub fn write_skip(&self, clips: &BTreeSet<String>) -> std::io::Result<()> {
        let mut text = String::new();
        for c in clips {
            text += c;
            text.push('\n');
        }
        replace(&self.dir.join("skip"), &text)
    }

    /// The source's clip count, when the source on this host has said.
    pub fn total(&self) -> Option<usize> {
        let text = std::fs::read_to_string(self.dir.join("total")).ok()?;
        text.trim().parse().ok()
    }

    /// Clips `node`'s `output` has ended in this run (0 before its first).
    pub fn ended(&self, node: &str, output: &str) -> u64 {
        std::fs::read_to_string(self.dir.join(format!("{node}.{output}.ended")))
            .ok()
            .and_then(|t| t.trim().parse().ok())
            .unwrap_or(0)
    }

    /// Whether a resume would gain anything: some ledger has a finished clip, or some clip has
    /// been blamed for a failure (its count decides when it becomes poison).
    pub fn holds_progress(&self) -> bool {
        let ledgers = std::fs::read_dir(&self.dir).into_iter().flatten().flatten();
        let finished = ledgers
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
            .any(|p| {
                let node = p.file_stem().unwrap_or_default().to_string_lossy();
                !Ledger::at(&self.dir, &node).clips().is_empty()
            });
        finished
            || self
                .load()
                .is_some_and(|m| !m.blamed.is_empty() || !m.poison.is_empty())
    }

    /// The run finished: its state is no longer needed (a new command is a new run).
    pub fn remove(&self) -> std::io::Result<()> {
        std::fs::remove_dir_all(&self.dir)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_launcher_holds_a_state_directory_and_its_end_frees_it() {
        let dir = std::env::temp_dir().join(format!("stablehand-lock-{}", std::process::id()));
        let first = RunState::open(&dir).unwrap();
        let e = RunState::open(&dir)
            .err()
            .expect("a second claim is refused");
        assert_eq!(e.kind(), std::io::ErrorKind::WouldBlock);
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        drop(first);
        let again = RunState::open(&dir).unwrap();
        again.remove().unwrap();
    }

    #[test]
    fn a_torn_last_line_is_not_a_finished_clip() {
        let dir = std::env::temp_dir().join(format!("ledger-{}", std::process::id()));
        let state = RunState::open(&dir).unwrap();
        let a = Ledger::at(&dir, "a");
        a.commit("c1", &1u32).unwrap();
        a.commit("c2", &2u32).unwrap();
        a.commit("c1", &9u32).unwrap();
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(dir.join("a.jsonl"))
            .unwrap();
        f.write_all(br#"{"clip":"c3","val"#).unwrap();
        assert_eq!(
            a.entries::<u32>(),
            vec![("c1".to_string(), 1), ("c2".to_string(), 2)]
        );
        // The next commit after the torn line is kept (a restarted sink's first clip).
        a.commit("c3", &3u32).unwrap();
        assert_eq!(a.entries::<u32>().last(), Some(&("c3".to_string(), 3)));
        Ledger::at(&dir, "b").commit("c2", &()).unwrap();
        let done = state.complete(&["a", "b"]);
        assert_eq!(done.into_iter().collect::<Vec<_>>(), vec!["c2"]);
        assert!(state.complete(&[]).is_empty());
        state.remove().unwrap();
        assert!(!dir.exists());
    }

    #[test]
    fn a_state_holds_progress_once_a_clip_is_finished_or_blamed() {
        let dir = std::env::temp_dir().join(format!("progress-{}", std::process::id()));
        let state = RunState::open(&dir).unwrap();
        assert!(!state.holds_progress(), "a fresh state");
        // A torn line only: still nothing finished.
        std::fs::write(dir.join("parquet.jsonl"), br#"{"clip":"c1","va"#).unwrap();
        assert!(!state.holds_progress(), "a torn line");
        Ledger::at(&dir, "parquet").commit("c1", &()).unwrap();
        assert!(state.holds_progress(), "a finished clip");
        std::fs::remove_file(dir.join("parquet.jsonl")).unwrap();
        let mut meta = RunMeta::default();
        meta.blamed.insert("c2".into(), 1);
        state.save(&meta).unwrap();
        assert!(state.holds_progress(), "a blamed clip");
        state.remove().unwrap();
    }
}
