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
use crate::replica::{DealerWatch, Dispatcher, Item, Merge, MergedInput};
use crate::shm::{ShmPublisher, ShmSubscriber};
use crate::wiring::{InputWire, Link, OutputWire, Wiring};
use arrow_array::RecordBatch;
use stablehand_schemas::ipc::{encode_parts, parts_len};
use stablehand_schemas::rows::{Control, Rows};
use stablehand_schemas::{SchemaError, Stream};
use std::collections::HashMap;
use std::time::{Duration, Instant};
use zenoh::Wait;

pub use crate::link::{CONNECT_TIMEOUT, END_TIMEOUT, NodeError};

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
        crate::ledger::start_heartbeat();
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
            InputLink::Zenoh(_) | InputLink::Merged(_) => None,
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
    /// A replica set reading this output: its clips dealt out.
    dispatch: Option<Dispatcher>,
    /// The edge's largest message (`max_bytes`): a larger batch is sent in row slices.
    max_bytes: usize,
    connected: bool,
    pub sent: u64,
    /// Clips ended so far.
    pub ended: u64,
}

/// Whether this process is a replica reading dealt-out clips (set when such an input opens),
/// and the clips its outputs ended since its input last moved on: a clip taken but ended by no
/// output was skipped, and the dispatcher is told (it would otherwise wait for it).
static REPLICA: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static ENDED: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

fn note_ended(clip: &str) {
    if REPLICA.load(std::sync::atomic::Ordering::Relaxed)
        && let Ok(mut e) = ENDED.lock()
    {
        e.push(clip.to_string());
    }
}

