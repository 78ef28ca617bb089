//! The node SDK end to end with real processes: a three-node graph started by the real
//! launcher, every node this test binary in a node role, thousands of frames through iceoryx2,
//! checked at the sink (counts, order per clip, contents); lossy edges drop the oldest and count
//! it, lossless edges hold the sender back and lose nothing (with bounded memory, measured by the
//! launcher, against a sink 10× slower than its source); a waiting receiver is woken by the
//! publisher's event.

use stablehand_graph::load;
use stablehand_graph::node::{Message, NodeContext};
use stablehand_graph::shm::{EdgeConfig, ShmPublisher, ShmSubscriber};
use stablehand_schemas::rows::{QualityRow, Rows};
use std::collections::HashMap;
use std::time::{Duration, Instant};

const CLIPS: u32 = 40;
const FRAMES: u32 = 100;
const CHUNK: usize = 25;

fn rows(clip: u32, frames: std::ops::Range<u32>) -> Vec<QualityRow> {
    frames
        .map(|f| QualityRow {
            clip_id: format!("clip-{clip:03}"),
            frame: f,
            error_mm: [clip as f32, f as f32, 1.0, 2.0],
            quality: [0.5, 0.25, 1.0, 0.0],
        })
        .collect()
}

/// The node roles, run when the launcher starts this binary with `SDK_ROLE` set.
fn node_role(role: &str) {
    let mut ctx = NodeContext::from_env().unwrap();
    match role {
        "source" => {
            let mut out = ctx.output("q").unwrap();
            for c in 0..CLIPS {
                let all = rows(c, 0..FRAMES);
                for part in all.chunks(CHUNK) {
                    out.send_rows(part).unwrap();
                }
                out.end_clip(&format!("clip-{c:03}")).unwrap();
            }
            out.end().unwrap();
        }
        "relay" => {
            let mut input = ctx.input("q").unwrap();
            let mut out = ctx.output("q").unwrap();
            while let Some(m) = input.recv().unwrap() {
                match m {
                    Message::Data(b) => {
                        let mut r = QualityRow::from_batch(&b).unwrap();
                        r.iter_mut().for_each(|r| r.error_mm[2] += 10.0);
                        out.send_rows(&r).unwrap();
                    }
                    Message::EndOfClip(c) => out.end_clip(&c).unwrap(),
                }
            }
            out.end().unwrap();
        }
        "sink" => {
            let mut input = ctx.input("q").unwrap();
            let mut clips = Vec::new();
            let mut frames = 0usize;
            let mut bad = Vec::new();
            while let Some((clip, r)) = input.next_clip_rows::<QualityRow>().unwrap() {
                let c: u32 = clip[5..].parse().unwrap();
                let mut want = rows(c, 0..FRAMES);
                want.iter_mut().for_each(|r| r.error_mm[2] += 10.0);
                if r != want {
                    bad.push(clip.clone());
                }
                frames += r.len();
                clips.push(clip);
            }
            let summary = serde_json::json!({
                "clips": clips, "frames": frames, "bad": bad,
                "dropped": input.dropped, "node": ctx.id(), "run": ctx.run_id(),
            });
            std::fs::write(std::env::var("SDK_OUT").unwrap(), summary.to_string()).unwrap();
        }
        // Backpressure: a source that sends BURST messages of ~200 KB as fast as it can into a
        // sink that takes 10× longer per message than the source needs to make one.
        "burst" => {
            let mut out = ctx.output("q").unwrap();
            for m in 0..BURST {
                out.send_rows(&rows(m, 0..BURST_FRAMES)).unwrap();
                out.end_clip(&format!("clip-{m:03}")).unwrap();
            }
            out.end().unwrap();
        }
        "slow" => {
            let mut input = ctx.input("q").unwrap();
            let (mut clips, mut frames) = (0usize, 0usize);
            while let Some((_, r)) = input.next_clip_rows::<QualityRow>().unwrap() {
                std::thread::sleep(SLOW_SINK);
                clips += 1;
                frames += r.len();
            }
            let summary =
                serde_json::json!({"clips": clips, "frames": frames, "dropped": input.dropped});
            std::fs::write(std::env::var("SDK_OUT").unwrap(), summary.to_string()).unwrap();
        }
        _ => panic!("unknown role {role}"),
    }
}

const BURST: u32 = 150;
/// Rows per burst message: × ~36 B ≈ 200 KB of Arrow data.
const BURST_FRAMES: u32 = 5_000;
const SLOW_SINK: Duration = Duration::from_millis(20);

