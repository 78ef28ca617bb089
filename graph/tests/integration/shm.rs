//! Local edges over real iceoryx2 shared memory: Arrow frames arrive intact, in order, and are
//! decoded zero-copy (the arrays point into the shared-memory sample); a second process
//! publishes to this one; the end handshake neither hangs on a subscriber that has gone nor
//! leaves one that is still there.

use arrow_array::{FixedSizeListArray, Float32Array};
use stablehand_graph::shm::{EdgeConfig, ShmPublisher, ShmSubscriber};
use stablehand_schemas::rows::{QualityRow, Rows};
use std::time::{Duration, Instant};

fn cfg(name: &str) -> EdgeConfig {
    EdgeConfig {
        service: format!("sh/test/{name}/{}", std::process::id()),
        max_bytes: 1 << 20,
        max_subscribers: 2,
        queue: 64,
        history: 0,
        max_borrowed: 4,
        lossless: true,
    }
}

fn rows(clip: &str, n: u32) -> Vec<QualityRow> {
    (0..n)
        .map(|i| QualityRow {
            clip_id: clip.into(),
            frame: i,
            error_mm: [i as f32, 1.0, 2.0, 3.0],
            quality: [0.5, 0.25, 1.0, 0.0],
        })
        .collect()
}

fn receive(sub: &ShmSubscriber) -> stablehand_graph::shm::Received {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(r) = sub.receive().unwrap() {
            return r;
        }
        assert!(Instant::now() < deadline, "nothing arrived");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn frames_arrive_in_order_and_zero_copy() {
    let c = cfg("local");
    let sub = ShmSubscriber::new(c.clone(), 0).unwrap();
    let publisher = ShmPublisher::new(c).unwrap();
    for k in 0..50u32 {
        publisher
            .send(&[QualityRow::to_batch(&rows(&format!("clip-{k}"), 8)).unwrap()])
            .unwrap();
    }
    for k in 0..50u32 {
        let r = receive(&sub);
        let batch = &r.batches[0];
        let back = QualityRow::from_batch(batch).unwrap();
        assert_eq!(back, rows(&format!("clip-{k}"), 8), "message {k}");
        let q = batch
            .column_by_name("quality")
            .unwrap()
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .unwrap();
        let ptr = q
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .unwrap()
            .values()
            .as_ptr() as usize;
        assert!(
            r.sample_range.contains(&ptr),
            "the batch was copied out of shared memory"
        );
        assert_eq!(r.sample_range.start % 64, 0, "samples are 64-byte aligned");
    }
}

/// A subscriber that detached without its end acknowledgement (one lost as its process exited)
/// does not hold the publisher for the whole end timeout; one that acknowledged is counted;
/// one still attached holds it until the timeout.
#[test]
fn the_end_wait_counts_acks_and_stops_when_subscribers_have_gone() {
    let c = cfg("end");
    let (a, b) = (
        ShmSubscriber::new(c.clone(), 0).unwrap(),
        ShmSubscriber::new(c.clone(), 1).unwrap(),
    );
    let publisher = ShmPublisher::new(c).unwrap();
    assert!(a.attach().unwrap() && b.attach().unwrap());
    assert_eq!(
        publisher
            .wait_until_connected(Duration::from_secs(10))
            .unwrap(),
        2
    );
    publisher
        .send(&[QualityRow::to_batch(&rows("c", 4)).unwrap()])
        .unwrap();
    receive(&a);
    receive(&b);

    // Both attached, one acknowledged: the other holds the publisher until the timeout.
    a.acknowledge_end().unwrap();
    let t = Instant::now();
    assert_eq!(publisher.wait_for_acks(Duration::from_secs(1)).unwrap(), 1);
    assert!(
        t.elapsed() >= Duration::from_secs(1),
        "returned before the timeout"
    );

    // Both detach, the second without acknowledging: the wait ends long before its timeout.
    drop((a, b));
    let t = Instant::now();
    assert_eq!(publisher.wait_for_acks(Duration::from_secs(60)).unwrap(), 0);
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "waited {:?} for subscribers that had gone",
        t.elapsed()
    );
}

#[test]
fn a_message_over_max_bytes_is_refused_naming_the_edge() {
    let c = EdgeConfig {
        max_bytes: 512,
        ..cfg("small")
    };
    let publisher = ShmPublisher::new(c.clone()).unwrap();
    let e = publisher
        .send(&[QualityRow::to_batch(&rows("c", 500)).unwrap()])
        .unwrap_err()
        .to_string();
    assert!(e.contains(&c.service) && e.contains("max_bytes"), "{e}");
}

#[test]
fn another_process_publishes() {
    if let Ok(service) = std::env::var("SH_SHM_CHILD_SERVICE") {
        // Child role: publish 20 messages, then exit.
        let publisher = ShmPublisher::new(EdgeConfig {
            service,
            ..cfg("x")
        })
        .unwrap();
        std::thread::sleep(Duration::from_millis(200)); // let the parent's subscriber connect
        for k in 0..20u32 {
            publisher
                .send(&[QualityRow::to_batch(&rows(&format!("p{k}"), 3)).unwrap()])
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(500));
        return;
    }
    let c = cfg("cross");
    let sub = ShmSubscriber::new(c.clone(), 0).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["shm::another_process_publishes", "--exact", "--nocapture"])
        .env("SH_SHM_CHILD_SERVICE", &c.service)
        .spawn()
        .unwrap();
    for k in 0..20u32 {
        let r = receive(&sub);
        assert_eq!(
            QualityRow::from_batch(&r.batches[0]).unwrap(),
            rows(&format!("p{k}"), 3)
        );
    }
    assert!(child.wait().unwrap().success());
}
