//! The node SDK: one API for every node, whatever carries its edges. A node opens its context
//! (which reads the wiring, opens every input at once — so no producer's first message finds
//! it absent — and every output), then receives typed messages and sends `RecordBatch`es:
//!
//! ```no_run
//! use stablehand_graph::node::{Message, NodeContext};
//! let mut ctx = NodeContext::from_env()?;
//! let mut input = ctx.input("obs")?;
//! let mut output = ctx.output("world")?;
//! while let Some(message) = input.recv()? {
//!     match message {
//!         Message::Data(batch) => output.send(&batch)?,
//!         Message::EndOfClip(clip) => output.end_clip(&clip)?,
//!     }
//! }
//! output.end()?;
//! # Ok::<(), stablehand_graph::node::NodeError>(())
//! ```
//!
//! End of clip and end of stream travel in-band as `control` messages on the data edge, so
//! they stay ordered with the data. A sender waits for the graph's consumers to be connected
//! before its first message. A lossy input counts what it lost from gaps in the sequence numbers.

use crate::remote::{ZenohError, ZenohPublisher, ZenohSubscriber, open_session};
use crate::shm::{ShmError, ShmPublisher, ShmSubscriber};
use crate::wiring::{InputWire, Link, OutputWire, Wiring};
use arrow_array::RecordBatch;
use stablehand_schemas::ipc::encode_parts;
use stablehand_schemas::rows::{Control, Rows};
use stablehand_schemas::{SchemaError, Stream};
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// How long a sender waits for the graph's consumers to connect.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(60);
/// How long a finished sender waits for its consumers to acknowledge the end of the stream.
pub const END_TIMEOUT: Duration = Duration::from_secs(600);

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("{0}")]
    Wiring(String),
    #[error(transparent)]
    Shm(#[from] ShmError),
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    #[error("{edge}: {source}")]
    Schema { edge: String, source: SchemaError },
    #[error("input '{input}': nothing arrived from {from} for {ms} ms (timeout_ms)")]
    Timeout {
        input: String,
        from: String,
        ms: u64,
    },
}

/// A received message.
#[derive(Debug)]
pub enum Message {
    Data(RecordBatch),
    EndOfClip(String),
}

impl Message {
    /// The rows of a data message, validated against their stream.
    pub fn rows<R: Rows>(&self) -> Result<Option<Vec<R>>, SchemaError> {
        match self {
            Message::Data(b) => R::from_batch(b).map(Some),
            Message::EndOfClip(_) => Ok(None),
        }
    }
}

fn stream_named(name: &str) -> Result<Stream, NodeError> {
    Stream::ALL
        .into_iter()
        .find(|s| s.name() == name)
        .ok_or_else(|| NodeError::Wiring(format!("unknown schema '{name}' in the wiring")))
}

/// A node's place in its graph.
pub struct NodeContext {
    wiring: Wiring,
    session: Option<zenoh::Session>,
    inputs: HashMap<String, Receiver>,
}

impl NodeContext {
    /// The context of a node started by `stablehand run`.
    pub fn from_env() -> Result<Self, NodeError> {
        Self::new(Wiring::from_env().map_err(NodeError::Wiring)?)
    }

    pub fn new(wiring: Wiring) -> Result<Self, NodeError> {
        let session = wiring.zenoh.as_ref().map(open_session).transpose()?;
        let mut inputs = HashMap::new();
        for w in &wiring.inputs {
            inputs.insert(
                w.name.clone(),
                Receiver::open(w, session.as_ref(), &wiring.node)?,
            );
        }
        attach_in_background(inputs.values());
        Ok(Self {
            wiring,
            session,
            inputs,
        })
    }

    pub fn id(&self) -> &str {
        &self.wiring.node
    }

    pub fn run_id(&self) -> &str {
        &self.wiring.run_id
    }

    pub fn graph(&self) -> &str {
        &self.wiring.graph
    }

    /// The names of the inputs not taken yet, sorted.
    pub fn input_names(&self) -> Vec<String> {
        let mut v: Vec<String> = self.inputs.keys().cloned().collect();
        v.sort();
        v
    }

