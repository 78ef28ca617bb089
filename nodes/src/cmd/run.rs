//! `stablehand run GRAPH.yaml`: start every node of a graph and supervise it to the end.

use crate::state_home::{self, Home};
use anyhow::{Context, Result};
use stablehand_graph::kinds::{self, Role};
use stablehand_graph::launch;
use stablehand_graph::shard::{SHARD_ENV, Shard};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    pub graph: PathBuf,
    /// Replace ${KEY} in the graph file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Run id passed to every node (STABLEHAND_RUN_ID); default: the launcher's pid and time.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Start only the nodes of this host (one launcher per machine); default: every node here.
    #[arg(long)]
    pub host: Option<String>,
    /// Take only shard K of N of the corpus (clips by a stable hash of their id or file name);
    /// default: the array index of a Slurm job array or a Kubernetes Indexed Job, if any.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// The number of shards of a Kubernetes Indexed Job (its `completions`; Kubernetes exports
    /// only the index, `JOB_COMPLETION_INDEX`). Also `STABLEHAND_SHARD_COUNT`.
    #[arg(long, value_name = "N")]
    pub shard_count: Option<u64>,
    /// The run's state: which clips every sink has finished, so that the same command after a
    /// crash or `kill -9` of the launcher resumes where it stopped. Removed when the run
    /// finishes. A directory, default `.stablehand/runs/<graph>-<hash of the graph file, --set,
    /// shard, host>`; or an object-store prefix (`s3://…`), where it is kept (and leased to one
    /// launcher) so that the command resumes on any machine — the default when the graph's
    /// sinks write to an object store: `OUT/.stablehand/runs/<graph>-<hash>`.
    #[arg(long, value_name = "DIR|URL")]
    pub state: Option<PathBuf>,
    /// Start afresh: discard the state an interrupted run of this command left.
    #[arg(long)]
    pub fresh: bool,
}

/// The `--out` of every ledger sink of `host` (every host's, without one): where the run's
/// per-clip outputs go.
fn ledger_outputs(graph: &stablehand_graph::Graph, host: Option<&str>) -> Vec<String> {
    graph
        .nodes
        .iter()
        .filter(|n| host.is_none_or(|h| n.host == h))
        .filter(|n| n.program.role() == Some(Role::LedgerSink))
        .filter_map(|n| {
            let at = n.args.iter().position(|x| x == "--out")?;
            n.args.get(at + 1).cloned()
        })
        .collect()
}

/// The default state directory of a command: one per graph file content, `--set`, shard and host.
fn default_state(a: &Args, graph: &str, shard: &Shard) -> Result<PathBuf> {
    let text = std::fs::read(&a.graph)?;
    let shard = shard.to_string();
    let host = a.host.clone().unwrap_or_default();
    let mut parts: Vec<&[u8]> = vec![&text, shard.as_bytes(), host.as_bytes()];
    parts.extend(a.set.iter().map(|s| s.as_bytes()));
    // Each part ends in 0xff (a byte no UTF-8 text holds), so no two lists hash alike by
    // running into each other; FNV-1a stays the same across builds and machines.
    let bytes: Vec<u8> = parts
        .iter()
        .flat_map(|p| p.iter().chain(&[0xff]))
        .copied()
        .collect();
    let hash = stablehand_graph::shard::fnv1a(&bytes);
    Ok(PathBuf::from(".stablehand/runs").join(format!("{graph}-{hash:016x}")))
}

/// The shard of this run: `--shard`, else the scheduler's array index, else the whole corpus.
fn shard(a: &Args) -> Result<Shard> {
    if let Some(s) = &a.shard {
        return Shard::parse(s).map_err(|e| anyhow::anyhow!("--shard: {e}"));
    }
    let count = match (a.shard_count, std::env::var("STABLEHAND_SHARD_COUNT")) {
        (Some(n), _) => Some(n),
        (None, Ok(v)) => Some(
            v.parse()
                .map_err(|_| anyhow::anyhow!("STABLEHAND_SHARD_COUNT='{v}' is not a number"))?,
        ),
        (None, Err(_)) => None,
    };
    Ok(Shard::from_scheduler(|k| std::env::var(k).ok(), count)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .unwrap_or(Shard::ALL))
}