/// burst → slow over one edge of `policy`, as test `test` of this binary; the sink's summary
/// and the launcher's report.
fn burst_into_slow_sink(
    test: &str,
    policy: &str,
) -> (
    serde_json::Value,
    stablehand_graph::launch::RunReport,
    Duration,
) {
    let exe = std::env::current_exe().unwrap();
    let out = std::env::temp_dir().join(format!("sh-sdk-{policy}-{}.json", std::process::id()));
    let _ = std::fs::remove_file(&out);
    let node = |id: &str, extra: &str| {
        format!(
            "  - id: {id}\n    exec: {exe:?}\n    args: [sdk::{test}, --exact, --nocapture]\n    env: {{ SDK_ROLE: {id}, SDK_OUT: {out:?} }}\n{extra}",
            exe = exe.display().to_string(),
            out = out.display().to_string(),
        )
    };
    let text = format!(
        "graph: sdk{policy}{pid}\nnodes:\n{}{}",
        node(
            "burst",
            "    outputs: { q: { schema: quality, max_bytes: 512KiB } }\n"
        ),
        node(
            "slow",
            &format!("    inputs: {{ q: {{ from: burst/q, queue: 2, policy: {policy} }} }}\n")
        ),
        pid = std::process::id()
    );
    let graph = load(&text, "sdk-bp.yaml", &HashMap::new(), None).unwrap();
    let start = Instant::now();
    let report = stablehand_graph::launch::run(&graph, "run-sdk-bp", None).unwrap();
    let took = start.elapsed();
    let s = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let _ = std::fs::remove_file(&out);
    (s, report, took)
}

#[test]
fn a_lossy_edge_into_a_slow_sink_drops_and_counts_what_it_lost() {
    if let Ok(role) = std::env::var("SDK_ROLE") {
        node_role(&role);
        return;
    }
    let (s, _, _) = burst_into_slow_sink(
        "a_lossy_edge_into_a_slow_sink_drops_and_counts_what_it_lost",
        "lossy",
    );
    let (clips, dropped) = (s["clips"].as_u64().unwrap(), s["dropped"].as_u64().unwrap());
    assert!(
        dropped > 0,
        "a sink 10× slower lost nothing on a lossy edge: {s}"
    );
    assert!(clips < BURST as u64, "{s}");
}

#[test]
fn a_sink_ten_times_slower_than_its_source_loses_nothing_and_memory_stays_bounded() {
    const TEST: &str =
        "a_sink_ten_times_slower_than_its_source_loses_nothing_and_memory_stays_bounded";
    match std::env::var("SDK_ROLE").as_deref() {
        // The launcher runs in a fresh process of this binary: a node's peak RSS (wait4's
        // ru_maxrss) includes what it inherited by fork before its exec, so a launcher inside
        // this test process, with the other tests' memory, would inflate it.
        Ok("launcher") => {
            let (s, report, took) = burst_into_slow_sink(TEST, "lossless");
            let rss = |id: &str| {
                report
                    .usage
                    .iter()
                    .find(|u| u.node == id)
                    .map(|u| u.peak_rss)
            };
            let result = serde_json::json!({
                "stats": s, "took_s": took.as_secs_f64(),
                "rss_burst": rss("burst"), "rss_slow": rss("slow"),
            });
            std::fs::write(std::env::var("SDK_RESULT").unwrap(), result.to_string()).unwrap();
            return;
        }
        Ok(role) => {
            node_role(role);
            return;
        }
        Err(_) => {}
    }
    let out = std::env::temp_dir().join(format!("sdk-bp-result-{}.json", std::process::id()));
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([&format!("sdk::{TEST}"), "--exact", "--nocapture"])
        .env("SDK_ROLE", "launcher")
        .env("SDK_RESULT", &out)
        .status()
        .unwrap();
    assert!(status.success(), "the launcher process failed");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let _ = std::fs::remove_file(&out);
    let s = &r["stats"];
    assert_eq!(s["clips"], BURST as u64, "the lossless edge lost clips");
    assert_eq!(s["frames"], (BURST * BURST_FRAMES) as u64);
    assert_eq!(s["dropped"], 0);
    // The sink set the pace: the run took at least its sleeps.
    let took = std::time::Duration::from_secs_f64(r["took_s"].as_f64().unwrap());
    assert!(took >= SLOW_SINK * BURST, "{took:?}");
    // Held back, the source never had the stream in memory: its peak RSS stays below the
    // bytes it sent (an unbounded queue in the sender would hold most of them).
    let sent = BURST as u64 * BURST_FRAMES as u64 * 36;
    let (burst, slow) = (
        r["rss_burst"].as_u64().unwrap(),
        r["rss_slow"].as_u64().unwrap(),
    );
    eprintln!("backpressure: {sent} B sent; peak RSS source {burst} B, sink {slow} B");
    assert!(burst > 0 && slow > 0, "{r}");
    assert!(burst < sent, "source peak RSS {burst} B for {sent} B sent");
}

