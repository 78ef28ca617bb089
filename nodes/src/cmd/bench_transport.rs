//! `stablehand bench transport`: one-way latency of Arrow frames over (a) a local iceoryx2
//! edge, (b) a Zenoh TCP edge between two network namespaces joined by a veth pair (Zenoh shared
//! memory off; a peer process in the second namespace decodes each message and replies with the
//! time it had it, so the latency is one-way; on loopback when namespaces cannot be made), and
//! (c) a plain memcpy of the same bytes (the floor), all measured in the same run.

use anyhow::Result;
use arrow_array::{Array, FixedSizeListArray, Float32Array};
use stablehand_geometry::state::STATE_DIM;
use stablehand_graph::netns::Link;
use stablehand_graph::remote::{ZenohPublisher, ZenohSubscriber, open_session};
use stablehand_graph::shm::{EdgeConfig, ShmPublisher, ShmSubscriber};
use stablehand_graph::wiring::{ZenohEdge, ZenohPeer};
use stablehand_schemas::ipc::encode_stream;
use stablehand_schemas::rows::JOINTS_DIM;
use stablehand_schemas::rows::{MotionRow, Rows};
use std::process::ExitCode;
use std::time::Instant;
use zenoh::Wait;

#[derive(clap::Args)]
pub struct Args {
    /// Messages per size.
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    #[arg(long)]
    pub json: bool,
    /// Measure Zenoh on loopback instead of across two network namespaces.
    #[arg(long)]
    pub loopback: bool,
}

/// The hidden peer of the Zenoh leg: run in the second namespace by the benchmark itself.
#[derive(clap::Args)]
pub struct PeerArgs {
    /// Endpoint to listen on, e.g. `tcp/10.77.3.2:7447`.
    #[arg(long)]
    pub listen: String,
    #[arg(long)]
    pub key: String,
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut zenoh = ZenohLeg::start(a.loopback)?;
    let sizes = [4usize << 10, 64 << 10, 1 << 20, 4 << 20, 16 << 20];
    let row_bytes = (STATE_DIM + JOINTS_DIM) * 4 + 16;
    let mut records = Vec::new();
    table!(
        a.json,
        "{:>20} {:>9} {:>10} {:>10} {:>11} {:>12} {:>10} {:>8}",
        "transport",
        "bytes",
        "p50 (us)",
        "p99 (us)",
        "p99.9 (us)",
        "memcpy p50",
        "x memcpy",
        "copies"
    );
    for &size in &sizes {
        let n = (size / row_bytes).max(1);
        let rows: Vec<MotionRow> = (0..n)
            .map(|i| MotionRow {
                clip_id: "bench".into(),
                frame: i as u32,
                method: "m".into(),
                state: [i as f32; STATE_DIM],
                joints: [0.5; 96],
            })
            .collect();
        let batch = MotionRow::to_batch(&rows)?;
        let bytes = encode_stream(std::slice::from_ref(&batch))?.len();
        let cfg = EdgeConfig {
            service: format!("sh/bench/{}/{size}", std::process::id()),
            max_bytes: bytes + 4096,
            max_subscribers: 1,
            queue: 4,
            history: 0,
            max_borrowed: 2,
            lossless: true,
        };
        let sub = ShmSubscriber::new(cfg.clone(), 0)?;
        let publisher = ShmPublisher::new(cfg)?;
        sub.receive()?; // attach to the publisher
        publisher.wait_until_connected(std::time::Duration::from_secs(10))?;
        let (mut lat, mut copies) = (Vec::with_capacity(a.iterations), 0usize);
        for _ in 0..a.iterations {
            let t = Instant::now();
            publisher.send(std::slice::from_ref(&batch))?;
            let r = loop {
                if let Some(r) = sub.receive()? {
                    break r;
                }
            };
            let col = r.batches[0]
                .column_by_name("state")
                .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>().cloned());
            let ptr = col.and_then(|c| {
                c.values()
                    .as_any()
                    .downcast_ref::<Float32Array>()
                    .map(|v| v.values().as_ptr() as usize)
            });
            lat.push(t.elapsed().as_secs_f64() * 1e6);
            copies += usize::from(!ptr.is_some_and(|p| r.sample_range.contains(&p)));
            drop(r);
        }
        let src = vec![1u8; bytes];
        let mut dst = vec![0u8; bytes];
        let mut floor = Vec::with_capacity(a.iterations);
        for _ in 0..a.iterations {
            let t = Instant::now();
            dst.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&dst);
            floor.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let f50 = pct(&mut floor, 0.5);
        let zenoh_lat = zenoh.latencies(&batch, a.iterations)?;
        for (transport, mut lat, copies) in [
            ("iceoryx2", lat, copies as f64 / a.iterations as f64),
            // Zenoh hands the receiver its own buffer; decoding copies it once into an
            // aligned Arrow buffer.
            (zenoh.name, zenoh_lat, 1.0),
        ] {
            let (p50, p99, p999) = (
                pct(&mut lat, 0.5),
                pct(&mut lat, 0.99),
                pct(&mut lat, 0.999),
            );
            table!(
                a.json,
                "{transport:>20} {:>9} {p50:>10.1} {p99:>10.1} {p999:>11.1} {f50:>12.2} {:>10.1} {copies:>8.0}",
                bytes,
                p50 / f50.max(1e-3)
            );
            records.push(serde_json::json!({
                "transport": transport, "bytes": bytes, "p50_us": p50, "p99_us": p99,
                "p999_us": p999, "floor_p50_us": f50, "copies_on_receive": copies,
                "throughput_mb_s": bytes as f64 / p50,
            }));
        }
    }
    table!(a.json, "zenoh: {}", zenoh.path);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&records)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// Microseconds since the Unix epoch: one clock for both namespaces of one machine.
