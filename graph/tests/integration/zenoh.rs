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

/// Issue 36: TLS on the links (`tls:` in a graph file; certificates made by
/// `tests/python/make_certs.py`). With mutual TLS a listener links to a peer whose certificate
/// the graph's CA signed, and to no peer with a certificate from another CA, an expired one, or
/// none; a peer dialling a listener whose certificate has expired refuses it. A refused peer
/// reads nothing of what the listener publishes.
#[test]
fn tls_links_admit_only_peers_with_a_valid_certificate_from_the_graphs_ca() {
    use stablehand_graph::spec::ZenohTls;
    use zenoh::Wait;
    let d = std::env::temp_dir().join(format!("sh-tls-{}", std::process::id()));
    let made = std::process::Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/python/make_certs.py"
        ))
        .arg(&d)
        .arg("127.0.0.1")
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    let file = |f: &str| d.join(f).display().to_string();
    let tls = |who: &str, ca: &str, mutual: bool| ZenohTls {
        ca: file(&format!("{ca}.pem")),
        certificate: file(&format!("{who}.pem")),
        key: file(&format!("{who}.key")),
        mutual,
    };
    let endpoint = |port: u16| format!("tls/127.0.0.1:{port}");
    let listener = |port: u16, who: &str, mutual: bool| {
        open_session(&ZenohPeer {
            listen: vec![endpoint(port)],
            tls: Some(tls(who, "ca", mutual)),
            ..Default::default()
        })
        .unwrap()
    };
    let dial = |port: u16, t: ZenohTls| {
        open_session(&ZenohPeer {
            connect: vec![endpoint(port)],
            tls: Some(t),
            ..Default::default()
        })
        .unwrap()
    };
    // Linked within `secs`, and then the peer receives what the listener puts.
    let linked = |a: &zenoh::Session, b: &zenoh::Session, secs: u64| {
        let key = format!("sh/tls{}/x", std::process::id());
        let sub = b
            .declare_subscriber(&key)
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(secs);
        while std::time::Instant::now() < deadline {
            a.put(&key, vec![7u8]).wait().unwrap();
            std::thread::sleep(Duration::from_millis(100));
            if let Ok(Some(_)) = sub.try_recv() {
                assert_eq!(a.info().peers_zid().wait().count(), 1);
                return true;
            }
        }
        assert_eq!(
            a.info().peers_zid().wait().count(),
            0,
            "a link, but no data"
        );
        false
    };
    let port = free_port();
    // The peer dials first (it keeps trying until the listener is up, as a graph's do).
    let early = dial(port, tls("node", "ca", true));
    std::thread::sleep(Duration::from_millis(1500));
    let a = listener(port, "node", true);
    assert!(
        linked(&a, &early, 15),
        "the graph's own peer, dialling first"
    );
    drop(early);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        linked(&a, &dial(port, tls("node", "ca", true)), 15),
        "the graph's own peer"
    );
    assert!(
        !linked(&a, &dial(port, tls("stranger", "other-ca", true)), 4),
        "another CA's"
    );
    assert!(
        !linked(&a, &dial(port, tls("expired", "ca", true)), 4),
        "an expired certificate"
    );
    // A peer that presents no certificate at all.
    let mut bare = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/endpoints", format!("[\"{}\"]", endpoint(port))),
        (
            "transport/link/tls/root_ca_certificate",
            format!("\"{}\"", file("ca.pem")),
        ),
    ] {
        bare.insert_json5(k, &v).unwrap();
    }
    let bare = zenoh::open(bare).wait().unwrap();
    assert!(!linked(&a, &bare, 4), "a peer without a certificate");
    // A listener whose own certificate has expired is refused by the peer that dials it.
    let port = free_port();
    let stale = listener(port, "expired", false);
    assert!(
        !linked(&stale, &dial(port, tls("node", "ca", false)), 4),
        "an expired listener"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
