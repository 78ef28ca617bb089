//! `stablehand graph check|show FILE`: validate a graph file and show what it would run;
//! `stablehand graph tap`: look at a running graph's remote edges from outside.

use crate::graph_file::{dev_shm_bytes, read_graph};
use anyhow::Result;
use stablehand_graph::Transport;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Validate; exit non-zero with one line naming the file, line and node on error.
    Check(File),
    /// Nodes, edges with their transports, and the shared memory each host needs.
    Show(File),
    /// Look at a running graph's remote (Zenoh) edges from outside: count what arrives on a key
    /// expression (and, with --publish, put samples on it); prints one JSON line.
    Tap(Tap),
}

#[derive(clap::Args)]
pub struct Tap {
    /// A Zenoh endpoint of the graph (a host's `zenoh:` address), e.g. `tcp/10.0.0.2:7447`.
    #[arg(long)]
    pub connect: String,
    /// The key expression: `sh/<graph>/<node>/<output>`, or `sh/**` for every edge.
    #[arg(long, default_value = "sh/**")]
    pub key: String,
    /// Put an empty sample on the key every 100 ms (it must be a key, not a pattern).
    #[arg(long)]
    pub publish: bool,
    /// How long to look, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Stop as soon as this many samples arrived.
    #[arg(long)]
    pub stop_after: Option<u64>,
    /// Stop once linked and every peer has gone again (the graph ended).
    #[arg(long)]
    pub until_unlinked: bool,
    /// Authenticate as this user (with --password-file and --dictionary-file, as the graph's
    /// `auth:`).
    #[arg(long, requires_all = ["password_file", "dictionary_file"])]
    pub user: Option<String>,
    #[arg(long, requires = "user")]
    pub password_file: Option<String>,
    #[arg(long, requires = "user")]
    pub dictionary_file: Option<String>,
    /// For a graph with `tls:` (a `tls/…` endpoint): the CA that signed the graph's
    /// certificates, and this tap's certificate and key (PEM).
    #[arg(long, requires_all = ["tls_certificate", "tls_key"])]
    pub tls_ca: Option<String>,
    #[arg(long, requires = "tls_ca")]
    pub tls_certificate: Option<String>,
    #[arg(long, requires = "tls_ca")]
    pub tls_key: Option<String>,
}

fn tap(t: Tap) -> Result<ExitCode> {
    use stablehand_graph::remote::{TapStop, open_session, tap};
    use stablehand_graph::wiring::ZenohPeer;
    if !(t.seconds > 0.0 && t.seconds.is_finite()) {
        anyhow::bail!("--seconds: must be positive, got {}", t.seconds);
    }
    let auth = t.user.map(|user| stablehand_graph::spec::ZenohAuth {
        user,
        password_file: t.password_file.unwrap_or_default(),
        dictionary_file: t.dictionary_file.unwrap_or_default(),
        users: vec![],
    });
    let tls = t.tls_ca.map(|ca| stablehand_graph::spec::ZenohTls {
        ca,
        certificate: t.tls_certificate.unwrap_or_default(),
        key: t.tls_key.unwrap_or_default(),
        // Present the certificate (Zenoh sends a dialler's only with mTLS on): a graph with
        // `mutual: true` demands it, one without never asks.
        mutual: true,
    });
    let session = open_session(&ZenohPeer {
        listen: vec![],
        connect: vec![t.connect.clone()],
        auth,
        tls,
        ..Default::default()
    })?;
    let seen = tap(
        &session,
        &t.key,
        t.publish,
        std::time::Duration::from_secs_f64(t.seconds),
        TapStop {
            after: t.stop_after,
            unlinked: t.until_unlinked,
        },
    )?;
    println!(
        "{}",
        serde_json::json!({"connect": t.connect, "key": t.key, "received": seen.received,
                           "published": seen.published, "peers": seen.peers})
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct File {
    pub file: PathBuf,
    /// Replace ${KEY} in the file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Shared memory available per host in bytes (default: the size of /dev/shm, when known).
    #[arg(long)]
    pub shm_bytes: Option<u64>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let (f, show) = match a.what {
        What::Check(f) => (f, false),
        What::Show(f) => (f, true),
        What::Tap(t) => return tap(t),
    };
    let g = read_graph(&f.file, &f.set, f.shm_bytes.or_else(dev_shm_bytes))?;
    if !show {
        println!(
            "{}: ok ({} nodes, {} edges)",
            f.file.display(),
            g.nodes.len(),
            g.edges.len()
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!("graph {}", g.name);
    for n in &g.nodes {
        let outs: Vec<String> = n
            .outputs
            .iter()
            .map(|o| format!("{} [{}, ≤{} B]", o.name, o.schema.name(), o.max_bytes))
            .collect();
        println!(
            "  node {:<10} host {:<8} outputs: {}",
            n.id,
            n.host,
            outs.join(", ")
        );
    }
    for e in &g.edges {
        let t = match &e.transport {
            Transport::Iceoryx2 { service } => format!("iceoryx2 {service}"),
            Transport::Zenoh { key } => format!("zenoh {key}"),
        };
        println!(
            "  edge {}/{} -> {}.{}  {:?} queue {}  via {t}",
            e.from_node, e.output, e.to_node, e.input, e.policy, e.queue
        );
    }
    for (host, bytes) in g.shm_budget() {
        println!(
            "  shared memory on {host}: {:.1} MiB",
            bytes as f64 / (1 << 20) as f64
        );
    }
    Ok(ExitCode::SUCCESS)
}
