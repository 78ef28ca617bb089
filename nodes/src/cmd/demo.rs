//! `stablehand demo`: the embedded default — `graph/infer.yaml` (compiled into the binary)
//! run through the launcher on a synthetic evaluation set: every node its own process, every
//! edge shared memory; writes `metrics.json`, `report.md`, the plots, the Parquet dataset and
//! an MCAP recording (`run.mcap`) to `--out`.

use anyhow::Result;
use stablehand_graph::launch;
use std::path::PathBuf;
use std::process::ExitCode;

/// The default pipeline, as in the repository.
pub const INFER_GRAPH: &str = include_str!("../../../graph/infer.yaml");

#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Number of synthetic evaluation clips.
    #[arg(long, default_value_t = 24)]
    pub clips: usize,
    /// Corpus seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Trained weights (`qn/`, `dit/`; default: the embedded pair), or `none` for the
    /// baselines only.
    #[arg(long, default_value = crate::weights::DEFAULT)]
    pub weights: crate::weights::WeightsArg,
    /// ODE steps of the sampler.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Scale of the sampler's start noise (1: the paper's ε ~ N(0, I); 0: deterministic).
    #[arg(long, default_value_t = 0.0)]
    pub temperature: f64,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let set = [
        format!("OUT={}", a.out.display()),
        format!("CLIPS={}", a.clips),
        format!("SEED={}", a.seed),
        format!("WEIGHTS={}", a.weights),
        format!("STEPS={}", a.steps),
        format!("TEMPERATURE={}", a.temperature),
    ];
    let graph = crate::graph_file::parse_graph(INFER_GRAPH, "graph/infer.yaml", &set, None)?;
    crate::graph_file::preflight(&graph, "graph/infer.yaml", None)?;
    eprintln!(
        "demo: {} synthetic clip(s) through graph/infer.yaml ({} processes) → {}",
        a.clips,
        graph.nodes.len(),
        a.out.display()
    );
    let report = launch::run(&graph, &format!("demo-{}", std::process::id()), None)?;
    eprint!("{}", crate::cmd::run::usage_summary(&report.usage));
    println!(
        "\nwrote {0}/metrics.json, {0}/report.md, {0}/dataset/, {0}/run.mcap (synthetic data: not a benchmark result)",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
