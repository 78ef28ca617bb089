//! The built-in nodes (`stablehand node <kind>`, started by `stablehand run`). Each is thin
//! wiring: read its inputs through the node SDK, call the core crates, send its outputs.
//!
//! Exit codes: 0 done; 1 failed (the launcher stops the graph); [`EXIT_PARTIAL`] done, but some
//! clips were reported and skipped (the graph runs to the end, then `stablehand run` fails
//! listing them).

mod baseline;
mod calibrate;
mod convert;
mod fit;
mod ingest;
mod metrics;
mod output_stage;
mod parquet;
mod quality;
mod record;
mod sampler;
mod train;
mod world;

pub use baseline::NO_LEARNING;
pub use sampler::TRUST_ALL;

use anyhow::Result;
use stablehand_graph::launch::EXIT_PARTIAL;
use std::process::ExitCode;

/// Every built-in kind once: its name in graph files and the module whose `Args` parse its
/// arguments and whose `run` runs it. `run` and `validate` are generated from this one table.
macro_rules! built_in {
    ($($name:literal => $module:ident),* $(,)?) => {
        pub const KINDS: &[&str] = &[$($name),*];

        /// Run node `kind` with `args` as `stablehand node KIND ARGS…` gives them: `--help`
        /// prints that kind's flags (exit 0), a bad argument is clap's message (exit 2).
        pub fn run(kind: &str, args: Vec<String>) -> Result<ExitCode> {
            match kind {
                $($name => $module::run(parse_or_exit(kind, args)),)*
                "-h" | "--help" | "help" => {
                    println!(
                        "Usage: stablehand node <KIND> [ARGS]...\n\nBuilt-in node kinds \
                         (`stablehand node KIND --help` for each one's flags):\n  {}",
                        KINDS.join(", ")
                    );
                    Ok(ExitCode::SUCCESS)
                }
                other => Err(unknown(other)),
            }
        }

        /// Check a built-in node's kind and arguments without running it (`graph check`, and
        /// `run` before it starts anything): an unknown kind lists the known ones, a mistyped or
        /// missing argument is clap's message for that node.
        pub fn validate(kind: &str, args: &[String]) -> Result<()> {
            match kind {
                $($name => parse::<$module::Args>(kind, args.to_vec()).map(drop),)*
                other => Err(unknown(other)),
            }
        }
    };
}

built_in! {
    "ingest" => ingest,
    "fit" => fit,
    "world" => world,
    "quality" => quality,
    "sampler" => sampler,
    "baseline" => baseline,
    "metrics" => metrics,
    "parquet" => parquet,
    "record" => record,
    "train" => train,
    "calibrate" => calibrate,
}

/// What must hold on this machine before a graph starts (`run`, `demo`): the weights quality
/// and sampler nodes name are there (`weights::WeightsArg::checked`), so a wrong path fails the
/// run before any clip, naming the node and the path. A node of another host is its launcher's.
pub fn preflight(kind: &str, args: &[String]) -> Result<()> {
    match kind {
        "quality" => quality::preflight(&parse(kind, args.to_vec())?),
        "sampler" => sampler::preflight(&parse(kind, args.to_vec())?),
        _ => Ok(()),
    }
}

fn unknown(kind: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "unknown built-in node kind '{kind}' (built-in: {})",
        KINDS.join(", ")
    )
}

/// [`parse`] for a node being started: help, version and errors are clap's own (help on
/// stdout with exit 0, an error on stderr with exit 2).
fn parse_or_exit<A: clap::Parser>(kind: &str, args: Vec<String>) -> A {
    A::try_parse_from(std::iter::once(format!("stablehand node {kind}")).chain(args))
        .unwrap_or_else(|e| e.exit())
}

fn parse<A: clap::Parser>(kind: &str, args: Vec<String>) -> Result<A> {
    Ok(A::try_parse_from(
        std::iter::once(format!("stablehand node {kind}")).chain(args),
    )?)
}

/// Clips a node reported and skipped.
#[derive(Default)]
pub struct Skipped(Vec<String>);

impl Skipped {
    pub fn report(&mut self, node: &str, why: impl std::fmt::Display) {
        let line = why.to_string();
        eprintln!("{node}: skipping: {line}");
        self.0.push(line);
    }

    pub fn exit(self, node: &str) -> ExitCode {
        if self.0.is_empty() {
            ExitCode::SUCCESS
        } else {
            eprintln!("{node}: {} clip(s) skipped:", self.0.len());
            for l in &self.0 {
                eprintln!("  {l}");
            }
            ExitCode::from(EXIT_PARTIAL)
        }
    }
}

#[cfg(test)]
mod tests {
    /// The runtime's table of roles (`stablehand_graph::kinds`) and this table of programs list
    /// the same kinds, in the same order.
    #[test]
    fn the_runtime_knows_every_built_in_kind() {
        let roles: Vec<&str> = stablehand_graph::kinds::BUILT_IN
            .iter()
            .map(|(k, _)| *k)
            .collect();
        assert_eq!(roles, super::KINDS);
    }
}