    /// Take input `name` (each input is taken once).
    pub fn input(&mut self, name: &str) -> Result<Receiver, NodeError> {
        self.inputs.remove(name).ok_or_else(|| {
            NodeError::Wiring(format!(
                "node '{}' has no input '{name}' in the graph file (inputs: {})",
                self.wiring.node,
                self.wiring
                    .inputs
                    .iter()
                    .map(|i| i.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
    }

    /// Open output `name`.
    pub fn output(&self, name: &str) -> Result<Sender, NodeError> {
        let w = self
            .wiring
            .outputs
            .iter()
            .find(|o| o.name == name)
            .ok_or_else(|| {
                NodeError::Wiring(format!(
                    "node '{}' has no output '{name}' in the graph file",
                    self.wiring.node
                ))
            })?;
        Sender::open(&self.wiring.node, w, self.session.as_ref())
    }
}

/// Attach every shared-memory input to its producer as soon as both exist, from a helper
/// thread: a node reads its inputs in its own order, and a producer must not wait for the
/// consumer to get round to one (see `shm`'s handshakes). The thread ends when all are attached
/// or dropped.
fn attach_in_background<'a>(inputs: impl Iterator<Item = &'a Receiver>) {
    let pending: Vec<std::sync::Weak<ShmSubscriber>> = inputs
        .filter_map(|r| match &r.link {
            InputLink::Shm(s, _) => Some(std::sync::Arc::downgrade(s)),
            InputLink::Zenoh(_) => None,
        })
        .collect();
    if pending.is_empty() {
        return;
    }
    std::thread::spawn(move || {
        let mut pending = pending;
        while !pending.is_empty() {
            pending.retain(|w| w.upgrade().is_some_and(|s| !s.attach().unwrap_or(false)));
            std::thread::sleep(Duration::from_millis(10));
        }
    });
}

/// The sending end of one output: to local consumers through iceoryx2, to remote ones through
/// Zenoh, the same bytes to both.
pub struct Sender {
    edge: String,
    stream: Stream,
    shm: Option<(ShmPublisher, usize)>,
    zenoh: Option<ZenohPublisher>,
    connected: bool,
    pub sent: u64,
}

impl Sender {
    fn open(
        node: &str,
        w: &OutputWire,
        session: Option<&zenoh::Session>,
    ) -> Result<Self, NodeError> {
        let shm = w
            .shm
            .clone()
            .map(|c| {
                let n = c.max_subscribers;
                ShmPublisher::new(c).map(|p| (p, n))
            })
            .transpose()?;
        let zenoh = match (&w.zenoh, session) {
            (Some(z), Some(s)) => Some(ZenohPublisher::new(s, z.clone())?),
            (Some(z), None) => {
                return Err(NodeError::Wiring(format!(
                    "output '{}' has remote consumers ({}) but the node has no Zenoh session",
                    w.name, z.key
                )));
            }
            _ => None,
        };
        Ok(Self {
            edge: format!("{node}/{}", w.name),
            stream: stream_named(&w.schema)?,
            shm,
            zenoh,
            connected: false,
            sent: 0,
        })
    }

    fn connect(&mut self) -> Result<(), NodeError> {
        if self.connected {
            return Ok(());
        }
        let deadline = Instant::now() + CONNECT_TIMEOUT;
        if let Some((p, n)) = &self.shm {
            let ready =
                p.wait_until_connected(deadline.saturating_duration_since(Instant::now()))?;
            if ready < *n {
                return Err(NodeError::Wiring(format!(
                    "{}: {ready} of {n} local consumer(s) connected after {CONNECT_TIMEOUT:?}",
                    self.edge
                )));
            }
        }
        if let Some(z) = &mut self.zenoh {
            z.wait_for_subscribers(CONNECT_TIMEOUT)?;
        }
        self.connected = true;
        Ok(())
    }

    fn publish(&mut self, batch: &RecordBatch) -> Result<(), NodeError> {
        self.connect()?;
        let parts =
            encode_parts(std::slice::from_ref(batch)).map_err(|source| NodeError::Schema {
                edge: self.edge.clone(),
                source,
            })?;
        if let Some((p, _)) = &self.shm {
            p.send_parts(&parts)?;
        }
        if let Some(z) = &mut self.zenoh {
            z.send_parts(&parts)?;
        }
        self.sent += 1;
        Ok(())
    }

    /// Send one batch of this output's stream (checked against the graph file's schema).
    pub fn send(&mut self, batch: &RecordBatch) -> Result<(), NodeError> {
        self.stream
            .check(batch.schema_ref())
            .map_err(|source| NodeError::Schema {
                edge: self.edge.clone(),
                source,
            })?;
        self.publish(batch)
    }

    /// Send typed rows.
    pub fn send_rows<R: Rows>(&mut self, rows: &[R]) -> Result<(), NodeError> {
        let batch = R::to_batch(rows).map_err(|source| NodeError::Schema {
            edge: self.edge.clone(),
            source,
        })?;
        self.send(&batch)
    }

    fn control(&mut self, c: Control) -> Result<(), NodeError> {
        let batch = Control::to_batch(&[c]).map_err(|source| NodeError::Schema {
            edge: self.edge.clone(),
            source,
        })?;
        self.publish(&batch)
    }

    /// Every frame of `clip` has been sent.
    pub fn end_clip(&mut self, clip: &str) -> Result<(), NodeError> {
        self.control(Control::EndOfClip {
            clip_id: clip.to_string(),
        })?;
        crate::ledger::mark_current(None);
        Ok(())
    }

    /// Nothing more will be sent. Returns once every consumer has received everything (a
    /// message still queued when its sender exits would be lost), or after [`END_TIMEOUT`] with a
    /// warning naming the edge (a consumer that died is the launcher's business).
    pub fn end(&mut self) -> Result<(), NodeError> {
        self.control(Control::EndOfStream)?;
        if let Some((p, n)) = &self.shm {
            let acked = p.wait_for_acks(END_TIMEOUT)?;
            if acked < *n {
                eprintln!(
                    "{}: {acked} of {n} local consumer(s) acknowledged the end",
                    self.edge
                );
            }
        }
        if let Some(z) = &self.zenoh {
            let n = z.subscribers_expected();
            let acked = z.wait_for_acks(n, END_TIMEOUT)?;
            if acked < n {
                eprintln!(
                    "{}: {acked} of {n} remote consumer(s) acknowledged the end",
                    self.edge
                );
            }
        }
        Ok(())
    }
}

/// A node that stops reading an input before its end (it has what it needs, or it failed)
/// releases the producer, which would otherwise wait for its acknowledgement. A lossy edge's
/// losses go to the node's log here (the count is also [`Receiver::dropped`]).
impl Drop for Receiver {
    fn drop(&mut self) {
        if self.dropped > 0 {
            eprintln!(
                "input '{}' from {}: lost {} of {} message(s) on its lossy edge (oldest dropped)",
                self.name,
                self.from,
                self.dropped,
                self.dropped + self.received
            );
        }
        if let Err(e) = self.release() {
            eprintln!("input '{}': {e}", self.name);
        }
    }
}

enum InputLink {
    /// With the most messages the subscriber may hold at once.
    Shm(std::sync::Arc<ShmSubscriber>, usize),
    Zenoh(ZenohSubscriber),
}

/// Copy batches out of shared memory onto the heap (one IPC round trip into an aligned
/// buffer), releasing their samples: for data a node keeps beyond the edge's borrow limit.
pub fn detach(batches: Vec<RecordBatch>) -> Result<Vec<RecordBatch>, SchemaError> {
    if batches.is_empty() {
        return Ok(batches);
    }
    let bytes = stablehand_schemas::ipc::encode_stream(&batches)?;
    let mut owned = arrow_buffer::MutableBuffer::with_capacity(bytes.len());
    owned.extend_from_slice(&bytes);
    stablehand_schemas::ipc::decode_stream(owned.into())
}

/// The receiving end of one input.
pub struct Receiver {
    name: String,
    from: String,
    stream: Stream,
    link: InputLink,
    timeout_ms: Option<u64>,
    pending: std::collections::VecDeque<Message>,
    ended: bool,
    /// Clips read ahead by [`Receiver::take_clip`], by id.
    held: HashMap<String, Vec<RecordBatch>>,
    last_seq: Option<u64>,
    /// Messages lost on a lossy edge (gaps in the sequence numbers).
    pub dropped: u64,
    pub received: u64,
}

impl Receiver {
    fn open(
        w: &InputWire,
        session: Option<&zenoh::Session>,
        node: &str,
    ) -> Result<Self, NodeError> {
        let link = match (&w.link, session) {
            (Link::Shm(c), _) => InputLink::Shm(
                std::sync::Arc::new(ShmSubscriber::new(c.clone(), w.ack_index)?),
                c.max_borrowed,
            ),
            (Link::Zenoh(z), Some(s)) => {
                InputLink::Zenoh(ZenohSubscriber::new(s, z.clone(), node)?)
            }
            (Link::Zenoh(z), None) => {
                return Err(NodeError::Wiring(format!(
                    "input '{}' is remote ({}) but the node has no Zenoh session",
                    w.name, z.key
                )));
            }
        };
        Ok(Self {
            name: w.name.clone(),
            from: w.from.clone(),
            stream: stream_named(&w.schema)?,
            link,
            timeout_ms: w.timeout_ms,
            pending: Default::default(),
            ended: false,
            held: HashMap::new(),
            last_seq: None,
            dropped: 0,
            received: 0,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    fn schema_err(&self, source: SchemaError) -> NodeError {
        NodeError::Schema {
            edge: format!("input '{}' from {}", self.name, self.from),
            source,
        }
    }

    fn count(&mut self, seq: Option<u64>) {
        // Sequence numbers start at 0: a gap before the first message or between two is loss.
        if let Some(seq) = seq {
            let expected = self.last_seq.map_or(0, |l| l + 1);
            self.dropped += seq.saturating_sub(expected);
        }
        if seq.is_some() {
            self.last_seq = seq;
        }
        self.received += 1;
    }

    /// Wait for one transport message (up to the input's timeout; forever without one).
    fn fill(&mut self) -> Result<(), NodeError> {
        let start = Instant::now();
        while !self.poll(Duration::from_millis(200))? {
            if let Some(ms) = self.timeout_ms
                && start.elapsed() >= Duration::from_millis(ms)
            {
                return Err(NodeError::Timeout {
                    input: self.name.clone(),
                    from: self.from.clone(),
                    ms,
                });
            }
        }
        Ok(())
    }

    /// Take one transport message if one comes within `wait`; whether one did.
    fn poll(&mut self, wait: Duration) -> Result<bool, NodeError> {
        let got = match &self.link {
            InputLink::Shm(s, _) => s.receive_timeout(wait)?.map(|r| (r.batches, Some(r.seq))),
            InputLink::Zenoh(z) => z.receive_timeout(wait)?.map(|r| (r.batches, r.seq)),
        };
        let Some((batches, seq)) = got else {
            return Ok(false);
        };
        self.count(seq);
        for b in batches {
            if Stream::Control.check(b.schema_ref()).is_ok() {
                for c in Control::from_batch(&b).map_err(|e| self.schema_err(e))? {
                    match c {
                        Control::EndOfClip { clip_id } => {
                            self.pending.push_back(Message::EndOfClip(clip_id))
                        }
                        Control::EndOfStream => self.release()?,
                    }
                }
            } else {
                self.stream
                    .check(b.schema_ref())
                    .map_err(|e| self.schema_err(e))?;
                self.pending.push_back(Message::Data(b));
            }
        }
        Ok(true)
    }

    /// The next message if one comes within `wait` (`None` if none did, or at the end of the
    /// stream: [`Receiver::is_ended`] tells which). For nodes that serve several inputs as
    /// messages arrive.
    pub fn try_recv(&mut self, wait: Duration) -> Result<Option<Message>, NodeError> {
        if self.pending.is_empty() && !self.ended {
            self.poll(wait)?;
        }
        Ok(self.pending.pop_front())
    }

    /// Whether the producer ended the stream and every message was taken.
    pub fn is_ended(&self) -> bool {
        self.ended && self.pending.is_empty()
    }

    /// The next message; `None` once the producer has ended the stream.
    pub fn recv(&mut self) -> Result<Option<Message>, NodeError> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Ok(Some(m));
            }
            if self.ended {
                return Ok(None);
            }
            self.fill()?;
        }
    }

    /// Every data batch of the next clip, through its end-of-clip marker; `None` at the end of
    /// the stream. Data after the last marker (a producer that ended mid-clip) is an error.
    pub fn next_clip(&mut self) -> Result<Option<(String, Vec<RecordBatch>)>, NodeError> {
        // Stay under the edge's borrow limit: a long clip in many chunks moves to the heap.
        let limit = match &self.link {
            InputLink::Shm(_, max_borrowed) => max_borrowed.saturating_sub(2).max(1),
            InputLink::Zenoh(_) => usize::MAX,
        };
        let (mut owned, mut borrowed) = (Vec::new(), Vec::new());
        loop {
            match self.recv()? {
                Some(Message::Data(b)) => {
                    borrowed.push(b);
                    if borrowed.len() >= limit {
                        let moved = detach(std::mem::take(&mut borrowed));
                        owned.extend(moved.map_err(|e| self.schema_err(e))?);
                    }
                }
                Some(Message::EndOfClip(clip)) => {
                    owned.extend(borrowed);
                    // The node works on this clip now (see `ledger`: poison clips).
                    crate::ledger::mark_current(Some(&clip));
                    return Ok(Some((clip, owned)));
                }
                None if owned.is_empty() && borrowed.is_empty() => {
                    crate::ledger::mark_current(None);
                    return Ok(None);
                }
                None => {
                    return Err(NodeError::Wiring(format!(
                        "input '{}' from {}: the stream ended in the middle of a clip",
                        self.name, self.from
                    )));
                }
            }
        }
    }

    /// The batches of clip `id` from this input, reading ahead past (and holding) other clips;
    /// `None` when the stream ends without it (the producer skipped it). This joins inputs
    /// whose producers handle clips in the same order but may each skip some.
    pub fn take_clip(&mut self, id: &str) -> Result<Option<Vec<RecordBatch>>, NodeError> {
        loop {
            if let Some(b) = self.held.remove(id) {
                return Ok(Some(b));
            }
            match self.next_clip()? {
                Some((clip, batches)) if clip == id => return Ok(Some(batches)),
                Some((clip, batches)) => {
                    let owned = detach(batches).map_err(|e| self.schema_err(e))?;
                    self.held.insert(clip, owned);
                }
                None => return Ok(None),
            }
        }
    }

    /// The rows of clip `id` (see [`Receiver::take_clip`]).
    pub fn take_clip_rows<R: Rows>(&mut self, id: &str) -> Result<Option<Vec<R>>, NodeError> {
        let Some(batches) = self.take_clip(id)? else {
            return Ok(None);
        };
        let mut rows = Vec::new();
        for b in &batches {
            rows.extend(R::from_batch(b).map_err(|e| self.schema_err(e))?);
        }
        Ok(Some(rows))
    }

    /// Tell the producer not to wait for this input's end (it is done with it).
    fn release(&mut self) -> Result<(), NodeError> {
        if !self.ended {
            self.ended = true;
            match &self.link {
                InputLink::Shm(s, _) => s.acknowledge_end()?,
                InputLink::Zenoh(z) => z.acknowledge_end()?,
            }
        }
        Ok(())
    }

    /// The rows of the next clip (see [`Receiver::next_clip`]).
    pub fn next_clip_rows<R: Rows>(&mut self) -> Result<Option<(String, Vec<R>)>, NodeError> {
        let Some((clip, batches)) = self.next_clip()? else {
            return Ok(None);
        };
        let mut rows = Vec::new();
        for b in &batches {
            rows.extend(R::from_batch(b).map_err(|e| self.schema_err(e))?);
        }
        Ok(Some((clip, rows)))
    }
}