/// Whether an output ended `clip` (forgetting it).
fn was_ended(clip: &str) -> bool {
    ENDED.lock().is_ok_and(|mut e| {
        let found = e.iter().any(|c| c == clip);
        e.retain(|c| c != clip);
        found
    })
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
        let no_session = |key: &str| {
            NodeError::Wiring(format!(
                "output '{}' has remote consumers ({key}) but the node has no Zenoh session",
                w.name
            ))
        };
        let zenoh = match (&w.zenoh, session) {
            (Some(z), Some(s)) => {
                let p = ZenohPublisher::new(s, z.clone())?;
                Some(match w.replica {
                    Some(i) => p.with_replica(i),
                    None => p,
                })
            }
            (Some(z), None) => return Err(no_session(&z.key)),
            _ => None,
        };
        let edge = format!("{node}/{}", w.name);
        let dispatch = match (&w.dispatch, session) {
            (Some(d), Some(s)) => Some(Dispatcher::new(s, d.clone(), &edge)?),
            (Some(d), None) => return Err(no_session(&d.key)),
            _ => None,
        };
        Ok(Self {
            edge,
            stream: stream_named(&w.schema)?,
            shm,
            zenoh,
            dispatch,
            max_bytes: w.max_bytes,
            connected: false,
            sent: 0,
            ended: 0,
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
        // Over the edge's message size: the rows go in two halves, each split again as needed
        // (consumers gather a clip's messages until its end; a single row over the size is
        // the transport's error, naming the edge).
        let rows = batch.num_rows();
        if parts_len(&parts) > self.max_bytes && rows > 1 {
            self.publish(&batch.slice(0, rows / 2))?;
            return self.publish(&batch.slice(rows / 2, rows - rows / 2));
        }
        if let Some((p, _)) = &self.shm {
            p.send_parts(&parts)?;
        }
        if let Some(z) = &mut self.zenoh {
            z.send_parts(&parts)?;
        }
        if let Some(d) = &mut self.dispatch {
            d.add(parts.iter().flat_map(|p| p.as_slice()).copied().collect());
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
        if let Some(d) = &mut self.dispatch {
            d.end_clip(clip)?;
        }
        note_ended(clip);
        self.ended += 1;
        let output = self.edge.rsplit('/').next().unwrap_or_default();
        crate::ledger::note_ended(output, self.ended);
        crate::ledger::mark_current(None);
        Ok(())
    }

    /// Nothing more will be sent. Returns once every consumer has received everything (a
    /// message still queued when its sender exits would be lost), or after [`END_TIMEOUT`] with a
    /// warning naming the edge (a consumer that died is the launcher's business).
    pub fn end(&mut self) -> Result<(), NodeError> {
        self.control(Control::EndOfStream)?;
        if let Some(d) = &mut self.dispatch {
            d.end()?;
        }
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
    /// From every replica of a set, merged (`replica`).
    Merged(MergedInput),
}

/// One message's batches as items: control rows become ends of clip or of stream, data batches
/// are checked against `stream`.
fn decode_items(
    stream: Stream,
    batches: Vec<RecordBatch>,
    edge: &str,
) -> Result<Vec<Item>, NodeError> {
    let schema_err = |source| NodeError::Schema {
        edge: edge.to_string(),
        source,
    };
    let mut items = Vec::new();
    for b in batches {
        if Stream::Control.check(b.schema_ref()).is_ok() {
            for c in Control::from_batch(&b).map_err(schema_err)? {
                items.push(match c {
                    Control::EndOfClip { clip_id } => Item::EndOfClip(clip_id),
                    Control::EndOfStream => Item::EndOfStream,
                });
            }
        } else {
            stream.check(b.schema_ref()).map_err(schema_err)?;
            items.push(Item::Data(b));
        }
    }
    Ok(items)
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
    /// An input of dealt-out clips: where skipped clips are reported, and the clip in hand.
    skips: Option<(zenoh::Session, String)>,
    dealer: Option<DealerWatch>,
    taken: Option<String>,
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
                let sub = ZenohSubscriber::new(s, z.clone(), node)?;
                match &w.merge {
                    Some(done_key) => {
                        let stream = stream_named(&w.schema)?;
                        let edge = format!("input '{}' from {}", w.name, w.from);
                        let merge = Merge::new(s, done_key.clone());
                        InputLink::Merged(MergedInput::spawn(sub, merge, move |b| {
                            decode_items(stream, b, &edge)
                        }))
                    }
                    None => InputLink::Zenoh(sub),
                }
            }
            (Link::Zenoh(z), None) => {
                return Err(NodeError::Wiring(format!(
                    "input '{}' is remote ({}) but the node has no Zenoh session",
                    w.name, z.key
                )));
            }
        };
        let skips = match (&w.dispatch, session) {
            (Some(prefix), Some(s)) => {
                REPLICA.store(true, std::sync::atomic::Ordering::Relaxed);
                // Keys carry no `@` (Zenoh's verbatim chunks): the replica's node, by its base id.
                let base = node.split('@').next().unwrap_or(node);
                Some((s.clone(), format!("{prefix}/skip/{base}")))
            }
            _ => None,
        };
        let dealer = match (&w.dispatch, session) {
            (Some(prefix), Some(s)) => Some(DealerWatch::new(s, prefix)?),
            _ => None,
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
            skips,
            dealer,
            taken: None,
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
            // The dealer ends its stream (and waits for the replicas' acknowledgements) before
            // it goes: gone without that, its host stopped mid-run.
            if let Some(d) = &mut self.dealer
                && d.gone()?
            {
                return Err(NodeError::DealerGone {
                    input: self.name.clone(),
                    from: self.from.clone(),
                });
            }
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
            InputLink::Merged(m) => {
                // Merged replicas number their messages each on their own: no gap is a loss.
                let items = m.recv_timeout(wait)?;
                if items.is_empty() {
                    return Ok(false);
                }
                self.received += 1;
                return self.deliver(items).map(|()| true);
            }
        };
        let Some((batches, seq)) = got else {
            return Ok(false);
        };
        // Dealt-out clips are numbered per replica index, across its restarts: no gap is a loss.
        self.count(seq.filter(|_| self.skips.is_none()));
        let edge = format!("input '{}' from {}", self.name, self.from);
        let items = decode_items(self.stream, batches, &edge)?;
        self.deliver(items)?;
        Ok(true)
    }

    fn deliver(&mut self, items: Vec<Item>) -> Result<(), NodeError> {
        for item in items {
            match item {
                Item::Data(b) => self.pending.push_back(Message::Data(b)),
                Item::EndOfClip(clip) => self.pending.push_back(Message::EndOfClip(clip)),
                Item::EndOfStream => self.release()?,
            }
        }
        Ok(())
    }

    /// On an input of dealt-out clips, as the node moves past the clip it took: if none of its
    /// outputs ended that clip, the node skipped it; tell the dispatcher.
    fn moved_on(&mut self) -> Result<(), NodeError> {
        let (Some((session, key)), Some(clip)) = (&self.skips, self.taken.take()) else {
            return Ok(());
        };
        if !was_ended(&clip) {
            session
                .put(key.clone(), clip.into_bytes())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(|e| ZenohError {
                    key: key.clone(),
                    why: e.to_string(),
                })?;
        }
        Ok(())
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
            InputLink::Zenoh(_) | InputLink::Merged(_) => usize::MAX,
        };
        self.moved_on()?;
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
                    if self.skips.is_some() {
                        self.taken = Some(clip.clone());
                    }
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
                InputLink::Merged(m) => m.acknowledge_end()?,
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