fn now_us() -> f64 {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH);
    t.map_or(0.0, |d| d.as_nanos() as f64 / 1e3)
}

/// The Zenoh leg: this process publishes, a peer process (in a second network namespace when
/// one can be made) decodes each message and puts back the time it had it.
struct ZenohLeg {
    name: &'static str,
    path: String,
    publisher: ZenohPublisher,
    echo: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    peer: std::process::Child,
    _session: zenoh::Session,
    _link: Option<Link>,
}

impl ZenohLeg {
    fn start(loopback: bool) -> Result<ZenohLeg> {
        let tag = format!("shb{}", std::process::id());
        let link = if loopback {
            None
        } else {
            Link::to_new_namespace(&tag)
                .inspect_err(|e| eprintln!("{e}; measuring Zenoh on loopback instead"))
                .ok()
        };
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let (addr, name, path) = match &link {
            Some(l) => (
                l.ends[1].addr.clone(),
                "zenoh-tcp-netns",
                format!(
                    "TCP over a veth pair into network namespace {} (peer process there), Zenoh \
                     shared memory off; one-way latency from the peer's receive time",
                    l.ends[1].ns.as_deref().unwrap_or("?")
                ),
            ),
            None => (
                "127.0.0.1".to_string(),
                "zenoh-tcp-loopback",
                "TCP on loopback to a peer process in this network namespace (no namespace \
                 could be made), Zenoh shared memory off"
                    .to_string(),
            ),
        };
        let endpoint = format!("tcp/{addr}:{port}");
        let key = format!("sh/bench/{}", std::process::id());
        let exe = std::env::current_exe()?;
        let mut cmd = match &link {
            Some(l) => l.command(1, &exe),
            None => std::process::Command::new(&exe),
        };
        let peer = cmd
            .args(["bench", "zenoh-peer", "--listen", &endpoint, "--key", &key])
            .stdin(std::process::Stdio::piped())
            .spawn()?;
        let session = open_session(&ZenohPeer {
            listen: vec![],
            connect: vec![endpoint],
            ..Default::default()
        })?;
        let echo = session
            .declare_subscriber(format!("{key}/echo"))
            .with(zenoh::handlers::FifoChannel::new(16))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh echo subscriber: {e}"))?;
        let mut publisher = ZenohPublisher::new(&session, edge(&key))?;
        publisher.wait_for_subscribers(std::time::Duration::from_secs(30))?;
        Ok(ZenohLeg {
            name,
            path,
            publisher,
            echo,
            peer,
            _session: session,
            _link: link,
        })
    }

    /// One-way latencies (µs) of `batch`, one message in flight at a time.
    fn latencies(
        &mut self,
        batch: &arrow_array::RecordBatch,
        iterations: usize,
    ) -> Result<Vec<f64>> {
        let mut lat = Vec::with_capacity(iterations);
        for _ in 0..iterations {
            let sent = now_us();
            self.publisher.send(std::slice::from_ref(batch))?;
            let reply = self
                .echo
                .recv_timeout(std::time::Duration::from_secs(20))
                .map_err(|e| anyhow::anyhow!("zenoh echo: {e}"))?
                .ok_or_else(|| anyhow::anyhow!("zenoh: no reply from the peer within 20 s"))?;
            let bytes = reply.payload().to_bytes();
            let had = f64::from_le_bytes(bytes.as_ref().try_into()?);
            lat.push(had - sent);
        }
        Ok(lat)
    }
}

impl Drop for ZenohLeg {
    fn drop(&mut self) {
        // The peer exits when its stdin closes; kill it should it not.
        drop(self.peer.stdin.take());
        let deadline = Instant::now() + std::time::Duration::from_secs(5);
        while matches!(self.peer.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.peer.kill();
        let _ = self.peer.wait();
    }
}

fn edge(key: &str) -> ZenohEdge {
    ZenohEdge {
        key: format!("{key}/data"),
        subscribers: 1,
        queue: 4,
        lossless: true,
    }
}

/// `stablehand bench zenoh-peer`: decode every message, put back the time it was decoded;
/// exit when stdin closes (the benchmark ended or died).
pub fn peer(a: PeerArgs) -> Result<ExitCode> {
    let session = open_session(&ZenohPeer {
        listen: vec![a.listen],
        connect: vec![],
        ..Default::default()
    })?;
    let sub = ZenohSubscriber::new(&session, edge(&a.key), "bench-peer")?;
    let echo = session
        .declare_publisher(format!("{}/echo", a.key))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh echo publisher: {e}"))?;
    let (done_tx, done) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
        let _ = done_tx.send(());
    });
    while done.try_recv().is_err() {
        if let Some(r) = sub.receive_timeout(std::time::Duration::from_millis(50))? {
            let had = now_us();
            anyhow::ensure!(
                r.batches.first().is_some_and(|b| b.num_rows() > 0),
                "empty message"
            );
            echo.put(had.to_le_bytes().to_vec())
                .wait()
                .map_err(|e| anyhow::anyhow!("zenoh echo: {e}"))?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
