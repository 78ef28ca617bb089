//! `stablehand bench fleet`: the fleet graph (`graph/fleet.yaml`: capture, and quality + sampler
//! on a replica set) across network namespaces on this machine with 1, 2, 3 … replica hosts,
//! beside the same nodes on one host (iceoryx2 only), all in the same run: clips per second, CPU
//! seconds per clip, bytes on the wire per clip, and what the Zenoh hop costs per clip relative
//! to the model's compute. Needs root and iproute2 (network namespaces).

use anyhow::{Context, Result, bail};
use stablehand_graph::netns::Lan;
use std::path::Path;
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Clips per run.
    #[arg(long, default_value_t = 12)]
    pub clips: usize,
    /// ODE steps of the sampler.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Replica counts to run.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub replicas: Vec<usize>,
    /// Weights directory (default: the embedded ones).
    #[arg(long)]
    pub weights: Option<String>,
    #[arg(long)]
    pub json: bool,
}

const FLEET: &str = include_str!("../../../graph/fleet.yaml");

/// `graph/fleet.yaml` with `k` worker hosts `gpu1…gpuk` (addresses `${GPUi}`) in its set.
pub fn fleet_graph(k: usize) -> String {
    let mut out = String::new();
    for line in FLEET.lines() {
        let t = line.trim_start();
        if t.starts_with("gpu1:") || t.starts_with("gpu2:") {
            continue;
        }
        if t.starts_with("workers:") {
            for i in 1..=k {
                out += &format!("  gpu{i}: {{ zenoh: \"tcp/${{GPU{i}}}:7457\" }}\n");
            }
            let names: Vec<String> = (1..=k).map(|i| format!("gpu{i}")).collect();
            out += &format!("  workers: {{ replicas: [{}] }}\n", names.join(", "));
            continue;
        }
        out += line;
        out.push('\n');
    }
    out
}

/// The same nodes on one host: no `hosts:` section, no `host:` lines, every edge iceoryx2.
pub fn one_host_graph() -> String {
    let mut out = String::new();
    let mut in_hosts = false;
    for line in FLEET.lines() {
        if line.starts_with("hosts:") {
            in_hosts = true;
            continue;
        }
        if in_hosts && line.starts_with("  ") {
            continue;
        }
        in_hosts = false;
        if line.trim_start().starts_with("host:") {
            continue;
        }
        out += line;
        out.push('\n');
    }
    out
}

/// One run's figures.
#[derive(Clone, Debug, serde::Serialize)]
struct Run {
    setup: String,
    replicas: usize,
    wall_s: f64,
    /// Every node's CPU time, and the quality network's and the sampler's.
    cpu_s: f64,
    model_cpu_s: f64,
    wire_bytes: u64,
}

/// CPU seconds per node from a launcher's run summary (`[launcher] CPU time and peak memory
/// per node: a 1.00s 20MB, b …`).
fn node_cpu(log: &str) -> Vec<(String, f64)> {
    let Some(line) = log
        .lines()
        .find_map(|l| l.split("CPU time and peak memory per node:").nth(1))
    else {
        return Vec::new();
    };
    line.split(',')
        .filter_map(|e| {
            let mut w = e.split_whitespace();
            let node = w.next()?.to_string();
            let cpu: f64 = w.next()?.strip_suffix('s')?.parse().ok()?;
            Some((node, cpu))
        })
        .collect()
}

fn is_model(node: &str) -> bool {
    node.starts_with("quality") || node.starts_with("sampler")
}

fn settings(a: &Args, out: &Path) -> Vec<String> {
    let mut s = vec![
        format!("OUT={}", out.display()),
        format!("CLIPS={}", a.clips),
        format!("STEPS={}", a.steps),
    ];
    if let Some(w) = &a.weights {
        s.push(format!("WEIGHTS={w}"));
    }
    s.into_iter().flat_map(|s| ["--set".into(), s]).collect()
}

/// Wait for launchers; their logs, or an error naming the host that failed.
fn finish(children: Vec<(String, std::process::Child)>) -> Result<Vec<String>> {
    let mut logs = Vec::new();
    for (host, c) in children {
        let o = c.wait_with_output()?;
        let log = String::from_utf8_lossy(&o.stderr).to_string();
        if !o.status.success() {
            bail!("host {host} failed:\n{log}");
        }
        logs.push(log);
    }
    Ok(logs)
}

fn figures(setup: &str, replicas: usize, wall_s: f64, logs: &[String], wire_bytes: u64) -> Run {
    let cpu: Vec<(String, f64)> = logs.iter().flat_map(|l| node_cpu(l)).collect();
    Run {
        setup: setup.into(),
        replicas,
        wall_s,
        cpu_s: cpu.iter().map(|(_, c)| c).sum(),
        model_cpu_s: cpu
            .iter()
            .filter(|(n, _)| is_model(n))
            .map(|(_, c)| c)
            .sum(),
        wire_bytes,
    }
}

fn one_host(a: &Args, dir: &Path) -> Result<Run> {
    let graph = dir.join("one-host.yaml");
    std::fs::write(&graph, one_host_graph())?;
    let exe = std::env::current_exe()?;
    let start = Instant::now();
    let child = Command::new(exe)
        .arg("run")
        .arg(&graph)
        .args(settings(a, &dir.join("one-host")))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let logs = finish(vec![("local".into(), child)])?;
    Ok(figures(
        "one host",
        1,
        start.elapsed().as_secs_f64(),
        &logs,
        0,
    ))
}

