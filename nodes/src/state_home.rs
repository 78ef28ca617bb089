//! A run's state kept in an object store beside its outputs (its *home*), so that a batch run
//! whose machine is gone — a pod rescheduled, a spot instance reclaimed — resumes on another
//! machine from the clips its ledger sinks finished, and two launchers never run one shard at
//! once (graph/README.md, "Failures and resume").
//!
//! The launcher works on a local state directory as always (`stablehand_graph::ledger`); the home
//! is its durable copy:
//! - **The lease** (`launcher.lease`: holder and last renewal) is created with a conditional PUT
//!   and renewed every [`Home::renew_every`] by a PUT conditional on the version this launcher
//!   last wrote. While it is fresh another launcher is refused, with the holder's pid and host.
//!   A lease not renewed for the lease time (`STABLEHAND_LEASE_S`, [`LEASE`] by default) is
//!   stale — its launcher was killed, or its machine lost — and is taken over, conditionally, so
//!   of two launchers that try, one wins. A launcher that finds its lease taken stops its run.
//! - **The ledgers**: each ledger file's complete lines go up as segments,
//!   `ledgers/<node>/<byte offset>.jsonl`, at every renewal and at the end. A new launcher joins
//!   them into its local ledgers before the graph starts, so its sources skip what is finished.
//!   A clip finished in the seconds before a kill may be computed again: its outputs already in
//!   the store are kept (exactly-once output rests on them, not on this copy).
//! - **`run.json`** (run id, generation, blamed and poison clips) goes up whole when it changes.
//!
//! A run that finishes (or leaves nothing a resume would keep) removes its home; one that fails
//! or is stopped keeps it and lets go of the lease.

use anyhow::{Context, Result, bail};
use stablehand_data::store::{Store, Version};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

/// How long a lease lasts unrenewed before another launcher may take it over.
pub const LEASE: Duration = Duration::from_secs(60);

const LEASE_OBJECT: &str = "launcher.lease";
const LEDGERS: &str = "ledgers";
const RUN_JSON: &str = "run.json";

/// What the lease object says.
#[derive(serde::Serialize, serde::Deserialize)]
struct Holder {
    holder: String,
    /// Unix time of the last renewal, in seconds (the holder's clock).
    renewed: f64,
}

/// A run's home, claimed by this launcher.
pub struct Home {
    inner: Arc<Inner>,
    syncer: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

struct Inner {
    store: Store,
    local: PathBuf,
    lease: Duration,
    sync: Mutex<Synced>,
}

/// What is up so far.
struct Synced {
    /// The lease's version as this launcher last wrote it; `None` once it was lost.
    lease: Option<Version>,
    /// Bytes of each local ledger file (by file name) already in the store.
    ledgers: BTreeMap<String, u64>,
    run_json: Vec<u8>,
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn me() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    format!("pid {} on host {}", std::process::id(), host.trim())
}

fn lease_body() -> Vec<u8> {
    serde_json::to_vec(&Holder {
        holder: me(),
        renewed: now(),
    })
    .unwrap_or_default()
}

impl Home {
    /// Claim the home at `store` for this launcher and copy what it holds into the local state
    /// directory `local` (emptied first: the home is the truth). `fresh`: discard what it holds.
    pub fn claim(store: Store, local: &Path, fresh: bool) -> Result<Home> {
        store.check()?;
        let lease = lease_time();
        let version = take_lease(&store, lease)?;
        let inner = Inner {
            store,
            local: local.to_path_buf(),
            lease,
            sync: Mutex::new(Synced {
                lease: Some(version),
                ledgers: BTreeMap::new(),
                run_json: Vec::new(),
            }),
        };
        if local.exists() {
            std::fs::remove_dir_all(local)
                .with_context(|| format!("emptying the local state {}", local.display()))?;
        }
        std::fs::create_dir_all(local)
            .with_context(|| format!("creating the local state {}", local.display()))?;
        if fresh {
            inner.remove_all_but_the_lease()?;
            eprintln!("[launcher] --fresh: discarded {}", inner.store.location());
        } else {
            inner.pull()?;
        }
        Ok(Home {
            inner: Arc::new(inner),
            syncer: None,
        })
    }

    /// Where the home is, as messages name it.
    pub fn location(&self) -> String {
        self.inner.store.location()
    }

    /// How often the lease is renewed and the ledgers go up: a quarter of the lease, at most
    /// every 5 s.
    pub fn renew_every(&self) -> Duration {
        (self.inner.lease / 4).min(Duration::from_secs(5))
    }

