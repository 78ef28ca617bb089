//! The launchers of a multi-host graph without replica sets start again together.
//!
//! In such a graph (`Graph::coordinated`) no host copes alone with a new start of another's
//! nodes: a sampler mid-clip on one host cannot take a half-sent clip again from a world node
//! started anew on the other. So every host's launcher says where it stands, on
//! `sh/{graph}/launcher/{host}`, several times a second, over a Zenoh session of its own (the
//! port after its host's publishing nodes; the graph's authentication and TLS apply):
//!
//! - **the fleet generation** it runs, and whether its nodes are running, finished or failed;
//! - a launcher whose node fails (and may restart) starts its nodes again in the next fleet
//!   generation, as does a launcher run again on a run's state (a resume); every other launcher,
//!   hearing a later generation than its own, stops its nodes and starts them in that one (not
//!   counted as a failure of its own). Each generation's Zenoh keys are its own
//!   (`Graph::in_fleet_generation`), so nothing of an old start reaches a new one; the ledger
//!   sinks' host leaves their finished clips out of each start, as on one host;
//! - a launcher whose nodes have finished waits until every host has finished the same
//!   generation (a later failure elsewhere would need its nodes again), and a launcher whose
//!   run fails for good says so, which ends the run on every host with its name;
//! - a host that has said nothing for [`SILENCE`] (`STABLEHAND_PEER_SILENCE_S`; its launcher
//!   killed and not run again, the link down) ends the run on the others, their state kept for
//!   a resume, rather than leaving them waiting for ever.

use crate::remote::{ZenohError, open_session};
use crate::spec::Graph;
use crate::wiring::{ZenohPeer, launcher_endpoint};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How often a launcher says where it stands.
const EVERY: Duration = Duration::from_millis(200);

/// How long another host's launcher may say nothing before this one takes it for gone; the
/// environment variable `STABLEHAND_PEER_SILENCE_S` sets it (seconds, 0: never).
pub const SILENCE: Duration = Duration::from_secs(120);

/// [`SILENCE`], or what `STABLEHAND_PEER_SILENCE_S` says (`None`: wait for ever).
pub fn silence() -> Option<Duration> {
    crate::launch::seconds_from_env("STABLEHAND_PEER_SILENCE_S", SILENCE)
}

/// Where a host's nodes are in their fleet generation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Running,
    Finished,
    Failed,
}

/// What a launcher says: its fleet generation and where its nodes are in it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Standing {
    pub fleet: u32,
    pub phase: Phase,
}

/// What the others said last, and when.
type Heard = BTreeMap<String, (Standing, Instant)>;

/// One host's launcher in a coordinated graph: what it says, and what it has heard the others
/// say (the latest from each, and when).
pub struct Coordinator {
    mine: Arc<Mutex<Standing>>,
    heard: Arc<Mutex<Heard>>,
    others: Vec<String>,
    stop: Arc<AtomicBool>,
    speaker: Option<std::thread::JoinHandle<()>>,
    session: zenoh::Session,
}

fn key(graph: &str, host: &str) -> String {
    format!("sh/{graph}/launcher/{host}")
}

impl Coordinator {
    /// The coordinator of `host`'s launcher, starting at fleet generation `fleet`; `None` when
    /// `graph` is not coordinated.
    pub fn open(graph: &Graph, host: &str, fleet: u32) -> Result<Option<Self>, ZenohError> {
        if !graph.coordinated() {
            return Ok(None);
        }
        let others: Vec<String> = graph
            .hosts_in_use()
            .into_iter()
            .filter(|h| *h != host)
            .map(str::to_string)
            .collect();
        let peer = ZenohPeer {
            listen: launcher_endpoint(graph, host).into_iter().collect(),
            connect: others
                .iter()
                .filter_map(|h| launcher_endpoint(graph, h))
                .collect(),
            auth: graph.auth.clone(),
            tls: graph.tls.clone(),
            key_space: format!("sh/{}/**", graph.name),
        };
        let session = open_session(&peer)?;
        let heard: Arc<Mutex<Heard>> = Arc::default();
        let prefix = format!("sh/{}/launcher/", graph.name);
        let (sink, me, all) = (heard.clone(), host.to_string(), format!("{prefix}*"));
        session
            .declare_subscriber(all.clone())
            .callback(move |s| {
                let from = s.key_expr().as_str().strip_prefix(&prefix).unwrap_or("");
                let said = serde_json::from_slice::<Standing>(&s.payload().to_bytes());
                if let (false, Ok(said)) = (from == me, said) {
                    sink.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .insert(from.to_string(), (said, Instant::now()));
                }
            })
            .background()
            .wait()
            .map_err(|e| ZenohError {
                key: all,
                why: e.to_string(),
            })?;
        let mine = Arc::new(Mutex::new(Standing {
            fleet,
            phase: Phase::Running,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let speaker = {
            let (session, mine, stop) = (session.clone(), mine.clone(), stop.clone());
            let key = key(&graph.name, host);
            std::thread::spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    let said = *mine.lock().unwrap_or_else(|p| p.into_inner());
                    let bytes = serde_json::to_vec(&said).expect("a standing serialises");
                    let _ = session.put(&key, bytes).wait();
                    std::thread::sleep(EVERY);
                }
            })
        };
        Ok(Some(Self {
            mine,
            heard,
            others,
            stop,
            speaker: Some(speaker),
            session,
        }))
    }

    /// Say this from now on.
    pub fn say(&self, standing: Standing) {
        *self.mine.lock().unwrap_or_else(|p| p.into_inner()) = standing;
    }

    fn heard(&self) -> BTreeMap<String, Standing> {
        let heard = self.heard.lock().unwrap_or_else(|p| p.into_inner());
        heard.iter().map(|(h, (s, _))| (h.clone(), *s)).collect()
    }

    /// Another host that has said nothing for longer than `limit`, with how long: one heard
    /// before, or (with `unheard_since`) one never heard since then.
    pub fn silent(
        &self,
        limit: Duration,
        unheard_since: Option<Instant>,
    ) -> Option<(String, Duration)> {
        let heard = self.heard.lock().unwrap_or_else(|p| p.into_inner());
        self.others.iter().find_map(|h| {
            let since = heard.get(h).map(|(_, at)| *at).or(unheard_since)?;
            let quiet = since.elapsed();
            (quiet > limit).then(|| (h.clone(), quiet))
        })
    }

    /// The latest fleet generation any other host has said it runs (0 before any has spoken).
    pub fn latest(&self) -> u32 {
        self.heard().values().map(|s| s.fleet).max().unwrap_or(0)
    }

    /// A host whose run has failed for good, if any.
    pub fn failed(&self) -> Option<String> {
        self.heard()
            .into_iter()
            .find(|(_, s)| s.phase == Phase::Failed)
            .map(|(h, _)| h)
    }

    /// The hosts that have not (yet) said they finished fleet generation `fleet`.
    pub fn unfinished(&self, fleet: u32) -> Vec<String> {
        let heard = self.heard();
        self.others
            .iter()
            .filter(|h| {
                heard.get(*h)
                    != Some(&Standing {
                        fleet,
                        phase: Phase::Finished,
                    })
            })
            .cloned()
            .collect()
    }
}

impl Drop for Coordinator {
    /// Say the last standing a few more times, so that the others hear it before the session
    /// closes (a host that finished last lets the others end).
    fn drop(&mut self) {
        std::thread::sleep(4 * EVERY);
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.speaker.take() {
            let _ = t.join();
        }
        let _ = self.session.close().wait();
    }
}
