//! Replica sets: the clips of one stream dealt out over Zenoh, each to one live replica of a
//! set of hosts, and the set's outputs merged back, each clip once.
//!
//! - **Dealing** ([`Dispatcher`], inside the producing node's output): each clip's messages are
//!   held until the clip is done. Replica `i` reads `{prefix}/{i}`; it is *live* while every one of
//!   its subscribers' liveliness tokens (`{prefix}/{i}/sub/{node}`) is present. A live replica
//!   gets at most [`CREDIT`] clips in flight, the least loaded first, so a slow or late replica
//!   takes less and a new one starts taking work as soon as its tokens appear.
//! - **Done**: a clip is done when every input outside the set that reads the set's outputs has
//!   reported it (`{prefix}/done/{node}/{input}`, put by the merging consumer as it receives the
//!   clip), or the replica node producing that output reported skipping it
//!   (`{prefix}/skip/{node}`, the node's id without its `@host`). Done clips leave memory.
//! - **Failure**: when a replica loses a token (its process died, its host went away), its clips
//!   not yet done go back to the head of the queue and on to the other replicas.
//! - **Merging** ([`Merge`], inside each consumer of a set's output): every replica publishes on
//!   the node's key with its index and process id after the sequence number; the consumer
//!   assembles each clip from one origin's messages and delivers it the first time it is
//!   complete. A clip finished twice (its replica died after finishing part of its outputs)
//!   comes out once; a partial one from a dead replica never does.
//! - **End**: once the source stream has ended and every clip is done, each live replica gets
//!   the end of the stream; the dispatcher waits for their acknowledgements. The first end a
//!   merging consumer sees ends its input: by then every clip had reached it.

use crate::link::{END_TIMEOUT, NodeError};
use crate::remote::{Origin, ZenohError, ZenohSubscriber};
use crate::wiring::Dispatch;
use arrow_array::RecordBatch;
use std::collections::{BTreeSet, HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

/// Clips in flight per live replica (one computing, one queued behind it).
pub const CREDIT: usize = 2;
/// Clips held ready beyond those in flight before the producer is held back.
pub const BACKLOG: usize = 4;
/// How long work may wait with no live replica before the run fails.
pub const ALONE_TIMEOUT: Duration = crate::link::CONNECT_TIMEOUT;

fn err(key: &str, why: impl std::fmt::Display) -> ZenohError {
    ZenohError {
        key: key.to_string(),
        why: why.to_string(),
    }
}

enum Cmd {
    Clip(String, Vec<Vec<u8>>),
    /// The end of the stream, with its messages.
    End(Vec<Vec<u8>>),
}

/// The dealing end of an output read by a replica set; the work runs on its own thread, so
/// replicas that die are noticed while the node itself waits on its inputs.
pub struct Dispatcher {
    key: String,
    clip: Vec<Vec<u8>>,
    tx: Option<SyncSender<Cmd>>,
    thread: Option<JoinHandle<Result<(), ZenohError>>>,
}

impl Dispatcher {
    /// `edge`: the output's name for messages (`node/output`).
    pub fn new(session: &zenoh::Session, d: Dispatch, edge: &str) -> Result<Self, ZenohError> {
        let key = d.key.clone();
        let dealer = Dealer::new(session, d, edge)?;
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let thread = std::thread::spawn(move || dealer.run(rx));
        Ok(Self {
            key,
            clip: Vec::new(),
            tx: Some(tx),
            thread: Some(thread),
        })
    }

    /// One encoded message of the current clip.
    pub fn add(&mut self, message: Vec<u8>) {
        self.clip.push(message);
    }

    fn send(&mut self, cmd: Cmd) -> Result<(), ZenohError> {
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(cmd).is_ok());
        if sent {
            return Ok(());
        }
        self.join()?;
        Err(err(&self.key, "the dispatcher stopped"))
    }

    fn join(&mut self) -> Result<(), ZenohError> {
        self.tx = None;
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(err(&self.key, "the dispatcher panicked")),
            None => Ok(()),
        }
    }

    /// The current clip is complete: queue it (waits while the backlog is full).
    pub fn end_clip(&mut self, clip: &str) -> Result<(), ZenohError> {
        let messages = std::mem::take(&mut self.clip);
        self.send(Cmd::Clip(clip.to_string(), messages))
    }

    /// The current messages end the stream: returns once every clip is done and every live
    /// replica has acknowledged the end.
    pub fn end(&mut self) -> Result<(), ZenohError> {
        let messages = std::mem::take(&mut self.clip);
        self.send(Cmd::End(messages))?;
        self.join()
    }
}

