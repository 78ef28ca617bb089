//! Remote edges over real Zenoh sessions on loopback (explicit endpoints, scouting and Zenoh
//! shared memory off): the publisher waits for its subscriber, frames arrive in order and
//! intact with their sequence numbers, and a lossless edge loses nothing under load; the end
//! wait holds for a subscriber that is there and not for one that has gone.

use stablehand_graph::remote::{ZenohPublisher, ZenohSubscriber, open_session};
use stablehand_graph::wiring::{ZenohEdge, ZenohPeer};
use stablehand_schemas::rows::{QualityRow, Rows};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn rows(k: u32, n: u32) -> Vec<QualityRow> {
    (0..n)
        .map(|f| QualityRow {
            clip_id: format!("c{k}"),
            frame: f,
            error_mm: [k as f32, f as f32, 0.0, 1.0],
            quality: [0.5; 4],
        })
        .collect()
}

#[test]
fn frames_cross_a_zenoh_link_in_order_and_intact() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let a = open_session(&ZenohPeer {
        listen: vec![endpoint.clone()],
        connect: vec![],
        ..Default::default()
    })
    .unwrap();
    let b = open_session(&ZenohPeer {
        listen: vec![],
        connect: vec![endpoint],
        ..Default::default()
    })
    .unwrap();
    let edge = ZenohEdge {
        key: format!("sh/test{}/src/q", std::process::id()),
        subscribers: 1,
        queue: 4,
        lossless: true,
    };
    let sub = ZenohSubscriber::new(&b, edge.clone(), "sink").unwrap();
    let mut publisher = ZenohPublisher::new(&a, edge).unwrap();
    publisher
        .wait_for_subscribers(Duration::from_secs(20))
        .unwrap();
    let n = 300u32;
    let sender = std::thread::spawn(move || {
        for k in 0..n {
            // ~40 KB per message: several Zenoh fragments each.
            publisher
                .send(&[QualityRow::to_batch(&rows(k, 1000)).unwrap()])
                .unwrap();
        }
        publisher
    });
    for k in 0..n {
        let r = sub
            .receive_timeout(Duration::from_secs(20))
            .unwrap()
            .unwrap_or_else(|| panic!("message {k} never arrived"));
        assert_eq!(r.seq, Some(u64::from(k)));
        assert_eq!(
            QualityRow::from_batch(&r.batches[0]).unwrap(),
            rows(k, 1000)
        );
    }
    let publisher = sender.join().unwrap();
    let t = std::time::Instant::now();
    assert_eq!(
        publisher.wait_for_acks(1, Duration::from_secs(2)).unwrap(),
        0
    );
    assert!(
        t.elapsed() >= Duration::from_secs(2),
        "returned before the timeout"
    );
    // The subscriber goes without acknowledging: the wait ends long before its timeout.
    drop(sub);
    let t = std::time::Instant::now();
    assert_eq!(
        publisher.wait_for_acks(1, Duration::from_secs(60)).unwrap(),
        0
    );
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "waited {:?} for a subscriber that had gone",
        t.elapsed()
    );
}
