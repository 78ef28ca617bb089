//! `stablehand bench transport`: one-way latency of Arrow frames over (a) a local iceoryx2
//! edge, (b) a Zenoh TCP edge on loopback between two sessions (Zenoh shared memory off), and
//! (c) a plain memcpy of the same bytes (the floor), all measured in the same run.

use anyhow::Result;
use arrow_array::{Array, FixedSizeListArray, Float32Array};
use stablehand_graph::remote::{ZenohPublisher, ZenohSubscriber, open_session};
use stablehand_graph::shm::{EdgeConfig, ShmPublisher, ShmSubscriber};
use stablehand_graph::wiring::{ZenohEdge, ZenohPeer};
use stablehand_schemas::ipc::encode_stream;
use stablehand_schemas::rows::{MotionRow, Rows};
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Messages per size.
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    #[arg(long)]
    pub json: bool,
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

pub fn run(a: Args) -> Result<ExitCode> {
    let sizes = [4usize << 10, 64 << 10, 1 << 20, 4 << 20, 16 << 20];
    let row_bytes = (108 + 96) * 4 + 16;
    let mut records = Vec::new();
    println!(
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
                state: [i as f32; 108],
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
        let zenoh_lat = zenoh_leg(&batch, a.iterations, size)?;
        for (transport, mut lat, copies) in [
            ("iceoryx2", lat, copies as f64 / a.iterations as f64),
            // Zenoh hands the receiver its own buffer; decoding copies it once into an
            // aligned Arrow buffer.
            ("zenoh-tcp-loopback", zenoh_lat, 1.0),
        ] {
            let (p50, p99, p999) = (
                pct(&mut lat, 0.5),
                pct(&mut lat, 0.99),
                pct(&mut lat, 0.999),
            );
            println!(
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
    println!(
        "zenoh: TCP on loopback between two sessions of this process (not across network namespaces); \
         the cross-namespace path is exercised by the two-host test"
    );
    if a.json {
        println!("{}", serde_json::to_string_pretty(&records)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// One-way latencies of `batch` over Zenoh TCP between two peer sessions on loopback.
fn zenoh_leg(batch: &arrow_array::RecordBatch, iterations: usize, size: usize) -> Result<Vec<f64>> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let a = open_session(&ZenohPeer {
        listen: vec![endpoint.clone()],
        connect: vec![],
    })?;
    let b = open_session(&ZenohPeer {
        listen: vec![],
        connect: vec![endpoint],
    })?;
    let edge = ZenohEdge {
        key: format!("sh/bench/{}/{size}", std::process::id()),
        subscribers: 1,
        queue: 4,
        lossless: true,
    };
    let sub = ZenohSubscriber::new(&b, edge.clone(), "bench")?;
    let mut publisher = ZenohPublisher::new(&a, edge)?;
    publisher.wait_for_subscribers(std::time::Duration::from_secs(20))?;
    let mut lat = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let t = Instant::now();
        publisher.send(std::slice::from_ref(batch))?;
        let r = sub
            .receive_timeout(std::time::Duration::from_secs(20))?
            .ok_or_else(|| anyhow::anyhow!("zenoh: a {size}-byte message did not arrive"))?;
        lat.push(t.elapsed().as_secs_f64() * 1e6);
        drop(r);
    }
    Ok(lat)
}
