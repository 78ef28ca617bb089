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
    }
    zenoh::open(config)
        .wait()
        .map_err(|e| err("session", format!("cannot open ({peer:?}): {e}")))
}

pub struct ZenohPublisher {
    edge: ZenohEdge,
    session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    acks: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    seq: u64,
    ready: bool,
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
        })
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

    /// Wait until `n` distinct subscribers have acknowledged the end of the stream; returns how
    /// many did within `timeout`.
    pub fn wait_for_acks(&self, n: usize, timeout: Duration) -> Result<usize, ZenohError> {
        let deadline = Instant::now() + timeout;
        let mut seen = std::collections::BTreeSet::new();
        while seen.len() < n {
            match self.acks.recv_deadline(deadline) {
                Ok(Some(s)) => _ = seen.insert(s.key_expr().to_string()),
                Ok(None) => break,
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
        self.publisher
            .put(bytes)
            .attachment(self.seq.to_le_bytes().to_vec())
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
}

impl ZenohSubscriber {
    pub fn new(session: &zenoh::Session, edge: ZenohEdge, node: &str) -> Result<Self, ZenohError> {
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
        let seq = sample.attachment().and_then(|a| {
            let b = a.to_bytes();
            Some(u64::from_le_bytes(b.as_ref().try_into().ok()?))
        });
        // Arrow's Buffer from a Vec keeps the 64-byte alignment the decoder requires.
        let bytes = sample.payload().to_bytes();
        let mut aligned = arrow_buffer::MutableBuffer::with_capacity(bytes.len());
        aligned.extend_from_slice(&bytes);
        let batches = decode_stream(aligned.into()).map_err(|e| err(&self.edge.key, e))?;
        Ok(Some(RemoteReceived { batches, seq }))
    }
}

/// What [`tap`] saw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Tapped {
    /// Samples received on the key expression (its own puts left out).
    pub received: u64,
    /// Samples put on it (with `publish`).
    pub published: u64,
    /// Peers this session was linked to at the end.
    pub peers: usize,
}

/// Listen on `key` (and with `publish`, put an empty sample on it every 100 ms) for `span`, or
/// until `stop_after` samples arrived: an
/// outside look at a running graph's remote edges, and the probe of the authentication tests.
pub fn tap(
    session: &zenoh::Session,
    key: &str,
    publish: bool,
    span: Duration,
    stop_after: Option<u64>,
) -> Result<Tapped, ZenohError> {
    let sub = session
        .declare_subscriber(key.to_string())
        .wait()
        .map_err(|e| err(key, e))?;
    let mut t = Tapped::default();
    let end = Instant::now() + span;
    let mut next_put = Instant::now();
    while Instant::now() < end && stop_after.is_none_or(|n| t.received < n) {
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
    t.peers = session.info().peers_zid().wait().count();
    Ok(t)
}
