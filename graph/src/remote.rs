//! Remote edges over Zenoh 1.x: a peer session with explicit endpoints (multicast and gossip
//! scouting off, Zenoh's own shared memory off so bytes really cross the link; with the graph's
//! `auth:`, user/password authentication on every link), the same Arrow
//! IPC bytes as local edges, the message's sequence number as the sample's attachment.
//! Lossless edges publish with `CongestionControl::Block` into a bounded FIFO at the receiver
//! (a full FIFO holds the sender back); lossy edges drop at a ring buffer.
//!
//! Every subscriber declares a liveliness token `{key}/sub/{node}`; a publisher waits until it
//! sees as many tokens as the graph has consumers before its first message, so nothing sent at
//! start-up is lost to a subscriber that was not declared yet. At the end a subscriber puts an
//! (empty) acknowledgement on `{key}/ack/{node}`, and a finishing publisher waits for them all
//! before its session closes, so nothing still in flight is lost either.

use crate::wiring::{ZenohEdge, ZenohPeer};
use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use stablehand_schemas::ipc::{decode_stream, encode_parts, parts_len};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::{FifoChannelHandler, RingChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

#[derive(Debug, thiserror::Error)]
#[error("zenoh edge '{key}': {why}")]
pub struct ZenohError {
    pub key: String,
    pub why: String,
}

fn err(key: &str, why: impl std::fmt::Display) -> ZenohError {
    ZenohError {
        key: key.to_string(),
        why: why.to_string(),
    }
}

/// One Zenoh session per process, peer mode, endpoints exactly as given.
pub fn open_session(peer: &ZenohPeer) -> Result<zenoh::Session, ZenohError> {
    let mut config = zenoh::Config::default();
    let json = |v: &Vec<String>| serde_json::to_string(v).expect("strings serialise");
    let settings = [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("transport/shared_memory/enabled", "false".into()),
        ("listen/endpoints", json(&peer.listen)),
        ("connect/endpoints", json(&peer.connect)),
        // Keep dialling a peer that is not up yet instead of giving up at start-up.
        ("connect/timeout_ms", "-1".into()),
        ("connect/exit_on_failure", "false".into()),
    ];
    for (k, v) in settings {
        config
            .insert_json5(k, &v)
            .map_err(|e| err("session", format!("config {k}={v}: {e}")))?;
    }
    if let Some(t) = &peer.tls {
        tls_config(&mut config, t)?;
    }
    if let Some(a) = &peer.auth {
        let password = std::fs::read_to_string(&a.password_file).map_err(|e| {
            err(
                "session",
                format!("auth: password_file {}: {e}", a.password_file),
            )
        })?;
        let password = password.trim();
        if password.is_empty() {
            return Err(err(
                "session",
                format!("auth: password_file {} is empty", a.password_file),
            ));
        }
        if !std::path::Path::new(&a.dictionary_file).is_file() {
            return Err(err(
                "session",
                format!("auth: dictionary_file {} is not a file", a.dictionary_file),
            ));
        }
        let usrpwd = serde_json::json!({
            "user": a.user,
            "password": password,
            "dictionary_file": a.dictionary_file,
        });
        config
            .insert_json5("transport/auth/usrpwd", &usrpwd.to_string())
            .map_err(|e| err("session", format!("auth: {e}")))?;
        if !a.users.is_empty() && !peer.key_space.is_empty() {
            let dictionary = std::fs::read_to_string(&a.dictionary_file).map_err(|e| {
                err(
                    "session",
                    format!("auth: dictionary_file {}: {e}", a.dictionary_file),
                )
            })?;
            let outsiders = outsiders(&dictionary, &a.users);
            if !outsiders.is_empty() {
                config
                    .insert_json5(
                        "access_control",
                        &access_control(&outsiders, &peer.key_space),
                    )
                    .map_err(|e| err("session", format!("auth: access control: {e}")))?;
            }
        }
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| err("session", format!("cannot open ({peer:?}): {e}")))
}

/// Zenoh's TLS transport for every link: this node's certificate and key on the listening and
/// on the dialling side, the graph's CA as the only root, names verified on connect, links
/// closed when a certificate expires, and with `mutual` a certificate demanded of every peer.
fn tls_config(config: &mut zenoh::Config, t: &crate::spec::ZenohTls) -> Result<(), ZenohError> {
    for (field, path) in [
        ("ca", &t.ca),
        ("certificate", &t.certificate),
        ("key", &t.key),
    ] {
        if !std::path::Path::new(path).is_file() {
            return Err(err("session", format!("tls: {field} {path} is not a file")));
        }
    }
    let text = |v: &str| serde_json::to_string(v).expect("strings serialise");
    let settings = [
        ("root_ca_certificate", text(&t.ca)),
        ("listen_certificate", text(&t.certificate)),
        ("listen_private_key", text(&t.key)),
        ("connect_certificate", text(&t.certificate)),
        ("connect_private_key", text(&t.key)),
        ("enable_mtls", t.mutual.to_string()),
        ("verify_name_on_connect", "true".into()),
        ("close_link_on_expiration", "true".into()),
    ];
    for (k, v) in settings {
        config
            .insert_json5(&format!("transport/link/tls/{k}"), &v)
            .map_err(|e| err("session", format!("tls: {k}: {e}")))?;
    }
    Ok(())
}

/// The dictionary's users (`user:password` lines) that are not the graph's.
fn outsiders(dictionary: &str, users: &[String]) -> Vec<String> {
    dictionary
        .lines()
        .filter_map(|l| l.split_once(':').map(|(u, _)| u.trim().to_string()))
        .filter(|u| !u.is_empty() && !users.contains(u))
        .collect()
}

/// Zenoh access control denying `outsiders` everything on `key_space`, both ways: a peer
/// authenticated as one of them gets a link, but its declarations and puts are dropped at this
/// session and nothing of the graph's is sent to it. Zenoh's user/password authentication names
/// only the peer that dialled (the listener is not authenticated to it), so the rule is a deny
/// list of the dictionary's other users rather than an allow list of the graph's: the peers a
/// node dials are the endpoints its graph file names.
fn access_control(outsiders: &[String], key_space: &str) -> String {
    serde_json::json!({
        "enabled": true,
        "default_permission": "allow",
        "rules": [{
            "id": "outsiders",
            "messages": ["put", "delete", "declare_subscriber", "query", "reply",
                         "declare_queryable", "liveliness_token", "liveliness_query",
                         "declare_liveliness_subscriber"],
            "flows": ["egress", "ingress"],
            "permission": "deny",
            "key_exprs": [key_space],
        }],
        "subjects": [{ "id": "outsiders", "usernames": outsiders }],
        "policies": [{ "rules": ["outsiders"], "subjects": ["outsiders"] }],
    })
    .to_string()
}

pub struct ZenohPublisher {
    edge: ZenohEdge,
    session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    acks: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    seq: u64,
    ready: bool,
    /// For a replica's output: its index and process id, sent after the sequence number.
    origin: Option<Origin>,
}

/// Which replica (and which start of it) sent a message: a consumer merging a set's streams
/// assembles each clip from one origin's messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Origin {
    pub replica: u32,
    pub pid: u32,
}

