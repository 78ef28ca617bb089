//! A run's state kept in an object store beside its outputs (its *home*), so that a batch run
//! whose machine is gone — a pod rescheduled, a spot instance reclaimed — resumes on another
//! machine from the clips its ledger sinks finished, and two launchers never run one shard at
//! once (graph/README.md, "Failures and resume").
//!
//! The launcher works on a local state directory as always (`stablehand_graph::ledger`); the home
//! is its durable copy:
//! - **The lease** (`launcher.lease`: holder, its lease time, last renewal) is created with a
//!   conditional PUT and renewed every [`Home::renew_every`] by a PUT conditional on the version
//!   this launcher last wrote. While it is fresh another launcher is refused, with the holder's
//!   pid and host. A lease not renewed for its holder's lease time (`STABLEHAND_LEASE_S`,
//!   [`LEASE`] by default), or held by a process that is gone (on this launcher's boot and
//!   process namespace), is stale — its launcher was killed, or its machine lost — and is taken
//!   over, conditionally, so of two launchers that try, one wins. A launcher that finds its
//!   lease taken stops its run, puts nothing more and leaves the lease to its new holder; one
//!   that stops unfinished lets go of it by a last conditional write (not a delete, which could
//!   remove a new holder's). A renewal whose answer was lost is recognised by the holder's own
//!   mark in the lease, not taken for a loss.
//! - **The ledgers**: each ledger file's complete lines go up as segments,
//!   `ledgers/<node>/<byte offset>-<holder mark>.jsonl`, at every renewal and at the end; a
//!   round stops putting once half the lease has passed since its renewal. A new launcher joins
//!   them into a local state directory of its own before the graph starts, so its sources skip
//!   what is finished. A clip finished in the seconds before a kill may be computed again: its
//!   outputs already in the store are kept (exactly-once output rests on them, not on this
//!   copy); a line that arrives twice is read once.
//! - **`run.json`** (run id, generation, blamed and poison clips) goes up whole when it changes.
//!
//! A run that finishes removes its home (renewing as it goes, the lease last); one that fails or
//! is stopped keeps it and lets go of the lease. Staleness compares the holder's clock with the
//! taker's: hosts should keep NTP time.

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
    pid: u32,
    host: String,
    /// The holder's boot and process namespace (`/proc`): a pid means the same process only
    /// where both are this launcher's too (one host name may cover many pods or containers).
    machine: String,
    /// This launcher's own mark: a renewal it finds in the store is its own.
    nonce: String,
    /// The holder's lease time, in seconds: how long the lease lasts unrenewed.
    lease_s: f64,
    /// Unix time of the last renewal, in seconds (the holder's clock; 0 once let go of).
    renewed: f64,
}

impl Holder {
    fn name(&self) -> String {
        format!("pid {} on host {}", self.pid, self.host)
    }

    /// Whether another launcher may take the lease over: unrenewed for its lease time, or held
    /// by a process of this host that is gone.
    fn stale(&self) -> bool {
        let gone = self.host == hostname()
            && !self.machine.is_empty()
            && self.machine == machine()
            // SAFETY: signal 0 only asks whether the process exists.
            && unsafe { libc::kill(self.pid as i32, 0) } != 0
            && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH);
        gone || now() - self.renewed > self.lease_s
    }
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
    /// This launcher's mark in the lease and in its segments' names.
    nonce: String,
    sync: Mutex<Synced>,
}

