//! The built-in nodes (`stablehand node <kind>`, started by `stablehand run`). Each is thin
//! wiring: read its inputs through the node SDK, call the core crates, send its outputs.
//!
//! Exit codes: 0 done; 1 failed (the launcher stops the graph); [`EXIT_PARTIAL`] done, but some
//! clips were reported and skipped (the graph runs to the end, then `stablehand run` fails
//! listing them).

mod baseline;
mod calibrate;
mod convert;
mod ingest;
mod metrics;
mod parquet;
mod quality;
mod record;
mod sampler;
mod train;
mod world;

use anyhow::Result;
use stablehand_graph::launch::EXIT_PARTIAL;
use std::process::ExitCode;

pub const KINDS: &[&str] = &[
    "ingest",
    "world",
    "quality",
    "sampler",
    "baseline",
    "metrics",
    "parquet",
    "record",
    "train",
    "calibrate",
];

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

pub fn run(kind: &str, args: Vec<String>) -> Result<ExitCode> {
    match kind {
        "ingest" => ingest::run(parse(kind, args)?),
        "world" => world::run(parse(kind, args)?),
        "quality" => quality::run(parse(kind, args)?),
        "sampler" => sampler::run(parse(kind, args)?),
        "baseline" => baseline::run(parse(kind, args)?),
        "metrics" => metrics::run(parse(kind, args)?),
        "parquet" => parquet::run(parse(kind, args)?),
        "record" => record::run(parse(kind, args)?),
        "train" => train::run(parse(kind, args)?),
        "calibrate" => calibrate::run(parse(kind, args)?),
        other => anyhow::bail!(
            "unknown built-in node '{other}' (built-in: {})",
            KINDS.join(", ")
        ),
    }
}
