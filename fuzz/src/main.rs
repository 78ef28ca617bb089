//! `stablehand-fuzz [TARGET…] [--runs N] [--seed S] [--out DIR]`: a campaign per target (all by
//! default), a table of executions, speed and findings; exit 1 if anything was found.

use stablehand_fuzz::{engine, targets};
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut runs: u64 = 1_000_000;
    let mut seed: u64 = 1;
    let mut out = PathBuf::from("out/fuzz");
    let mut names = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |flag: &str| {
            args.next()
                .unwrap_or_else(|| panic!("{flag} needs a value"))
        };
        match a.as_str() {
            "--runs" => runs = value("--runs").parse().expect("--runs: a number"),
            "--seed" => seed = value("--seed").parse().expect("--seed: a number"),
            "--out" => out = PathBuf::from(value("--out")),
            "-h" | "--help" => {
                let all: Vec<&str> = targets::ALL.iter().map(|t| t.name).collect();
                println!(
                    "stablehand-fuzz [TARGET…] [--runs N] [--seed S] [--out DIR]\ntargets: {}",
                    all.join(", ")
                );
                return ExitCode::SUCCESS;
            }
            name => names.push(name.to_string()),
        }
    }
    let chosen: Vec<&engine::Target> = targets::ALL
        .iter()
        .filter(|t| names.is_empty() || names.iter().any(|n| n == t.name))
        .collect();
    if chosen.len() < names.len().max(1) && !names.is_empty() {
        eprintln!("unknown target in {names:?}; run with --help for the list");
        return ExitCode::from(2);
    }
    println!(
        "{:<12} {:>10} {:>9} {:>8} {:>7} {:>10} {:>12}",
        "target", "execs", "execs/s", "panics", "slow", "slowest", "largest alloc"
    );
    let mut found = false;
    for t in chosen {
        let r = engine::campaign(t, runs, seed, &out);
        found |= r.panic_count > 0 || !r.slow.is_empty();
        println!(
            "{:<12} {:>10} {:>9.0} {:>8} {:>7} {:>8.1}ms {:>11}K",
            t.name,
            r.executions,
            r.executions as f64 / r.seconds,
            r.panic_count,
            r.slow.len(),
            r.slowest.as_secs_f64() * 1e3,
            r.largest_allocation / 1024
        );
        for (m, path) in &r.panics {
            println!("  panic: {m} (input {})", path.display());
        }
        for (d, path) in &r.slow {
            println!("  slow: {d:?} (input {})", path.display());
        }
    }
    if found {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
