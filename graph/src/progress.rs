//! The launcher's progress line for its host: clips done (of the source's total, where the
//! source runs on this host), rate and time left, every few seconds while clips finish. A clip
//! is done on a host when every node whose work leaves the host has finished it: a sink's ledger
//! has it, or a node whose outputs are all read elsewhere (a replica's sampler) has ended it.

use crate::ledger::{Ledger, RunState};
use crate::spec::{Graph, Node, Program};
use std::time::{Duration, Instant};

/// Seconds between progress lines (default 10).
pub const PROGRESS_ENV: &str = "STABLEHAND_PROGRESS_S";

enum Finisher {
    /// A sink with a ledger.
    Ledger(String),
    /// A node and its outputs, all read on other hosts.
    Outputs(String, Vec<String>),
}

pub struct Progress {
    host: String,
    finishers: Vec<Finisher>,
    every: Duration,
    next: Instant,
    /// When the first clip of this launcher's run was seen done, and how many were done then.
    first: Option<(Instant, usize)>,
    shown: usize,
}

impl Progress {
    /// The progress of `nodes` (this launcher's) on `host`; `None` when none of them says.
    pub fn new(graph: &Graph, nodes: &[&Node], host: &str) -> Option<Self> {
        let read_here = |n: &Node, output: &str| {
            graph.edges.iter().any(|e| {
                e.from_node == n.id
                    && e.output == output
                    && graph
                        .nodes
                        .iter()
                        .any(|c| c.id == e.to_node && c.host == n.host)
            })
        };
        let finishers: Vec<Finisher> = nodes
            .iter()
            .filter_map(|n| match &n.program {
                p if p.role() == Some(crate::kinds::Role::LedgerSink) => {
                    Some(Finisher::Ledger(n.id.clone()))
                }
                Program::BuiltIn(_) if !n.outputs.is_empty() => {
                    let outs: Vec<String> = n.outputs.iter().map(|o| o.name.clone()).collect();
                    (!outs.iter().any(|o| read_here(n, o)))
                        .then(|| Finisher::Outputs(n.id.clone(), outs))
                }
                _ => None,
            })
            .collect();
        if finishers.is_empty() {
            return None;
        }
        let every = std::env::var(PROGRESS_ENV)
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|s| *s > 0.0)
            .map_or(Duration::from_secs(10), Duration::from_secs_f64);
        Some(Self {
            host: host.to_string(),
            finishers,
            every,
            next: Instant::now() + every,
            first: None,
            shown: 0,
        })
    }

    fn done(&self, state: &RunState) -> usize {
        self.finishers
            .iter()
            .map(|f| match f {
                Finisher::Ledger(n) => Ledger::at(&state.dir, n).clips().len(),
                Finisher::Outputs(n, outs) => outs
                    .iter()
                    .map(|o| state.ended(n, o) as usize)
                    .min()
                    .unwrap_or(0),
            })
            .min()
            .unwrap_or(0)
    }

    /// The progress line, when one is due and clips finished since the last.
    pub fn tick(&mut self, state: &RunState) -> Option<String> {
        if self.first.is_none() {
            // Clips an earlier start of the run finished do not count towards the rate.
            self.first = Some((Instant::now(), self.done(state)));
        }
        if Instant::now() < self.next {
            return None;
        }
        self.next = Instant::now() + self.every;
        let done = self.done(state);
        let (since, at_start) = self.first.expect("set above");
        if done == self.shown || done == 0 {
            return None;
        }
        self.shown = done;
        let secs = since.elapsed().as_secs_f64();
        let rate = (done - at_start) as f64 / secs.max(1e-9);
        let rate_text = if done > at_start {
            format!(", {rate:.2} clips/s")
        } else {
            String::new()
        };
        Some(match state.total() {
            Some(total) if total > 0 => {
                let eta = if done > at_start && done < total {
                    format!(", ETA {:.0} s", (total - done) as f64 / rate)
                } else {
                    String::new()
                };
                format!(
                    "[launcher] progress {}: {done}/{total} clip(s) ({:.0}%){rate_text}{eta}",
                    self.host,
                    100.0 * done as f64 / total as f64
                )
            }
            _ => format!(
                "[launcher] progress {}: {done} clip(s){rate_text}",
                self.host
            ),
        })
    }
}
