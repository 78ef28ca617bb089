//! `stablehand-fuzz [TARGET…] [--runs N] [--seed S] [--out DIR]`: a campaign per target (all by
//! default), a table of executions, speed and findings; exit 1 if anything was found.

use stablehand_fuzz::{engine, targets};
use std::path::PathBuf;
use std::process::ExitCode;

struct Options {
    runs: u64,
    seed: u64,
    out: PathBuf,
    names: Vec<String>,
}

const USAGE: &str = "stablehand-fuzz [TARGET…] [--runs N] [--seed S] [--out DIR]";

fn options() -> Result<Options, String> {
    let mut o = Options {
        runs: 1_000_000,
        seed: 1,
        out: PathBuf::from("out/fuzz"),
        names: Vec::new(),
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |flag: &str| args.next().ok_or(format!("{flag} needs a value"));
        let number = |flag: &str, v: String| {
            v.parse::<u64>()
                .map_err(|_| format!("{flag}: '{v}' is not a number"))
        };
        match a.as_str() {
            "--runs" => o.runs = number("--runs", value("--runs")?)?,
            "--seed" => o.seed = number("--seed", value("--seed")?)?,
            "--out" => o.out = PathBuf::from(value("--out")?),
            flag if flag.starts_with('-') => return Err(format!("unknown option {flag}")),
            name => o.names.push(name.to_string()),
        }
    }
    let known: Vec<&str> = targets::ALL.iter().map(|t| t.name).collect();
    if let Some(bad) = o.names.iter().find(|n| !known.contains(&n.as_str())) {
        return Err(format!(
            "unknown target '{bad}' (targets: {})",
            known.join(", ")
        ));
    }
    Ok(o)
}

fn main() -> ExitCode {
    if std::env::args().any(|a| a == "-h" || a == "--help") {
        let all: Vec<&str> = targets::ALL.iter().map(|t| t.name).collect();
        println!("{USAGE}\ntargets: {}", all.join(", "));
        return ExitCode::SUCCESS;
    }
    let o = match options() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("stablehand-fuzz: {e}\nusage: {USAGE}");
            return ExitCode::from(2);
        }
    };
    let chosen: Vec<&engine::Target> = targets::ALL
        .iter()
        .filter(|t| o.names.is_empty() || o.names.iter().any(|n| n == t.name))
        .collect();
    println!(
        "{:<12} {:>10} {:>9} {:>8} {:>7} {:>10} {:>12}",
        "target", "execs", "execs/s", "panics", "slow", "slowest", "largest alloc"
    );
    let mut found = false;
    for t in chosen {
        let r = engine::campaign(t, o.runs, o.seed, &o.out);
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