/// What is up so far.
struct Synced {
    /// The lease's version as this launcher last wrote it; `None` once it was lost.
    lease: Option<Version>,
    /// When the lease was last renewed (this host's monotonic clock).
    renewed: std::time::Instant,
    /// Bytes of each local ledger file (by file name) already in the store.
    ledgers: BTreeMap<String, u64>,
    run_json: Vec<u8>,
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// This boot of this machine and this process namespace: where a pid names one process.
fn machine() -> String {
    let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap_or_default();
    let ns = std::fs::read_link("/proc/self/ns/pid").unwrap_or_default();
    match boot.trim() {
        "" => String::new(),
        b => format!("{b} {}", ns.display()),
    }
}

/// This launcher's lease object, renewed now (`renewed: false`: let go of).
fn lease_body(nonce: &str, lease: Duration, renewed: bool) -> Vec<u8> {
    serde_json::to_vec(&Holder {
        pid: std::process::id(),
        host: hostname(),
        machine: machine(),
        nonce: nonce.to_string(),
        lease_s: lease.as_secs_f64(),
        renewed: if renewed { now() } else { 0.0 },
    })
    .unwrap_or_default()
}

/// The lease as it is in the store, parsed (`None`: there is none, or it is not one of ours).
fn read_lease(store: &Store) -> Result<Option<(Holder, Version)>> {
    Ok(store
        .get_versioned(LEASE_OBJECT)?
        .and_then(|(b, v)| Some((serde_json::from_slice(&b).ok()?, v))))
}

impl Home {
    /// Claim the home at `store` for this launcher and copy what it holds into a local state
    /// directory of this launcher's own (`local_dir`: the home is the truth). `fresh`: discard
    /// what it holds.
    pub fn claim(store: Store, fresh: bool) -> Result<Home> {
        store.check()?;
        let lease = lease_time()?;
        let started = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let nonce = format!("{:x}-{started:x}", std::process::id());
        let version = take_lease(&store, lease, &nonce)?;
        let local = std::env::temp_dir().join(format!("stablehand-state-{nonce}"));
        let inner = Inner {
            store,
            local: local.clone(),
            lease,
            nonce,
            sync: Mutex::new(Synced {
                lease: Some(version),
                renewed: std::time::Instant::now(),
                ledgers: BTreeMap::new(),
                run_json: Vec::new(),
            }),
        };
        let filled = std::fs::create_dir_all(&local)
            .with_context(|| format!("creating the local state {}", local.display()))
            .and_then(|()| match fresh {
                true => {
                    inner.remove_all_but_the_lease()?;
                    eprintln!("[launcher] --fresh: discarded {}", inner.store.location());
                    Ok(())
                }
                false => inner.pull(),
            });
        if let Err(e) = filled {
            // Let go at once: another launcher need not wait out the lease.
            let _ = inner.release();
            let _ = std::fs::remove_dir_all(&local);
            return Err(e);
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

    /// The local state directory the launcher works on.
    pub fn local_dir(&self) -> &Path {
        &self.inner.local
    }

    /// How often the lease is renewed and the ledgers go up: every quarter of the lease, and
    /// at least every 5 s.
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

    /// The run has ended (`finished`: as `launch::finished` says): remove the home, or put up
    /// what is left and keep it for the same command to resume; then let go of the lease and
    /// remove the local state. Returns whether the run had been taken over by another launcher
    /// (then nothing of the home is touched).
    pub fn end(mut self, finished: bool) -> Result<bool> {
        if let Some((stop, thread)) = self.syncer.take() {
            stop.store(true, Ordering::SeqCst);
            let _ = thread.join();
        }
        let inner = &self.inner;
        // The lease is renewed first (each round renews): a launcher that lost it (paused past
        // it, and its nodes then finished) must not touch what is now another launcher's.
        // Rounds until everything is up, each within half a lease of its renewal.
        let mut pushed = Ok(false);
        for _ in 0..16 {
            pushed = inner.push();
            if !matches!(pushed, Ok(false)) || self.lost() {
                break;
            }
        }
        let lost = self.lost();
        let mut result = pushed.map(|_| ());
        if !lost {
            result = match (result, finished) {
                (Ok(()), true) => inner.remove_all(),
                (r, _) => r.and(inner.release()),
            };
        }
        let _ = std::fs::remove_dir_all(&inner.local);
        result.map(|()| lost)
    }
}

/// The lease time: `STABLEHAND_LEASE_S` (2 s to a day), else [`LEASE`].
fn lease_time() -> Result<Duration> {
    let Ok(v) = std::env::var("STABLEHAND_LEASE_S") else {
        return Ok(LEASE);
    };
    match v.trim().parse::<f64>() {
        Ok(s) if (2.0..=86_400.0).contains(&s) => Ok(Duration::from_secs_f64(s)),
        _ => bail!("STABLEHAND_LEASE_S='{v}': give seconds from 2 to 86400"),
    }
}

/// Create the lease, or take over a stale one; a fresh one held by another launcher is an
/// error naming it.
fn take_lease(store: &Store, lease: Duration, nonce: &str) -> Result<Version> {
    let at = store.describe(LEASE_OBJECT);
    let body = || lease_body(nonce, lease, true);
    // A lease let go of between the create and the read is created again: a few rounds.
    for _ in 0..4 {
        if let Some(v) = store.create(LEASE_OBJECT, &body())? {
            return Ok(v);
        }
        let Some((held, version)) = read_lease(store)? else {
            if store.exists(LEASE_OBJECT)? {
                bail!("{at}: not a lease this program wrote (remove it if no launcher runs)");
            }
            continue;
        };
        if held.nonce == nonce {
            return Ok(version); // our own create, whose answer was lost
        }
        let age = now() - held.renewed;
        if !held.stale() {
            bail!(
                "another launcher holds this run ({}, renewed {age:.0} s ago; {at}): wait for \
                 it to end or stop it — a launcher that died lets go after {:.0} s unrenewed \
                 (STABLEHAND_LEASE_S)",
                held.name(),
                held.lease_s
            );
        }
        if let Some(v) = store.replace(LEASE_OBJECT, &body(), &version)? {
            if held.renewed > 0.0 {
                eprintln!(
                    "[launcher] taking the run over from {} (its lease was last renewed {age:.0} \
                     s ago; it lasts {:.0} s)",
                    held.name(),
                    held.lease_s
                );
            }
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
                let whole = self.segment(node, 0);
                self.store.put(&whole, &text)?;
                for n in names.iter().filter(|n| **n != whole) {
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

    /// Renew the lease, then put up the ledgers' new complete lines and a changed `run.json`
    /// (until half the lease has passed since the renewal: what is left goes up next round).
    /// A lease another launcher has taken stops the run here.
    fn push(&self) -> Result<bool> {
        let mut sync = self.sync.lock().expect("not poisoned");
        if !self.renew(&mut sync)? {
            // Said at every round: the launcher clears its stop flag as a run starts.
            stablehand_graph::launch::stop();
            return Ok(false);
        }
        let in_time = |sync: &Synced| sync.renewed.elapsed() < self.lease / 2;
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
            if !in_time(&sync) {
                return Ok(false);
            }
            self.store.put(&self.segment(node, up), &new[..=end])?;
            sync.ledgers.insert(file.clone(), up + end as u64 + 1);
        }
        if let Ok(meta) = std::fs::read(self.local.join(RUN_JSON))
            && meta != sync.run_json
        {
            if !in_time(&sync) {
                return Ok(false);
            }
            self.store.put(RUN_JSON, &meta)?;
            sync.run_json = meta;
        }
        Ok(true)
    }

    /// Renew the lease: `false` when another launcher holds it now (said once). The renewal
    /// counts from before its request (what the lease says, give or take the clocks).
    fn renew(&self, sync: &mut Synced) -> Result<bool> {
        let Some(version) = sync.lease.clone() else {
            return Ok(false);
        };
        let asked = std::time::Instant::now();
        let body = lease_body(&self.nonce, self.lease, true);
        if let Some(v) = self.store.replace(LEASE_OBJECT, &body, &version)? {
            (sync.lease, sync.renewed) = (Some(v), asked);
            return Ok(true);
        }
        let held = read_lease(&self.store)?;
        if let Some((h, v)) = &held
            && h.nonce == self.nonce
        {
            // Our own renewal, whose answer was lost on the way: still ours.
            (sync.lease, sync.renewed) = (Some(v.clone()), asked);
            return Ok(true);
        }
        sync.lease = None;
        eprintln!(
            "[launcher] this run was taken over by {} ({}): stopping here, it goes on there",
            held.map_or("another launcher".into(), |(h, _)| h.name()),
            self.store.describe(LEASE_OBJECT)
        );
        Ok(false)
    }

    /// Let go of the lease: one last conditional write, marked as let go of, so that the next
    /// launcher takes it at once — and a lease another launcher holds by now stays its own.
    fn release(&self) -> Result<()> {
        let sync = self.sync.lock().expect("not poisoned");
        if let Some(version) = &sync.lease {
            let body = lease_body(&self.nonce, self.lease, false);
            self.store.replace(LEASE_OBJECT, &body, version)?;
        }
        Ok(())
    }

    /// The name of this launcher's segment of `node`'s ledger that starts at byte `offset` of
    /// its local file (zero-padded, so names sort as offsets do; this launcher's mark after it,
    /// so that a late segment of an earlier holder never replaces one of this one's).
    fn segment(&self, node: &str, offset: u64) -> String {
        format!("{LEDGERS}/{node}/{offset:020}-{}.jsonl", self.nonce)
    }

    /// Remove every object of the home but the lease (`--fresh`, before anything runs).
    fn remove_all_but_the_lease(&self) -> Result<()> {
        for name in self.store.list_all(None)? {
            if name != LEASE_OBJECT {
                self.store.delete(&name)?;
            }
        }
        Ok(())
    }

    /// Remove the home of a finished run, the lease last and straight after a renewal: a long
    /// run's many segments may take longer to delete than the lease lasts, so it is renewed as
    /// the removal goes, and a lease lost meanwhile is left to its new holder.
    fn remove_all(&self) -> Result<()> {
        let mut sync = self.sync.lock().expect("not poisoned");
        let every = (self.lease / 4).min(Duration::from_secs(5));
        for name in self.store.list_all(None)? {
            if sync.renewed.elapsed() >= every && !self.renew(&mut sync)? {
                return Ok(());
            }
            if name != LEASE_OBJECT {
                self.store.delete(&name)?;
            }
        }
        if self.renew(&mut sync)? {
            self.store.delete(LEASE_OBJECT)?;
        }
        Ok(())
    }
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
}