    /// Start renewing the lease and putting the ledgers up, in the background.
    pub fn start(&mut self) {
        let stop = Arc::new(AtomicBool::new(false));
        let (inner, every, flag) = (self.inner.clone(), self.renew_every(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::SeqCst) {
                let t0 = std::time::Instant::now();
                while t0.elapsed() < every && !flag.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(50));
                }
                if !flag.load(Ordering::SeqCst)
                    && let Err(e) = inner.push()
                {
                    eprintln!("[launcher] run state: {e:#} (tried again in {every:?})");
                }
            }
        });
        self.syncer = Some((stop, thread));
    }

    /// Whether another launcher has taken the lease over (this one's run was stopped).
    pub fn lost(&self) -> bool {
        self.inner.sync.lock().is_ok_and(|s| s.lease.is_none())
    }

    /// The run has ended: put up what is left and keep the home (the local state is still
    /// there: the run failed or was stopped, and the same command resumes it) or remove it (the
    /// launcher removed the local state: the run finished). Then let go of the lease.
    pub fn end(mut self) -> Result<()> {
        if let Some((stop, thread)) = self.syncer.take() {
            stop.store(true, Ordering::SeqCst);
            let _ = thread.join();
        }
        let inner = &self.inner;
        // The lease is renewed first: a launcher that lost it (paused past it, and its nodes
        // then finished) must not touch what is now another launcher's.
        inner.push()?;
        if self.lost() {
            return Ok(());
        }
        if !inner.local.exists() {
            inner.remove_all_but_the_lease()?;
        }
        inner.store.delete(LEASE_OBJECT)?;
        Ok(())
    }
}