pub fn run(a: Args) -> Result<ExitCode> {
    let graph = crate::graph_file::read_graph(&a.graph, &a.set, None)?;
    if let Some(h) = &a.host
        && !graph.hosts.contains_key(h)
    {
        anyhow::bail!(
            "{}: no host '{h}' (hosts: {})",
            a.graph.display(),
            graph.hosts.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    crate::graph_file::preflight(&graph, &a.graph.display().to_string(), a.host.as_deref())?;
    let shard = shard(&a)?;
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let run_id = a
        .run_id
        .clone()
        .unwrap_or_else(|| format!("{}-{secs}", std::process::id()));
    if !shard.is_all() {
        eprintln!("[launcher] shard {shard}: sources take only this shard's clips");
        // SAFETY: the launcher is single-threaded until `launch::run` starts the nodes, which
        // inherit the variable.
        unsafe { std::env::set_var(SHARD_ENV, shard.to_string()) };
    }
    // The run's state: a local directory, with a home in an object store where `--state` is a
    // URL or, by default, where the ledger sinks write to one (`state_home`).
    let given_url = a
        .state
        .as_ref()
        .and_then(|d| d.to_str())
        .filter(|d| stablehand_data::store::is_url(d))
        .map(str::to_string);
    let local = match &a.state {
        Some(d) if given_url.is_none() => d.clone(),
        _ => default_state(&a, &graph.name, &shard)?,
    };
    let home_url = match (&given_url, &a.state) {
        (Some(u), _) => Some(u.clone()),
        (None, Some(_)) => None,
        (None, None) => local.file_name().and_then(|name| {
            state_home::default_home(
                &ledger_outputs(&graph, a.host.as_deref()),
                &name.to_string_lossy(),
            )
        }),
    };
    let mut home = match &home_url {
        Some(u) => Some(
            Home::claim(stablehand_data::store::Store::open(u)?, a.fresh)
                .with_context(|| format!("the run's state in {u}"))?,
        ),
        None => None,
    };
    // With a home, the launcher works on a local directory of its own, filled from it.
    let state = home.as_ref().map_or(local, |h| h.local_dir().to_path_buf());
    if let Some(h) = &mut home {
        eprintln!("[launcher] run state kept in {}", h.location());
        h.start();
    }
    if home.is_none() && a.fresh && state.exists() {
        // Never discard the state of a run that is still going.
        drop(
            stablehand_graph::ledger::RunState::open(&state)
                .map_err(|e| anyhow::anyhow!("--fresh: run state {}: {e}", state.display()))?,
        );
        std::fs::remove_dir_all(&state)?;
        eprintln!("[launcher] --fresh: discarded {}", state.display());
    }
    let ran = launch::run_with(
        &graph,
        &launch::RunOptions {
            run_id,
            host: a.host.clone(),
            state: Some(state.clone()),
        },
    );
    let kept = state.exists();
    let (kept_in, lost) = match home {
        Some(h) => {
            let location = h.location();
            let lost = h.end(launch::finished(&ran)).unwrap_or_else(|e| {
                eprintln!(
                    "[launcher] run state in {location} not brought up to date: {e:#} (the same \
                     command resumes from what is there)"
                );
                false
            });
            (location, lost)
        }
        None => (state.display().to_string(), false),
    };
    let report = ran.map_err(|e| match e {
        launch::LaunchError::Interrupted(_) if lost => {
            anyhow::anyhow!("{e}\nanother launcher has taken this run over and goes on with it")
        }
        // The state is kept for exactly this, when anything was done: say so.
        launch::LaunchError::Interrupted(_) | launch::LaunchError::NodeFailed { .. } if kept => {
            anyhow::anyhow!(
                "{e}\nthe run's state is kept in {kept_in}: the same command resumes where it \
                 stopped (--fresh starts over)"
            )
        }
        launch::LaunchError::Interrupted(_) | launch::LaunchError::NodeFailed { .. } => {
            anyhow::anyhow!("{e}\nno clip was finished: no state is kept")
        }
        e => e.into(),
    })?;
    let restarts: usize = report.restarts.iter().map(|(_, n)| n).sum();
    let on = a
        .host
        .as_deref()
        .map(|h| format!(" on host '{h}'"))
        .unwrap_or_default();
    eprintln!(
        "[launcher] graph '{}' finished{on}: {} node(s), {restarts} restart(s)",
        graph.name,
        report.usage.len()
    );
    eprint!("{}", usage_summary(&report.usage));
    Ok(ExitCode::SUCCESS)
}

/// The run summary's resource lines: each node's CPU seconds and peak memory, and the pipeline
/// overhead as a fraction of model compute (transport time inside the model nodes counts as model time, so this is a
/// lower bound on the whole graph's cost of being a graph).
pub fn usage_summary(cpu: &[launch::NodeUsage]) -> String {
    let secs = |pred: &dyn Fn(&launch::NodeUsage) -> bool| -> f64 {
        cpu.iter()
            .filter(|c| pred(c))
            .map(|c| c.cpu.as_secs_f64())
            .sum()
    };
    // Model compute is the networks and the solve; everything else built in — ingest, world
    // frame, metrics, writers, recorder — is pipeline overhead, other methods (baselines) are
    // shown apart, and `exec` nodes are the user's own.
    let role = |c: &launch::NodeUsage| c.kind.as_deref().and_then(kinds::role);
    let is_model = |c: &launch::NodeUsage| role(c) == Some(Role::Model);
    let is_method = |c: &launch::NodeUsage| role(c) == Some(Role::Method);
    let model = secs(&is_model);
    let is_pipeline = |c: &launch::NodeUsage| c.kind.is_some() && !is_model(c) && !is_method(c);
    let overhead = secs(&is_pipeline);
    let mut out = String::from("[launcher] CPU time and peak memory per node:");
    for c in cpu {
        out += &format!(
            " {} {:.2}s {:.0}MB,",
            c.node,
            c.cpu.as_secs_f64(),
            c.peak_rss as f64 / 1e6
        );
    }
    out.pop();
    out.push('\n');
    // (A host with the networks alone, as a fleet's worker, has no pipeline overhead to show.)
    if model > 0.0 && cpu.iter().any(is_pipeline) {
        out += &format!(
            "[launcher] pipeline overhead (ingest, world, metrics, writers): {overhead:.2}s = {:.2}% of model compute ({model:.2}s)\n",
            100.0 * overhead / model
        );
    }
    out
}
