//! `stablehand run GRAPH.yaml`: start every node of a graph and supervise it to the end.

use anyhow::Result;
use stablehand_graph::launch;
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
}

pub fn run(a: Args) -> Result<ExitCode> {
    let graph = crate::cmd::graph::read_graph(&a.graph, &a.set, None)?;
    if let Some(h) = &a.host
        && !graph.hosts.contains_key(h)
    {
        anyhow::bail!(
            "{}: no host '{h}' (hosts: {})",
            a.graph.display(),
            graph.hosts.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let run_id = a
        .run_id
        .unwrap_or_else(|| format!("{}-{secs}", std::process::id()));
    let report = launch::run(&graph, &run_id, a.host.as_deref())?;
    let restarts: usize = report.restarts.iter().map(|(_, n)| n).sum();
    eprintln!(
        "[launcher] graph '{}' finished: {} node(s), {restarts} restart(s)",
        graph.name,
        graph.nodes.len()
    );
    Ok(ExitCode::SUCCESS)
}