fn fleet(a: &Args, dir: &Path, k: usize) -> Result<Run> {
    let graph = dir.join(format!("fleet-{k}.yaml"));
    std::fs::write(&graph, fleet_graph(k))?;
    let lan = Lan::new(&format!("fb{}x{k}", std::process::id() % 10_000), k + 1)?;
    let mut addrs = vec![
        "--set".to_string(),
        format!("CAPTURE={}", lan.hosts[0].addr),
    ];
    for i in 1..=k {
        addrs.extend(["--set".into(), format!("GPU{i}={}", lan.hosts[i].addr)]);
    }
    let before: Vec<u64> = lan.hosts.iter().map(|h| h.rx_bytes()).collect();
    let exe = std::env::current_exe()?;
    let out = dir.join(format!("fleet-{k}"));
    let start = Instant::now();
    let mut children = Vec::new();
    for (i, h) in lan.hosts.iter().enumerate() {
        let host = if i == 0 {
            "capture".to_string()
        } else {
            format!("gpu{i}")
        };
        let child = h
            .command(&exe)
            .arg("run")
            .arg(&graph)
            .args(["--host", &host])
            .args(&addrs)
            .args(settings(a, &out))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()?;
        children.push((host, child));
    }
    let logs = finish(children)?;
    let wall = start.elapsed().as_secs_f64();
    let wire: u64 = lan
        .hosts
        .iter()
        .zip(&before)
        .map(|(h, b)| h.rx_bytes().saturating_sub(*b))
        .sum();
    Ok(figures("fleet", k, wall, &logs, wire))
}

pub fn run(a: Args) -> Result<ExitCode> {
    let dir = std::env::temp_dir().join(format!("stablehand-bench-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| {
        let base = one_host(&a, &dir).context("the one-host run")?;
        let mut runs = vec![base.clone()];
        for &k in &a.replicas {
            runs.push(fleet(&a, &dir, k).with_context(|| format!("the fleet of {k}"))?);
        }
        Ok::<_, anyhow::Error>(runs)
    })();
    let _ = std::fs::remove_dir_all(&dir);
    let runs = result?;
    print(&a, &runs);
    Ok(ExitCode::SUCCESS)
}

fn print(a: &Args, runs: &[Run]) {
    let clips = a.clips as f64;
    let base = &runs[0];
    let per_clip = |r: &Run| r.cpu_s / clips;
    if a.json {
        println!("{}", serde_json::to_string_pretty(runs).unwrap_or_default());
    }
    table!(
        a.json,
        "{} clips of 150 frames, {} ODE steps, on {} CPU core(s); every host a network namespace \
         on this machine, so replicas share its cores: clips/s measures the graph's overhead and \
         parallelism, not a fleet's throughput (clips per CPU-second is the per-core figure)",
        a.clips,
        a.steps,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    table!(
        a.json,
        "{:>9} {:>8} {:>8} {:>8} {:>10} {:>11} {:>11} {:>12} {:>12}",
        "setup",
        "replicas",
        "wall s",
        "clips/s",
        "× 1 host",
        "CPU s/clip",
        "clips/CPU-s",
        "wire kB/clip",
        "hop/compute"
    );
    for r in runs {
        let hop = (per_clip(r) - per_clip(base)) / (base.model_cpu_s / clips).max(1e-9);
        table!(
            a.json,
            "{:>9} {:>8} {:>8.1} {:>8.3} {:>10.2} {:>11.3} {:>11.3} {:>12.0} {:>11.2}%",
            r.setup,
            r.replicas,
            r.wall_s,
            clips / r.wall_s,
            base.wall_s / r.wall_s,
            per_clip(r),
            clips / r.cpu_s.max(1e-9),
            r.wire_bytes as f64 / clips / 1e3,
            100.0 * hop
        );
    }
    table!(
        a.json,
        "hop/compute: the CPU time per clip above the one-host run (Zenoh sessions, dealing, \
         merging, TCP), as a share of the model's CPU time per clip on one host"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn load(text: &str, vars: &[(&str, &str)]) -> stablehand_graph::Graph {
        let vars: HashMap<String, String> = vars
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        stablehand_graph::load(text, "bench", &vars, None).unwrap()
    }

    #[test]
    fn the_benchmarks_graphs_are_the_fleet_graph_with_k_workers_and_on_one_host() {
        let g = load(
            &fleet_graph(3),
            &[("GPU1", "a"), ("GPU2", "b"), ("GPU3", "c")],
        );
        assert_eq!(g.replica_sets.len(), 1);
        assert_eq!(g.replica_sets[0].hosts, ["gpu1", "gpu2", "gpu3"]);
        let samplers = g.nodes.iter().filter(|n| n.id.starts_with("sampler@"));
        assert_eq!(samplers.count(), 3);
        let one = load(&one_host_graph(), &[]);
        assert!(one.replica_sets.is_empty());
        assert!(one.nodes.iter().all(|n| n.host == "local"));
        let ids = |g: &stablehand_graph::Graph| {
            let mut v: Vec<String> = g
                .nodes
                .iter()
                .map(|n| n.id.split('@').next().unwrap().to_string())
                .collect();
            v.sort();
            v.dedup();
            v
        };
        assert_eq!(ids(&g), ids(&one));
        let log = "[launcher] CPU time and peak memory per node: sampler@gpu1 3.25s 300MB, world 0.50s 20MB\n";
        assert_eq!(
            node_cpu(log),
            [
                ("sampler@gpu1".to_string(), 3.25),
                ("world".to_string(), 0.5)
            ]
        );
    }
}