#[test]
fn a_three_process_graph_carries_thousands_of_frames_in_order() {
    if let Ok(role) = std::env::var("SDK_ROLE") {
        node_role(&role);
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let out = std::env::temp_dir().join(format!("sh-sdk-{}.json", std::process::id()));
    let _ = std::fs::remove_file(&out);
    let node = |id: &str, extra: &str| {
        format!(
            "  - id: {id}\n    exec: {exe:?}\n    args: [sdk::a_three_process_graph_carries_thousands_of_frames_in_order, --exact, --nocapture]\n    env: {{ SDK_ROLE: {id}, SDK_OUT: {out:?} }}\n{extra}",
            exe = exe.display().to_string(),
            out = out.display().to_string(),
        )
    };
    let text = format!(
        "graph: sdk{pid}\nnodes:\n{}{}{}",
        node(
            "source",
            "    outputs: { q: { schema: quality, max_bytes: 64KiB } }\n"
        ),
        node(
            "relay",
            "    inputs: { q: { from: source/q, queue: 2 } }\n    outputs: { q: { schema: quality, max_bytes: 64KiB } }\n"
        ),
        node("sink", "    inputs: { q: { from: relay/q, queue: 2 } }\n"),
        pid = std::process::id()
    );
    let graph = load(&text, "sdk.yaml", &HashMap::new(), None).unwrap();
    stablehand_graph::launch::run(&graph, "run-sdk", None).unwrap();
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let want: Vec<String> = (0..CLIPS).map(|c| format!("clip-{c:03}")).collect();
    assert_eq!(
        s["clips"],
        serde_json::json!(want),
        "clips out of order or lost"
    );
    assert_eq!(s["frames"], (CLIPS * FRAMES) as u64);
    assert_eq!(
        s["bad"],
        serde_json::json!([]),
        "contents changed in transit"
    );
    assert_eq!(s["dropped"], 0, "a lossless edge dropped");
    assert_eq!(s["node"], "sink");
    assert_eq!(s["run"], "run-sdk");
    let _ = std::fs::remove_file(&out);
}

fn edge(name: &str, lossless: bool, queue: usize) -> EdgeConfig {
    EdgeConfig {
        service: format!("sh/sdk-test/{name}/{}", std::process::id()),
        max_bytes: 1 << 16,
        max_subscribers: 1,
        queue,
        history: 0,
        max_borrowed: 2,
        lossless,
    }
}

#[test]
fn a_lossy_edge_keeps_the_newest_and_the_gap_shows_in_the_sequence() {
    let c = edge("lossy", false, 3);
    let sub = ShmSubscriber::new(c.clone(), 0).unwrap();
    let publisher = ShmPublisher::new(c).unwrap();
    for k in 0..20 {
        publisher
            .send(&[QualityRow::to_batch(&rows(k, 0..2)).unwrap()])
            .unwrap();
    }
    let mut got = Vec::new();
    while let Some(r) = sub.receive().unwrap() {
        got.push((
            r.seq,
            QualityRow::from_batch(&r.batches[0]).unwrap()[0].error_mm[0],
        ));
    }
    assert_eq!(
        got,
        vec![(17, 17.0), (18, 18.0), (19, 19.0)],
        "the oldest are dropped"
    );
}

#[test]
fn a_lossless_edge_holds_the_sender_back_and_loses_nothing() {
    let c = edge("lossless", true, 2);
    let sub = ShmSubscriber::new(c.clone(), 0).unwrap();
    let sent = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
    let counter = sent.clone();
    let sender = std::thread::spawn(move || {
        let publisher = ShmPublisher::new(c).unwrap();
        assert_eq!(
            publisher
                .wait_until_connected(Duration::from_secs(10))
                .unwrap(),
            1
        );
        for k in 0..12 {
            publisher
                .send(&[QualityRow::to_batch(&rows(k, 0..2)).unwrap()])
                .unwrap();
            counter.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
        // Samples still queued die with their publisher: keep it until the receiver is done.
        publisher
    });
    // Attach (look for samples until the publisher exists and has started), then stop reading.
    let id = |r: stablehand_graph::shm::Received| {
        QualityRow::from_batch(&r.batches[0]).unwrap()[0].error_mm[0] as u32
    };
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while sent.load(std::sync::atomic::Ordering::SeqCst) == 0 {
        assert!(
            Instant::now() < deadline,
            "the publisher never saw the subscriber attach"
        );
        got.extend(sub.receive().unwrap().map(id));
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(400));
    let before = sent.load(std::sync::atomic::Ordering::SeqCst);
    assert!(
        before < 12,
        "the sender was not held back ({before} sent into a queue of 2)"
    );
    while got.len() < 12 {
        match sub.receive_timeout(Duration::from_secs(5)).unwrap() {
            Some(r) => got.push(id(r)),
            None => panic!("stalled after {} messages", got.len()),
        }
    }
    assert_eq!(got, (0..12).collect::<Vec<_>>());
    drop(sender.join().unwrap());
}

#[test]
fn a_waiting_receiver_is_woken_by_the_publishers_event() {
    let c = edge("wake", true, 4);
    let sub = ShmSubscriber::new(c.clone(), 0).unwrap();
    let publisher = ShmPublisher::new(c).unwrap();
    let t = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        let sent = Instant::now();
        publisher
            .send(&[QualityRow::to_batch(&rows(1, 0..1)).unwrap()])
            .unwrap();
        sent
    });
    let r = sub.receive_timeout(Duration::from_secs(10)).unwrap();
    let woke = Instant::now();
    let sent = t.join().unwrap();
    assert!(r.is_some(), "nothing arrived");
    // Woken by the notification, not by the 10 s timeout.
    assert!(woke.duration_since(sent) < Duration::from_secs(2));
}