struct Clip {
    order: u64,
    id: String,
    messages: Vec<Vec<u8>>,
    /// The replica it was last given to.
    replica: usize,
}

struct Dealer {
    d: Dispatch,
    edge: String,
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    seq: Vec<u64>,
    tokens: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    done: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    skips: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    acks: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    /// Each replica's subscriber tokens present now.
    live: Vec<BTreeSet<String>>,
    pending: VecDeque<Clip>,
    in_flight: Vec<Clip>,
    /// Per clip: the consumers (`node/input`) that have it, and the producers that skipped it.
    reported: HashMap<String, BTreeSet<String>>,
    skipped: HashMap<String, BTreeSet<String>>,
    /// Clips each replica finished (done while it held them).
    finished: Vec<usize>,
    /// Set at the end, when replicas leaving is expected.
    ending: bool,
    /// Held while dealing (see [`DealerWatch`]).
    _token: zenoh::liveliness::LivelinessToken,
}

impl Dealer {
    fn new(session: &zenoh::Session, d: Dispatch, edge: &str) -> Result<Self, ZenohError> {
        let key = d.key.clone();
        let e = |x| err(&key, x);
        let publishers = (0..d.hosts.len())
            .map(|i| {
                session
                    .declare_publisher(format!("{key}/{i}"))
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .map_err(e)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let fifo = || zenoh::handlers::FifoChannel::new(1024);
        let tokens = session
            .liveliness()
            .declare_subscriber(format!("{key}/*/sub/*"))
            .history(true)
            .with(fifo())
            .wait()
            .map_err(e)?;
        let subscribe = |k: String| session.declare_subscriber(k).with(fifo()).wait().map_err(e);
        let token = session
            .liveliness()
            .declare_token(format!("{key}/dealer"))
            .wait()
            .map_err(e)?;
        Ok(Self {
            edge: edge.to_string(),
            seq: vec![0; d.hosts.len()],
            live: vec![BTreeSet::new(); d.hosts.len()],
            finished: vec![0; d.hosts.len()],
            publishers,
            tokens,
            done: subscribe(format!("{key}/done/**"))?,
            skips: subscribe(format!("{key}/skip/*"))?,
            acks: subscribe(format!("{key}/*/ack/*"))?,
            pending: VecDeque::new(),
            ending: false,
            _token: token,
            in_flight: Vec::new(),
            reported: HashMap::new(),
            skipped: HashMap::new(),
            d,
        })
    }

    fn is_live(&self, i: usize) -> bool {
        self.live[i].len() >= self.d.subscribers.max(1)
    }

    /// The replica index and the node in a key `{prefix}/{i}/{what}/{node}`.
    fn replica_of(&self, key: &str) -> Option<(usize, String)> {
        let rest = key.strip_prefix(&self.d.key)?.strip_prefix('/')?;
        let mut parts = rest.splitn(3, '/');
        let i: usize = parts.next()?.parse().ok()?;
        let node = parts.nth(1)?.to_string();
        (i < self.live.len()).then_some((i, node))
    }

    /// Tokens that appeared or went; a replica that stops being live gives back its clips.
    fn watch(&mut self) -> Result<(), ZenohError> {
        while let Some(s) = self.tokens.try_recv().map_err(|e| err(&self.d.key, e))? {
            let Some((i, node)) = self.replica_of(s.key_expr().as_str()) else {
                continue;
            };
            let was = self.is_live(i);
            match s.kind() {
                SampleKind::Put => _ = self.live[i].insert(node),
                SampleKind::Delete => _ = self.live[i].remove(&node),
            }
            let host = &self.d.hosts[i];
            match (was, self.is_live(i)) {
                (false, true) => eprintln!("{}: replica {i} ({host}) is taking clips", self.edge),
                (true, false) => self.lost(i),
                _ => {}
            }
        }
        Ok(())
    }

    fn lost(&mut self, i: usize) {
        let (back, keep): (Vec<Clip>, Vec<Clip>) = std::mem::take(&mut self.in_flight)
            .into_iter()
            .partition(|c| c.replica == i);
        self.in_flight = keep;
        if self.ending {
            return;
        }
        eprintln!(
            "{}: replica {i} ({}) is gone; {} clip(s) it held go to the others{}",
            self.edge,
            self.d.hosts[i],
            back.len(),
            if back.is_empty() {
                String::new()
            } else {
                format!(
                    " ({})",
                    back.iter()
                        .map(|c| c.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
        let mut queue: Vec<Clip> = back.into_iter().chain(self.pending.drain(..)).collect();
        queue.sort_by_key(|c| c.order);
        self.pending = queue.into();
    }

    /// Done and skip reports; clips now done leave memory.
    fn read_reports(&mut self) -> Result<(), ZenohError> {
        let key = self.d.key.clone();
        let text = |s: &Sample| String::from_utf8_lossy(&s.payload().to_bytes()).to_string();
        while let Some(s) = self.done.try_recv().map_err(|e| err(&key, e))? {
            let Some(who) = s.key_expr().as_str().strip_prefix(&format!("{key}/done/")) else {
                continue;
            };
            let who = who.to_string();
            self.reported.entry(text(&s)).or_default().insert(who);
        }
        while let Some(s) = self.skips.try_recv().map_err(|e| err(&key, e))? {
            let base = s.key_expr().as_str().rsplit('/').next().unwrap_or_default();
            let base = base.to_string();
            self.skipped.entry(text(&s)).or_default().insert(base);
        }
        let mut finished = std::mem::take(&mut self.finished);
        self.in_flight.retain(|c| {
            let done = self.d.outgoing.iter().all(|(producer, consumer)| {
                self.reported
                    .get(&c.id)
                    .is_some_and(|r| r.contains(consumer))
                    || self
                        .skipped
                        .get(&c.id)
                        .is_some_and(|s| s.contains(producer))
            });
            if done {
                finished[c.replica] += 1;
            }
            !done
        });
        self.finished = finished;
        Ok(())
    }

    fn publish(&mut self, i: usize, messages: &[Vec<u8>]) -> Result<(), ZenohError> {
        for m in messages {
            self.publishers[i]
                .put(m.clone())
                .attachment(self.seq[i].to_le_bytes().to_vec())
                .wait()
                .map_err(|e| err(&self.d.key, e))?;
            self.seq[i] += 1;
        }
        Ok(())
    }

    /// Give queued clips to live replicas with credit, the least loaded first.
    fn deal(&mut self) -> Result<(), ZenohError> {
        while !self.pending.is_empty() {
            let load = |i: usize| self.in_flight.iter().filter(|c| c.replica == i).count();
            let Some(i) = (0..self.live.len())
                .filter(|&i| self.is_live(i) && load(i) < CREDIT)
                .min_by_key(|&i| load(i))
            else {
                break;
            };
            let mut clip = self.pending.pop_front().expect("not empty");
            self.publish(i, &clip.messages)?;
            clip.replica = i;
            self.in_flight.push(clip);
        }
        Ok(())
    }

    fn run(mut self, rx: Receiver<Cmd>) -> Result<(), ZenohError> {
        let mut end = None;
        let mut order = 0;
        let mut alone_since = Instant::now();
        while end.is_none() || !self.pending.is_empty() || !self.in_flight.is_empty() {
            self.watch()?;
            self.read_reports()?;
            if end.is_none() && self.pending.len() < BACKLOG {
                match rx.recv_timeout(Duration::from_millis(5)) {
                    Ok(Cmd::Clip(id, messages)) => {
                        order += 1;
                        self.pending.push_back(Clip {
                            order,
                            id,
                            messages,
                            replica: 0,
                        });
                    }
                    Ok(Cmd::End(messages)) => end = Some(messages),
                    Err(RecvTimeoutError::Timeout) => {}
                    // The node stopped without ending its stream (it failed): nothing to finish.
                    Err(RecvTimeoutError::Disconnected) => return Ok(()),
                }
            } else {
                std::thread::sleep(Duration::from_millis(5));
            }
            self.deal()?;
            let waiting = !self.pending.is_empty() || !self.in_flight.is_empty();
            if !waiting || (0..self.live.len()).any(|i| self.is_live(i)) {
                alone_since = Instant::now();
            } else if alone_since.elapsed() > ALONE_TIMEOUT {
                return Err(err(
                    &self.d.key,
                    format!(
                        "no replica of {} has been live for {ALONE_TIMEOUT:?} with {} clip(s) waiting",
                        self.d.hosts.join(", "),
                        self.pending.len() + self.in_flight.len()
                    ),
                ));
            }
        }
        self.finish(end.unwrap_or_default())
    }

    /// Every clip is done: end the stream at every live replica and wait for their
    /// acknowledgements (a replica that dies meanwhile is not waited for).
    fn finish(mut self, eos: Vec<Vec<u8>>) -> Result<(), ZenohError> {
        self.watch()?;
        self.ending = true;
        let ending: Vec<usize> = (0..self.live.len()).filter(|&i| self.is_live(i)).collect();
        for &i in &ending {
            self.publish(i, &eos)?;
        }
        let deadline = Instant::now() + END_TIMEOUT;
        let mut acked: HashSet<(usize, String)> = HashSet::new();
        loop {
            self.watch()?;
            let open: Vec<usize> = ending
                .iter()
                .copied()
                .filter(|&i| self.is_live(i))
                .filter(|&i| acked.iter().filter(|(r, _)| *r == i).count() < self.d.subscribers)
                .collect();
            if open.is_empty() || Instant::now() > deadline {
                if !open.is_empty() {
                    eprintln!(
                        "{}: replica(s) {open:?} did not acknowledge the end within {END_TIMEOUT:?}",
                        self.edge
                    );
                }
                break;
            }
            let next = Instant::now() + Duration::from_millis(50);
            if let Some(s) = self
                .acks
                .recv_deadline(next)
                .map_err(|e| err(&self.d.key, e))?
                && let Some(r) = self.replica_of(s.key_expr().as_str())
            {
                acked.insert(r);
            }
        }
        let share: Vec<String> = (0..self.live.len())
            .map(|i| format!("{} {}", self.d.hosts[i], self.finished[i]))
            .collect();
        eprintln!(
            "{}: clips done per replica: {}",
            self.edge,
            share.join(", ")
        );
        Ok(())
    }
}

/// A replica's view of its dealer, whose liveliness token `{prefix}/dealer` is up while it
/// deals: a replica that starts after the last clip was dealt, or whose dealer went away, ends
/// its input instead of waiting for ever; one that never sees a dealer fails after
/// [`ALONE_TIMEOUT`].
pub struct DealerWatch {
    prefix: String,
    tokens: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    present: bool,
    seen: bool,
    since: Instant,
}

impl DealerWatch {
    pub fn new(session: &zenoh::Session, prefix: &str) -> Result<Self, ZenohError> {
        let tokens = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/dealer"))
            .history(true)
            .with(zenoh::handlers::FifoChannel::new(16))
            .wait()
            .map_err(|e| err(prefix, e))?;
        Ok(Self {
            prefix: prefix.to_string(),
            tokens,
            present: false,
            seen: false,
            since: Instant::now(),
        })
    }

    /// Whether the dealer was here and is gone (no more clips will come).
    pub fn gone(&mut self) -> Result<bool, ZenohError> {
        while let Some(s) = self.tokens.try_recv().map_err(|e| err(&self.prefix, e))? {
            self.present = s.kind() == SampleKind::Put;
            self.seen |= self.present;
        }
        if !self.seen && self.since.elapsed() > ALONE_TIMEOUT {
            return Err(err(
                &self.prefix,
                format!(
                    "no dealer of this replica set for {ALONE_TIMEOUT:?} (is its producer's host up?)"
                ),
            ));
        }
        Ok(self.seen && !self.present)
    }
}

/// One decoded message's content, in order.
#[derive(Debug)]
pub enum Item {
    Data(RecordBatch),
    EndOfClip(String),
    EndOfStream,
}

/// The merging end of an input read from every replica of a set.
pub struct Merge {
    session: zenoh::Session,
    done_key: String,
    partial: HashMap<Origin, Vec<RecordBatch>>,
    delivered: HashSet<String>,
}

impl Merge {
    pub fn new(session: &zenoh::Session, done_key: String) -> Self {
        Self {
            session: session.clone(),
            done_key,
            partial: HashMap::new(),
            delivered: HashSet::new(),
        }
    }

    /// The items of one message from `origin`, in; what to deliver, out: each clip whole, the
    /// first time it is complete, and reported done (every time, so a dispatcher that gave it
    /// out twice hears of it either way).
    pub fn accept(
        &mut self,
        origin: Option<Origin>,
        items: Vec<Item>,
    ) -> Result<Vec<Item>, ZenohError> {
        let origin = origin.unwrap_or(Origin { replica: 0, pid: 0 });
        let mut out = Vec::new();
        for item in items {
            match item {
                Item::Data(b) => self.partial.entry(origin).or_default().push(b),
                Item::EndOfClip(clip) => {
                    let batches = self.partial.remove(&origin).unwrap_or_default();
                    if self.delivered.insert(clip.clone()) {
                        out.extend(batches.into_iter().map(Item::Data));
                        out.push(Item::EndOfClip(clip.clone()));
                    }
                    self.session
                        .put(self.done_key.clone(), clip.into_bytes())
                        .congestion_control(CongestionControl::Block)
                        .wait()
                        .map_err(|e| err(&self.done_key, e))?;
                }
                Item::EndOfStream => out.push(Item::EndOfStream),
            }
        }
        Ok(out)
    }
}

/// An input merged from every replica of a set, drained on its own thread so that each clip is
/// reported done as it arrives, whatever order the node reads its inputs in: a node that waits on
/// another input first must not hold up the replicas, whose credit returns only with done clips.
/// (What it holds is bounded by the dealer's credit and the producer's own backpressure.)
pub struct MergedInput {
    subscriber: Arc<ZenohSubscriber>,
    rx: mpsc::Receiver<Result<Vec<Item>, NodeError>>,
}

impl MergedInput {
    /// `decode`: one message's batches as items (schema-checked).
    pub fn spawn(
        subscriber: ZenohSubscriber,
        mut merge: Merge,
        decode: impl Fn(Vec<RecordBatch>) -> Result<Vec<Item>, NodeError> + Send + 'static,
    ) -> Self {
        let subscriber = Arc::new(subscriber);
        let (tx, rx) = mpsc::channel();
        let sub = subscriber.clone();
        std::thread::spawn(move || {
            loop {
                let got = match sub.receive_timeout(Duration::from_millis(100)) {
                    Ok(Some(r)) => {
                        decode(r.batches).and_then(|items| Ok(merge.accept(r.origin, items)?))
                    }
                    // A heartbeat: sending it fails once the input is gone.
                    Ok(None) => Ok(Vec::new()),
                    Err(e) => Err(e.into()),
                };
                let last = got.as_ref().map_or(true, |items| {
                    items.iter().any(|i| matches!(i, Item::EndOfStream))
                });
                if tx.send(got).is_err() || last {
                    break;
                }
            }
        });
        Self { subscriber, rx }
    }

    /// The merged items that came within `wait` (none: empty).
    pub fn recv_timeout(&self, wait: Duration) -> Result<Vec<Item>, NodeError> {
        match self.rx.recv_timeout(wait) {
            Ok(r) => r,
            Err(RecvTimeoutError::Timeout) => Ok(Vec::new()),
            Err(RecvTimeoutError::Disconnected) => Err(NodeError::Wiring(
                "a merged input was read after its end".into(),
            )),
        }
    }

    pub fn acknowledge_end(&self) -> Result<(), ZenohError> {
        self.subscriber.acknowledge_end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(v: i32) -> RecordBatch {
        let a = arrow_array::Int32Array::from(vec![v]);
        RecordBatch::try_from_iter([("v", std::sync::Arc::new(a) as arrow_array::ArrayRef)])
            .unwrap()
    }

    fn session() -> zenoh::Session {
        let mut c = zenoh::Config::default();
        for (k, v) in [
            ("scouting/multicast/enabled", "false"),
            ("listen/endpoints", "[]"),
        ] {
            c.insert_json5(k, v).unwrap();
        }
        zenoh::open(c).wait().unwrap()
    }

    fn values(items: &[Item]) -> Vec<String> {
        items
            .iter()
            .map(|i| match i {
                Item::Data(b) => {
                    let a = b
                        .column(0)
                        .as_any()
                        .downcast_ref::<arrow_array::Int32Array>();
                    a.unwrap().value(0).to_string()
                }
                Item::EndOfClip(c) => format!("end {c}"),
                Item::EndOfStream => "eos".into(),
            })
            .collect()
    }

    #[test]
    fn a_clip_comes_out_whole_once_and_a_dead_replicas_part_never() {
        let s = session();
        let mut m = Merge::new(&s, "t/done/x/y".into());
        let (a, b) = (
            Some(Origin { replica: 0, pid: 1 }),
            Some(Origin { replica: 1, pid: 2 }),
        );
        // Replica 0 sends half of clip c, then dies; replica 1 sends c whole, interleaved with
        // replica 0's d.
        assert!(m.accept(a, vec![Item::Data(batch(1))]).unwrap().is_empty());
        assert!(m.accept(b, vec![Item::Data(batch(2))]).unwrap().is_empty());
        let got = m.accept(b, vec![Item::Data(batch(3)), Item::EndOfClip("c".into())]);
        assert_eq!(values(&got.unwrap()), ["2", "3", "end c"]);
        // Replica 0 (a slow one, not dead after all) finishes c too: not delivered again.
        let got = m.accept(a, vec![Item::Data(batch(4)), Item::EndOfClip("c".into())]);
        assert!(got.unwrap().is_empty());
        let got = m.accept(a, vec![Item::Data(batch(5)), Item::EndOfClip("d".into())]);
        assert_eq!(values(&got.unwrap()), ["5", "end d"]);
        let got = m.accept(b, vec![Item::EndOfStream]).unwrap();
        assert_eq!(values(&got), ["eos"]);
    }
}