/// The lease time: `STABLEHAND_LEASE_S`, else [`LEASE`].
fn lease_time() -> Duration {
    std::env::var("STABLEHAND_LEASE_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| *v > 0.0)
        .map_or(LEASE, Duration::from_secs_f64)
}

/// Create the lease, or take over a stale one; a fresh one held by another launcher is an
/// error naming it.
fn take_lease(store: &Store, lease: Duration) -> Result<Version> {
    let at = store.describe(LEASE_OBJECT);
    // A lease let go of between the create and the read is created again: a few rounds.
    for _ in 0..4 {
        if let Some(v) = store.create(LEASE_OBJECT, &lease_body())? {
            return Ok(v);
        }
        let Some((bytes, version)) = store.get_versioned(LEASE_OBJECT)? else {
            continue;
        };
        let held: Holder = serde_json::from_slice(&bytes)
            .with_context(|| format!("{at}: not a lease this program wrote"))?;
        let age = now() - held.renewed;
        if age < lease.as_secs_f64() {
            bail!(
                "another launcher holds this run ({}, renewed {age:.0} s ago; {at}): wait for \
                 it to end or stop it — a launcher that died lets go after {:.0} s unrenewed \
                 (STABLEHAND_LEASE_S)",
                held.holder,
                lease.as_secs_f64()
            );
        }
        if let Some(v) = store.replace(LEASE_OBJECT, &lease_body(), &version)? {
            eprintln!(
                "[launcher] taking the run over from {} (its lease was last renewed {age:.0} s \
                 ago, more than {:.0} s)",
                held.holder,
                lease.as_secs_f64()
            );
            return Ok(v);
        }
    }
    bail!("{at}: another launcher took this run's lease first")
}

impl Inner {
    /// Copy the home's ledgers and `run.json` into the (empty) local state; a ledger in many
    /// segments goes back up as one.
    fn pull(&self) -> Result<()> {
        let mut segments: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for name in self.store.list_all(Some(LEDGERS))? {
            if let Some((node, _)) = name
                .strip_prefix(&format!("{LEDGERS}/"))
                .and_then(|r| r.split_once('/'))
            {
                segments.entry(node.to_string()).or_default().push(name);
            }
        }
        let mut sync = self.sync.lock().expect("not poisoned");
        let mut finished: Option<std::collections::BTreeSet<String>> = None;
        for (node, names) in &segments {
            let mut text = Vec::new();
            for n in names {
                text.extend(self.store.get(n)?);
            }
            let file = format!("{node}.jsonl");
            stablehand_data::write_atomic(&self.local.join(&file), &text)?;
            if names.len() > 1 {
                // Joined, then the parts removed: a kill in between leaves lines twice, which a
                // ledger reads once.
                self.store.put(&segment(node, 0), &text)?;
                for n in names.iter().filter(|n| **n != segment(node, 0)) {
                    self.store.delete(n)?;
                }
            }
            sync.ledgers.insert(file, text.len() as u64);
            let done = stablehand_graph::ledger::Ledger::at(&self.local, node).clips();
            finished = Some(match finished {
                Some(f) => f.intersection(&done).cloned().collect(),
                None => done,
            });
        }
        let clips = finished.map_or(0, |f| f.len());
        if self.store.exists(RUN_JSON)? {
            let bytes = self.store.get(RUN_JSON)?;
            stablehand_data::write_atomic(&self.local.join(RUN_JSON), &bytes)?;
            sync.run_json = bytes;
        }
        if !sync.run_json.is_empty() || clips > 0 {
            eprintln!(
                "[launcher] run state from {}: {clips} clip(s) finished there",
                self.store.location()
            );
        }
        Ok(())
    }

    /// Renew the lease, then put up the ledgers' new complete lines and a changed `run.json`.
    /// A lease another launcher has taken stops the run here.
    fn push(&self) -> Result<()> {
        let mut sync = self.sync.lock().expect("not poisoned");
        let Some(version) = sync.lease.clone() else {
            return Ok(());
        };
        match self.store.replace(LEASE_OBJECT, &lease_body(), &version)? {
            Some(v) => sync.lease = Some(v),
            None => {
                sync.lease = None;
                let holder = self
                    .store
                    .get_versioned(LEASE_OBJECT)
                    .ok()
                    .flatten()
                    .and_then(|(b, _)| serde_json::from_slice::<Holder>(&b).ok())
                    .map_or("another launcher".to_string(), |h| h.holder);
                eprintln!(
                    "[launcher] this run was taken over by {holder} ({}): stopping here, it goes \
                     on there",
                    self.store.describe(LEASE_OBJECT)
                );
                stablehand_graph::launch::stop();
                return Ok(());
            }
        }
        let files = std::fs::read_dir(&self.local)
            .into_iter()
            .flatten()
            .flatten();
        for file in files.map(|e| e.file_name().to_string_lossy().into_owned()) {
            let Some(node) = file.strip_suffix(".jsonl") else {
                continue;
            };
            let Ok(text) = std::fs::read(self.local.join(&file)) else {
                continue; // gone: the run finished
            };
            let up = sync.ledgers.get(&file).copied().unwrap_or(0);
            let new = text.get(up as usize..).unwrap_or_default();
            // Complete lines only: a line being written goes up with the next round.
            let Some(end) = new.iter().rposition(|b| *b == b'\n') else {
                continue;
            };
            self.store.put(&segment(node, up), &new[..=end])?;
            sync.ledgers.insert(file.clone(), up + end as u64 + 1);
        }
        if let Ok(meta) = std::fs::read(self.local.join(RUN_JSON))
            && meta != sync.run_json
        {
            self.store.put(RUN_JSON, &meta)?;
            sync.run_json = meta;
        }
        Ok(())
    }

    /// Remove every object of the home but the lease.
    fn remove_all_but_the_lease(&self) -> Result<()> {
        for name in self.store.list_all(None)? {
            if name != LEASE_OBJECT {
                self.store.delete(&name)?;
            }
        }
        Ok(())
    }
}

/// The name of the segment of `node`'s ledger that starts at byte `offset` (zero-padded, so
/// names sort as offsets do).
fn segment(node: &str, offset: u64) -> String {
    format!("{LEDGERS}/{node}/{offset:020}.jsonl")
}

/// The default home of a run whose ledger sinks write to an object store: beside their outputs
/// (the longest prefix their `--out` URLs share), `<that>/.stablehand/runs/<name>`; `None` when
/// none of them writes to one.
pub fn default_home(outs: &[String], name: &str) -> Option<String> {
    let urls: Vec<&String> = outs
        .iter()
        .filter(|o| stablehand_data::store::is_url(o))
        .collect();
    let first = urls.first()?;
    let parts = |u: &str| -> Vec<String> {
        u.trim_end_matches('/')
            .split('/')
            .map(str::to_string)
            .collect()
    };
    let mut shared = parts(first);
    for u in &urls[1..] {
        let p = parts(u);
        let n = shared.iter().zip(&p).take_while(|(a, b)| a == b).count();
        // Outputs in different buckets: beside the first one's.
        if n >= 3 {
            shared.truncate(n);
        }
    }
    Some(format!("{}/.stablehand/runs/{name}", shared.join("/")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_home_is_beside_the_outputs_the_ledger_sinks_share() {
        let outs = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            default_home(&outs(&["s3://b/run-1", "s3://b/run-1/dataset"]), "infer-1"),
            Some("s3://b/run-1/.stablehand/runs/infer-1".into())
        );
        assert_eq!(
            default_home(&outs(&["s3://b/x/metrics/", "s3://b/x/dataset"]), "g"),
            Some("s3://b/x/.stablehand/runs/g".into())
        );
        assert_eq!(
            default_home(&outs(&["gs://one/a", "gs://two/b"]), "g"),
            Some("gs://one/a/.stablehand/runs/g".into()),
            "different buckets: beside the first"
        );
        assert_eq!(
            default_home(&outs(&["out/demo", "out/demo/dataset"]), "g"),
            None
        );
    }

    #[test]
    fn segments_sort_as_their_offsets() {
        assert!(segment("m", 9) < segment("m", 10));
        assert!(segment("m", 99_999) < segment("m", 1_000_000));
    }
}
