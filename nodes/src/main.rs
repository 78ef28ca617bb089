//! `stablehand`: one multi-call binary. Each subcommand is thin wiring over the `core` crates.

mod checkpoint;
mod clips;
mod cmd;
mod corpus;
mod eval;
mod graph_file;
mod motion_report;
mod node;
mod plot;
mod progress;
mod quality_eval;
mod release;
mod report;
mod state_home;
mod training;
mod weights;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "stablehand",
    version,
    about = "Quality-aware world-space motion of both hands from egocentric observations."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the embedded-default demo (`graph/infer.yaml`): synthetic clips → the method on the
    /// embedded weights, the no-learning pipeline and the SLAM-projection baseline → metrics,
    /// report and Parquet dataset.
    Demo(cmd::demo::Args),
    /// Generate a synthetic egocentric corpus (test/demo/training data, not a benchmark).
    Synth(cmd::synth::Args),
    /// Score one hand of one clip from a JSON case file under a named protocol.
    Metrics(cmd::metrics::Args),
    /// Train the quality network, then the denoiser, from a directory of clips.
    Train(cmd::train::Args),
    /// Run a graph: every node its own supervised process.
    Run(cmd::run::Args),
    /// Run a built-in node (started by `stablehand run`); `stablehand node KIND --help` lists
    /// that kind's flags.
    #[command(disable_help_flag = true)]
    Node {
        /// ingest, fit, world, quality, sampler, baseline, metrics, parquet, record, train,
        /// calibrate (or --help).
        #[arg(allow_hyphen_values = true)]
        kind: String,
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Validate or show a graph file.
    Graph(cmd::graph::Args),
    /// The data contract: every stream's columns (type, nullability, units, check, doc).
    Schema(cmd::schema::Args),
    /// What a motion dataset holds of a corpus: done and missing clips per method.
    Dataset(cmd::dataset::Args),
    /// Facts about the networks (parameter counts of a preset).
    Model(cmd::model::Args),
    /// Benchmarks that print ratios against a baseline measured in the same run.
    Bench(cmd::bench::Args),
    /// The authors' released checkpoints: info and the parity harness (qn, gate, dit, solve).
    Release(cmd::release::Args),
    /// The real-motion development set: fit real mocap, build the release-layout clips.
    Realdev(cmd::realdev::Args),
    /// Project Aria recordings: the RGB camera's track at a video's frames, from MPS output.
    Aria(cmd::aria::Args),
}

/// Keep freed tensor buffers in the heap for reuse. glibc otherwise maps the large ones afresh
/// on every allocation and returns them on free, so each 10 MB activation of the solve pays
/// ~2,500 page faults (zeroing and cgroup accounting included) — a few percent of the solve in
/// the profile (`core/nets/README.md`). 32 MiB is glibc's largest mmap threshold on 64-bit.
fn keep_freed_memory() {
    #[cfg(target_env = "gnu")]
    // SAFETY: mallopt only sets allocator parameters; called before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

/// `stablehand help node KIND …` as `stablehand node KIND --help`: node kinds are not clap
/// subcommands (their flags are parsed by each node), so clap's own `help` cannot reach them.
fn help_for_node_kinds(mut args: Vec<std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    if args.get(1).is_some_and(|a| a == "help") && args.get(2).is_some_and(|a| a == "node") {
        args.remove(1);
        args.truncate(3);
        args.push("--help".into());
    }
    args
}

fn main() -> ExitCode {
    keep_freed_memory();
    let cli = Cli::parse_from(help_for_node_kinds(std::env::args_os().collect()));
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Metrics(a) => cmd::metrics::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::Graph(a) => cmd::graph::run(a),
        Command::Schema(a) => cmd::schema::run(a),
        Command::Dataset(a) => cmd::dataset::run(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Node { kind, args } => node::run(&kind, args),
        Command::Model(a) => cmd::model::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Release(a) => cmd::release::run(a),
        Command::Realdev(a) => cmd::realdev::run(a),
        Command::Aria(a) => cmd::aria::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            // One line for the user: the whole context chain, outermost first.
            eprintln!("error: {e:#}");
            // A replica whose dealer went away ends to be started again, whatever it had done.
            let retry = e.chain().any(|c| {
                matches!(
                    c.downcast_ref(),
                    Some(stablehand_graph::link::NodeError::DealerGone { .. })
                )
            });
            match retry {
                true => ExitCode::from(stablehand_graph::launch::EXIT_RETRY as u8),
                false => ExitCode::FAILURE,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn help_node_kind_asks_the_node_for_its_help() {
        let args = |v: &[&str]| {
            v.iter()
                .map(Into::into)
                .collect::<Vec<std::ffi::OsString>>()
        };
        let cases = [
            (
                &["sh", "help", "node", "ingest"][..],
                &["sh", "node", "ingest", "--help"][..],
            ),
            (&["sh", "help", "node"], &["sh", "node", "--help"]),
            (
                &["sh", "help", "node", "fit", "x"],
                &["sh", "node", "fit", "--help"],
            ),
            (&["sh", "help", "run"], &["sh", "help", "run"]),
            (&["sh", "node", "help"], &["sh", "node", "help"]),
        ];
        for (given, want) in cases {
            assert_eq!(help_for_node_kinds(args(given)), args(want), "{given:?}");
        }
    }
}