impl ZenohPublisher {
    pub fn new(session: &zenoh::Session, edge: ZenohEdge) -> Result<Self, ZenohError> {
        let congestion = if edge.lossless {
            CongestionControl::Block
        } else {
            CongestionControl::Drop
        };
        let publisher = session
            .declare_publisher(edge.key.clone())
            .congestion_control(congestion)
            .wait()
            .map_err(|e| err(&edge.key, e))?;
        let acks = session
            .declare_subscriber(format!("{}/ack/*", edge.key))
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .map_err(|e| err(&edge.key, e))?;
        Ok(Self {
            edge,
            session: session.clone(),
            publisher,
            acks,
            seq: 0,
            ready: false,
            origin: None,
        })
    }

    /// Send this replica's index (and the process id) with every message.
    pub fn with_replica(mut self, replica: u32) -> Self {
        self.origin = Some(Origin {
            replica,
            pid: std::process::id(),
        });
        self
    }

    /// Subscribers the graph names for this edge.
    pub fn subscribers_expected(&self) -> usize {
        self.edge.subscribers
    }

    /// Subscribers whose liveliness token is visible now.
    pub fn subscribers(&self) -> Result<usize, ZenohError> {
        let replies = self
            .session
            .liveliness()
            .get(format!("{}/sub/*", self.edge.key))
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| err(&self.edge.key, e))?;
        let mut n = 0;
        while let Ok(reply) = replies.recv() {
            n += usize::from(reply.result().is_ok());
        }
        Ok(n)
    }

    /// Wait until every consumer the graph names is subscribed.
    pub fn wait_for_subscribers(&mut self, timeout: Duration) -> Result<(), ZenohError> {
        let deadline = Instant::now() + timeout;
        while !self.ready {
            let n = self.subscribers()?;
            if n >= self.edge.subscribers {
                self.ready = true;
            } else if Instant::now() > deadline {
                return Err(err(
                    &self.edge.key,
                    format!(
                        "{n} of {} subscriber(s) connected after {timeout:?}",
                        self.edge.subscribers
                    ),
                ));
            } else {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        Ok(())
    }

    /// Wait until `n` distinct subscribers have acknowledged the end of the stream, or until no
    /// subscriber's liveliness token is left (every consumer has gone: an acknowledgement lost
    /// as its process exited must not hold this publisher for the whole `timeout`); returns how
    /// many acknowledged within `timeout`.
    pub fn wait_for_acks(&self, n: usize, timeout: Duration) -> Result<usize, ZenohError> {
        let deadline = Instant::now() + timeout;
        let mut seen = std::collections::BTreeSet::new();
        while seen.len() < n {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            match self
                .acks
                .recv_deadline(deadline.min(now + Duration::from_secs(1)))
            {
                Ok(Some(s)) => _ = seen.insert(s.key_expr().to_string()),
                // A failed liveliness query proves nothing: keep waiting.
                Ok(None) if self.subscribers().is_ok_and(|n| n == 0) => {
                    // A subscriber acknowledges before its token goes: take what has arrived.
                    while let Ok(Some(s)) = self.acks.try_recv() {
                        seen.insert(s.key_expr().to_string());
                    }
                    break;
                }
                Ok(None) => {}
                Err(e) => return Err(err(&self.edge.key, e)),
            }
        }
        Ok(seen.len())
    }

    pub fn send(&mut self, batches: &[RecordBatch]) -> Result<(), ZenohError> {
        let parts = encode_parts(batches).map_err(|e| err(&self.edge.key, e))?;
        self.send_parts(&parts)
    }

    /// Send an encoded stream: the parts are gathered into the one buffer Zenoh sends.
    pub fn send_parts(&mut self, parts: &[Buffer]) -> Result<(), ZenohError> {
        let mut bytes = Vec::with_capacity(parts_len(parts));
        for p in parts {
            bytes.extend_from_slice(p.as_slice());
        }
        let mut attachment = self.seq.to_le_bytes().to_vec();
        if let Some(o) = self.origin {
            attachment.extend(o.replica.to_le_bytes());
            attachment.extend(o.pid.to_le_bytes());
        }
        self.publisher
            .put(bytes)
            .attachment(attachment)
            .wait()
            .map_err(|e| err(&self.edge.key, e))?;
        self.seq += 1;
        Ok(())
    }
}

enum Handler {
    Fifo(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>),
    Ring(zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>),
}

pub struct ZenohSubscriber {
    edge: ZenohEdge,
    session: zenoh::Session,
    node: String,
    handler: Handler,
    _token: zenoh::liveliness::LivelinessToken,
}

/// A received message (one copy: Zenoh's receive buffer into an aligned Arrow buffer).
pub struct RemoteReceived {
    pub batches: Vec<RecordBatch>,
    pub seq: Option<u64>,
    /// The replica that sent it, on an output of a replica set.
    pub origin: Option<Origin>,
}

impl ZenohSubscriber {
    pub fn new(session: &zenoh::Session, edge: ZenohEdge, node: &str) -> Result<Self, ZenohError> {
        // A replica (`sampler@gpu1`) reads its own key, where its node's id is unique: keys
        // carry no `@`, which Zenoh reserves for verbatim chunks.
        let node = node.split('@').next().unwrap_or(node);
        let builder = session.declare_subscriber(edge.key.clone());
        let handler = if edge.lossless {
            Handler::Fifo(
                builder
                    .with(zenoh::handlers::FifoChannel::new(edge.queue))
                    .wait()
                    .map_err(|e| err(&edge.key, e))?,
            )
        } else {
            Handler::Ring(
                builder
                    .with(zenoh::handlers::RingChannel::new(edge.queue))
                    .wait()
                    .map_err(|e| err(&edge.key, e))?,
            )
        };
        let token = session
            .liveliness()
            .declare_token(format!("{}/sub/{node}", edge.key))
            .wait()
            .map_err(|e| err(&edge.key, e))?;
        Ok(Self {
            edge,
            session: session.clone(),
            node: node.to_string(),
            handler,
            _token: token,
        })
    }

    /// Acknowledge the end of the stream to the publisher.
    pub fn acknowledge_end(&self) -> Result<(), ZenohError> {
        self.session
            .put(
                format!("{}/ack/{}", self.edge.key, self.node),
                Vec::<u8>::new(),
            )
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| err(&self.edge.key, e))
    }

    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<RemoteReceived>, ZenohError> {
        let sample = match &self.handler {
            Handler::Fifo(h) => h.recv_timeout(timeout),
            Handler::Ring(h) => h.recv_timeout(timeout),
        }
        .map_err(|e| err(&self.edge.key, e))?;
        let Some(sample) = sample else {
            return Ok(None);
        };
        let attachment = sample.attachment().map(|a| a.to_bytes().to_vec());
        let word = |at: usize, n: usize| Some(attachment.as_ref()?.get(at..at + n)?.to_vec());
        let seq = word(0, 8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
        let u32_at = |at| word(at, 4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")));
        let origin = u32_at(8)
            .zip(u32_at(12))
            .map(|(replica, pid)| Origin { replica, pid });
        // Arrow's Buffer from a Vec keeps the 64-byte alignment the decoder requires.
        let bytes = sample.payload().to_bytes();
        let mut aligned = arrow_buffer::MutableBuffer::with_capacity(bytes.len());
        aligned.extend_from_slice(&bytes);
        let batches = decode_stream(aligned.into()).map_err(|e| err(&self.edge.key, e))?;
        Ok(Some(RemoteReceived {
            batches,
            seq,
            origin,
        }))
    }
}

/// What [`tap`] saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Tapped {
    /// Samples received on the key expression (its own puts left out).
    pub received: u64,
    /// Samples put on it (with `publish`).
    pub published: u64,
    /// The most peers this session was linked to at once.
    pub peers: usize,
}

/// When a tap stops, besides its time span.
#[derive(Clone, Copy, Debug, Default)]
pub struct TapStop {
    /// Once this many samples arrived.
    pub after: Option<u64>,
    /// Once it had a link and every peer has gone (the graph it looked at ended).
    pub unlinked: bool,
}

/// Listen on `key` (and with `publish`, put an empty sample on it every 100 ms) for `span`, or
/// until `stop` says: an outside look at a running graph's remote edges, and the probe of the
/// authentication tests. `peers` is the most peers it was linked to at once.
pub fn tap(
    session: &zenoh::Session,
    key: &str,
    publish: bool,
    span: Duration,
    stop: TapStop,
) -> Result<Tapped, ZenohError> {
    let sub = session
        .declare_subscriber(key.to_string())
        .wait()
        .map_err(|e| err(key, e))?;
    let mut t = Tapped::default();
    let end = Instant::now() + span;
    let (mut next_put, mut next_count) = (Instant::now(), Instant::now());
    let linked = || session.info().peers_zid().wait().count();
    while Instant::now() < end && stop.after.is_none_or(|n| t.received < n) {
        if Instant::now() >= next_count {
            let now = linked();
            if stop.unlinked && t.peers > 0 && now == 0 {
                break;
            }
            t.peers = t.peers.max(now);
            next_count += Duration::from_millis(200);
        }
        if publish && Instant::now() >= next_put {
            session
                .put(key.to_string(), Vec::<u8>::new())
                .wait()
                .map_err(|e| err(key, e))?;
            t.published += 1;
            next_put += Duration::from_millis(100);
        }
        // The graph never sends an empty message; the tap's own (local) puts are empty.
        if sub
            .recv_timeout(Duration::from_millis(20))
            .map_err(|e| err(key, e))?
            .is_some_and(|s| !s.payload().is_empty())
        {
            t.received += 1;
        }
    }
    t.peers = t.peers.max(linked());
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::ZenohAuth;

    /// Sessions on loopback with user/password authentication and the graph's access control
    /// (users a, b; the dictionary also lists c): b dials a and is seen and served; c dials a,
    /// is linked, and neither its token nor a's samples cross.
    #[test]
    fn access_control_keeps_the_key_space_to_the_graphs_users() {
        let d = std::env::temp_dir().join(format!("sh-acl-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("users"), "a:pa\nb:pb\nc:pc\n").unwrap();
        for u in ["a", "b", "c"] {
            std::fs::write(d.join(format!("{u}.pw")), format!("p{u}\n")).unwrap();
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let ep = format!("tcp/127.0.0.1:{port}");
        let peer = |user: &str, listen: bool| ZenohPeer {
            listen: if listen { vec![ep.clone()] } else { vec![] },
            connect: if listen { vec![] } else { vec![ep.clone()] },
            auth: Some(ZenohAuth {
                user: user.into(),
                password_file: d.join(format!("{user}.pw")).display().to_string(),
                dictionary_file: d.join("users").display().to_string(),
                users: vec!["a".into(), "b".into()],
            }),
            tls: None,
            key_space: "sh/g/**".into(),
        };
        let a = open_session(&peer("a", true)).unwrap();
        let b = open_session(&peer("b", false)).unwrap();
        let c = open_session(&peer("c", false)).unwrap();
        let token = |s: &zenoh::Session, n: &str| {
            s.liveliness()
                .declare_token(format!("sh/g/x/sub/{n}"))
                .wait()
                .unwrap()
        };
        let (_tb, _tc) = (token(&b, "b"), token(&c, "c"));
        let sub = |s: &zenoh::Session| {
            s.declare_subscriber("sh/g/x")
                .with(zenoh::handlers::FifoChannel::new(64))
                .wait()
                .unwrap()
        };
        let (sb, sc) = (sub(&b), sub(&c));
        let seen = || {
            let replies = a
                .liveliness()
                .get("sh/g/x/sub/*")
                .timeout(Duration::from_secs(1))
                .wait()
                .unwrap();
            let mut keys = Vec::new();
            while let Ok(r) = replies.recv() {
                if let Ok(s) = r.result() {
                    keys.push(s.key_expr().to_string());
                }
            }
            keys
        };
        let deadline = Instant::now() + Duration::from_secs(10);
        while seen().is_empty() && Instant::now() < deadline {}
        assert_eq!(seen(), ["sh/g/x/sub/b"], "only the graph's user is seen");
        assert_eq!(a.info().peers_zid().wait().count(), 2, "both are linked");
        for _ in 0..20 {
            a.put("sh/g/x", vec![1u8]).wait().unwrap();
            c.put("sh/g/x", vec![2u8]).wait().unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        let count = |s: &zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>, byte: u8| {
            let mut n = 0;
            while let Ok(Some(x)) = s.try_recv() {
                n += usize::from(x.payload().to_bytes().first() == Some(&byte));
            }
            n
        };
        assert!(count(&sb, 1) > 0, "b receives a's samples");
        assert_eq!(count(&sc, 1), 0, "c must receive nothing of a's");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn outsiders_are_the_dictionarys_other_users() {
        let users = ["a".to_string(), "b".to_string()];
        assert_eq!(outsiders("a:1\nc:2\n\n d :3\nb:4\n", &users), ["c", "d"]);
    }
}
