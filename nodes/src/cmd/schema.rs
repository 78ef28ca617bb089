//! `stablehand schema`: the data contract as its tables declare it (`schemas/src/rows.rs`), for
//! people (a table per stream) and for other languages (`--json`).

use anyhow::{Result, bail};
use stablehand_schemas::{SCHEMA_VERSION, Stream};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Streams to show (default: all): landmarks, observations, world_observations, quality,
    /// motion, metrics, control, motion_dataset.
    streams: Vec<String>,
    /// One JSON document: {version, streams: [{name, units, frame, columns: [...]}]}.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut streams = Vec::new();
    for name in &a.streams {
        match Stream::ALL.into_iter().find(|s| s.name() == name) {
            Some(s) => streams.push(s),
            None => bail!(
                "unknown stream '{name}' (streams: {})",
                Stream::ALL.map(Stream::name).join(", ")
            ),
        }
    }
    if streams.is_empty() {
        streams = Stream::ALL.to_vec();
    }
    if a.json {
        let doc = serde_json::json!({
            "version": SCHEMA_VERSION,
            "streams": streams.iter().map(|s| {
                let (units, frame) = s.conventions();
                serde_json::json!({"name": s.name(), "units": units, "frame": frame, "columns": s.describe()})
            }).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(ExitCode::SUCCESS);
    }
    for s in streams {
        let (units, frame) = s.conventions();
        println!("## {} (version {SCHEMA_VERSION})", s.name());
        if !units.is_empty() {
            println!("{units}; {frame}");
        }
        println!();
        println!("| column | type | null | units | check | doc |");
        println!("|---|---|---|---|---|---|");
        for c in s.describe() {
            let null = if c.nullable { "yes" } else { "" };
            let check = match c.check {
                "unit" => "in [0, 1]",
                "non_negative" => "finite, ≥ 0",
                other => other,
            };
            println!(
                "| {} | {} | {null} | {} | {} | {} |",
                c.name, c.ty, c.units, check, c.doc
            );
        }
        println!();
    }
    Ok(ExitCode::SUCCESS)
}
