//! Local edges over iceoryx2 shared memory: one `[u8]` publish–subscribe service per output,
//! 64-byte payload alignment, a static slice of `max_bytes`, a `u64` user header carrying the
//! message's sequence number (so a lossy receiver can count what it lost); each message is one
//! Arrow IPC stream (the wire format of `stablehand-schemas`).
//!
//! - **Send: one copy.** The stream's parts (framing plus the batch's own column buffers) are
//!   sized first, the loan is exactly that size, and the parts are copied straight into it.
//! - **Receive: zero copies.** The `RecordBatch` buffers point into the shared-memory sample,
//!   which stays borrowed until the last array referencing it is dropped.
//! - **Wake-ups** go through an iceoryx2 event service beside the data service: the publisher
//!   notifies after each send; a waiting subscriber sleeps in its listener, not in a poll loop.
//! - **Policies.** A lossless service has safe overflow off and its publisher retries until
//!   delivered (backpressure); a lossy one overwrites the oldest queued message.
//! - **Handshakes.** iceoryx2 only applies backpressure on a connection both sides have
//!   attached (a subscriber attaches when it first looks for samples after the publisher
//!   appeared); before that a full queue discards. And a sample still queued when its publisher
//!   goes away is lost. So each subscriber signals on a third (event) service — with its own
//!   event ids — once when it has attached ("ready", id `max_subscribers + index`) and once when
//!   it has received the end of the stream ("ack", id `index`); a lossless publisher waits for
//!   every ready before its first message and for every ack before it drops.

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use stablehand_schemas::ipc::{decode_stream, encode_parts, parts_len, write_parts};
use std::ptr::NonNull;
use std::sync::Arc;
use std::time::Duration;

type Svc = ipc_threadsafe::Service;

#[derive(Debug, thiserror::Error)]
#[error("shared-memory edge '{service}': {why}")]
pub struct ShmError {
    pub service: String,
    pub why: String,
}

fn err(service: &str, why: impl std::fmt::Debug) -> ShmError {
    ShmError {
        service: service.to_string(),
        why: format!("{why:?}"),
    }
}

/// Every queue depth, size and policy of a service, spelled out where it is created. The
/// publisher and every subscriber derive the same values from the graph file.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EdgeConfig {
    pub service: String,
    pub max_bytes: usize,
    pub max_subscribers: usize,
    /// Per-subscriber queue depth.
    pub queue: usize,
    pub history: usize,
    /// How many received messages a subscriber may hold at once (live RecordBatches).
    pub max_borrowed: usize,
    /// Backpressure instead of overwriting the oldest message.
    pub lossless: bool,
}

/// iceoryx2 warns on stderr when no config file exists; keep its own logs to errors unless
/// `IOX2_LOG_LEVEL` says otherwise.
fn quiet_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

type Factory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], u64>;
type Events = iceoryx2::service::port_factory::event::PortFactory<Svc>;

/// The data service, its wake-up events (publisher → subscribers) and its acknowledgements
/// (subscribers → publisher).
struct Services {
    node: Node<Svc>,
    data: Factory,
    wake: Events,
    acks: Events,
}

fn service_name(service: &str) -> Result<ServiceName, ShmError> {
    service.try_into().map_err(|e| err(service, e))
}

/// The iceoryx2 configuration of every edge: its root directory and shared-memory prefix are the
/// user's own (`/tmp/iceoryx2-u{uid}/`, `iox2_u{uid}_`), so that several users of one machine
/// can run graphs (the default `/tmp/iceoryx2` is owned by whoever ran first, mode 750).
pub fn config() -> &'static Config {
    static CONFIG: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    CONFIG.get_or_init(|| {
        // SAFETY: getuid cannot fail.
        let uid = unsafe { libc::getuid() };
        let mut c = Config::global_config().clone();
        let root = format!("/tmp/iceoryx2-u{uid}/");
        if let Ok(p) = iceoryx2_bb_system_types::path::Path::new(root.as_bytes()) {
            c.global.set_root_path(&p);
        }
        if let Ok(f) =
            iceoryx2_bb_system_types::file_name::FileName::new(format!("iox2_u{uid}_").as_bytes())
        {
            c.global.prefix = f;
        }
        c
    })
}

/// An iceoryx2 node and the edge's services, opened or created with every limit of `cfg`.
fn open(cfg: &EdgeConfig) -> Result<Services, ShmError> {
    quiet_logs();
    let e = |why: &dyn std::fmt::Debug| err(&cfg.service, format!("{why:?}"));
    let node = NodeBuilder::new()
        .config(config())
        .create::<Svc>()
        .map_err(|x| e(&x))?;
    let data = node
        .service_builder(&service_name(&cfg.service)?)
        .publish_subscribe::<[u8]>()
        .user_header::<u64>()
        .payload_alignment(Alignment::new(64).expect("64 is a power of two"))
        .enable_safe_overflow(!cfg.lossless)
        .max_publishers(1)
        .max_subscribers(cfg.max_subscribers)
        .subscriber_max_buffer_size(cfg.queue)
        .subscriber_max_borrowed_samples(cfg.max_borrowed)
        .history_size(cfg.history)
        .open_or_create()
        .map_err(|x| e(&x))?;
    let wake = node
        .service_builder(&service_name(&format!("{}/wake", cfg.service))?)
        .event()
        .max_notifiers(1)
        .max_listeners(cfg.max_subscribers)
        .open_or_create()
        .map_err(|x| e(&x))?;
    let acks = node
        .service_builder(&service_name(&format!("{}/ack", cfg.service))?)
        .event()
        .max_notifiers(cfg.max_subscribers)
        .max_listeners(1)
        .event_id_max_value(2 * cfg.max_subscribers)
        .open_or_create()
        .map_err(|x| e(&x))?;
    Ok(Services {
        node,
        data,
        wake,
        acks,
    })
}

pub struct ShmPublisher {
    cfg: EdgeConfig,
    publisher: Publisher<Svc, [u8], u64>,
    notifier: Notifier<Svc>,
    acks: Listener<Svc>,
    /// The data service, to see which subscribers are still attached.
    data: Factory,
    seq: std::cell::Cell<u64>,
    _node: Node<Svc>,
}

/// How often a waiting publisher looks whether its subscribers are still there.
const PRESENCE_POLL: Duration = Duration::from_millis(250);

impl ShmPublisher {
    pub fn new(cfg: EdgeConfig) -> Result<Self, ShmError> {
        let Services {
            node,
            data,
            wake,
            acks,
        } = open(&cfg)?;
        let backpressure = if cfg.lossless {
            BackpressureStrategy::RetryUntilDelivered
        } else {
            BackpressureStrategy::DiscardData
        };
        // The handshake listener exists before the publisher does: a subscriber signals as soon
        // as it sees the publisher, and a signal with no listener yet would be lost.
        let acks = acks
            .listener_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        let publisher = data
            .publisher_builder()
            .initial_max_slice_len(cfg.max_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(backpressure)
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        let notifier = wake
            .notifier_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        Ok(Self {
            cfg,
            publisher,
            notifier,
            acks,
            data,
            seq: std::cell::Cell::new(0),
            _node: node,
        })
    }

    /// Collect distinct subscriber signals with ids in `range` until every subscriber has sent
    /// one or `timeout` passes; returns how many did. With `until_gone`, also stop once no
    /// subscriber is attached to the data service any more: one that has detached cannot
    /// receive anything, whether or not its signal arrived (see [`Self::wait_for_acks`]).
    fn collect(
        &self,
        range: std::ops::Range<usize>,
        timeout: Duration,
        until_gone: bool,
    ) -> Result<usize, ShmError> {
        let start = range.start;
        let deadline = std::time::Instant::now() + timeout;
        let mut seen = std::collections::BTreeSet::new();
        let mut gone = false;
        while seen.len() < range.len() {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            if until_gone && self.data.dynamic_config().number_of_subscribers() == 0 {
                // Look again after the signals queued so far are read: a subscriber signals
                // before it detaches, so its signal is either read below or lost.
                if gone {
                    break;
                }
                gone = true;
            }
            let woke = self.acks.timed_wait(
                |a| {
                    if range.contains(&a.id.as_value()) {
                        seen.insert(a.id.as_value());
                    }
                },
                left.min(PRESENCE_POLL),
            );
            spurious_ok(woke).map_err(|e| err(&self.cfg.service, e))?;
        }
        if seen.len() < range.len() {
            let missing: Vec<usize> = range
                .filter(|i| !seen.contains(i))
                .map(|i| i - start)
                .collect();
            let why = if gone {
                "detached without a signal"
            } else {
                "no signal yet"
            };
            eprintln!("{}: subscriber(s) {missing:?}: {why}", self.cfg.service);
        }
        Ok(seen.len())
    }

    /// Wait until every subscriber has attached (see the module docs); returns how many did
    /// within `timeout`.
    pub fn wait_until_connected(&self, timeout: Duration) -> Result<usize, ShmError> {
        let n = self.cfg.max_subscribers;
        self.collect(n..2 * n, timeout, false)
    }

    /// Wait until every subscriber has acknowledged the end of the stream, or has detached
    /// (its process ended: a subscriber acknowledges before it detaches, but an
    /// acknowledgement sent as the process exits can be lost, and waiting for it would hold
    /// this publisher for the whole `timeout`); returns how many acknowledged within `timeout`.
    pub fn wait_for_acks(&self, timeout: Duration) -> Result<usize, ShmError> {
        self.collect(0..self.cfg.max_subscribers, timeout, true)
    }

    /// Send batches as one IPC stream, written straight into the loaned sample (one copy). A
    /// message over `max_bytes` is an error naming the edge.
    pub fn send(&self, batches: &[RecordBatch]) -> Result<(), ShmError> {
        let parts = encode_parts(batches).map_err(|e| err(&self.cfg.service, e))?;
        self.send_parts(&parts)
    }

    /// Send an already encoded stream (see [`encode_parts`]).
    pub fn send_parts(&self, parts: &[Buffer]) -> Result<(), ShmError> {
        let len = parts_len(parts);
        if len > self.cfg.max_bytes {
            return Err(err(
                &self.cfg.service,
                format!(
                    "message of {len} bytes exceeds max_bytes {}",
                    self.cfg.max_bytes
                ),
            ));
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| err(&self.cfg.service, e))?;
        write_parts(parts, sample.payload_mut()).map_err(|e| err(&self.cfg.service, e))?;
        *sample.user_header_mut() = self.seq.get();
        self.seq.set(self.seq.get() + 1);
        // SAFETY: write_parts initialised every byte of the payload.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| err(&self.cfg.service, e))?;
        self.notifier
            .notify()
            .map_err(|e| err(&self.cfg.service, e))?;
        Ok(())
    }
}

/// Keeps a received sample alive for as long as any Arrow buffer points into it.
struct SampleOwner(#[allow(dead_code)] Sample<Svc, [u8], u64>);
// SAFETY: the owner is only kept alive and dropped, never read through a shared reference.
unsafe impl Sync for SampleOwner {}
impl std::panic::RefUnwindSafe for SampleOwner {}

pub struct ShmSubscriber {
    cfg: EdgeConfig,
    /// This subscriber's index among the service's subscribers (its signal ids).
    index: usize,
    subscriber: Subscriber<Svc, [u8], u64>,
    listener: Listener<Svc>,
    ack: Notifier<Svc>,
    data: Factory,
    ready: std::sync::atomic::AtomicBool,
    _node: Node<Svc>,
}

/// A received message: its batches alias the shared-memory sample.
pub struct Received {
    pub batches: Vec<RecordBatch>,
    /// The publisher's sequence number of this message (0, 1, 2, … per publisher).
    pub seq: u64,
    /// Address range of the sample, for zero-copy checks.
    pub sample_range: std::ops::Range<usize>,
}

impl ShmSubscriber {
    /// Subscriber `index` (0-based, distinct per subscriber of the service) of `cfg`'s service.
    pub fn new(cfg: EdgeConfig, index: usize) -> Result<Self, ShmError> {
        if index >= cfg.max_subscribers {
            return Err(err(
                &cfg.service,
                format!(
                    "subscriber index {index} ≥ max_subscribers {}",
                    cfg.max_subscribers
                ),
            ));
        }
        let Services {
            node,
            data,
            wake,
            acks,
        } = open(&cfg)?;
        let subscriber = data
            .subscriber_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        let listener = wake
            .listener_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        let ack = acks
            .notifier_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        Ok(Self {
            cfg,
            index,
            subscriber,
            listener,
            ack,
            data,
            ready: std::sync::atomic::AtomicBool::new(false),
            _node: node,
        })
    }

    fn signal(&self, id: usize) -> Result<(), ShmError> {
        self.ack
            .notify_with_custom_event_id(EventId::new(id))
            .map(|_| ())
            .map_err(|e| err(&self.cfg.service, e))
    }

    /// Once the publisher exists: attach to it and tell it so. Returns whether attached.
    /// Called on every receive, and by the node SDK from a helper thread so that a consumer
    /// busy with another input does not hold this producer back.
    pub fn attach(&self) -> Result<bool, ShmError> {
        use std::sync::atomic::Ordering;
        if !self.ready.load(Ordering::Acquire)
            && self.data.dynamic_config().number_of_publishers() > 0
        {
            // A publisher that is still setting up cannot be connected yet: try again later.
            if self.subscriber.has_samples().is_err() {
                return Ok(false);
            }
            if !self.ready.swap(true, Ordering::AcqRel) {
                self.signal(self.cfg.max_subscribers + self.index)?;
            }
        }
        Ok(self.ready.load(Ordering::Acquire))
    }

    /// Acknowledge the end of the stream to the publisher.
    pub fn acknowledge_end(&self) -> Result<(), ShmError> {
        self.signal(self.index)
    }

    /// The next message, decoded without copying, or `None` when the queue is empty.
    pub fn receive(&self) -> Result<Option<Received>, ShmError> {
        self.attach()?;
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| err(&self.cfg.service, e))?
        else {
            return Ok(None);
        };
        let seq = *sample.user_header();
        let payload = sample.payload();
        let (ptr, len) = (payload.as_ptr(), payload.len());
        let ptr =
            NonNull::new(ptr as *mut u8).ok_or_else(|| err(&self.cfg.service, "null payload"))?;
        // SAFETY: the memory stays valid while the owner (the sample) lives; the Buffer keeps it.
        let buffer =
            unsafe { Buffer::from_custom_allocation(ptr, len, Arc::new(SampleOwner(sample))) };
        let batches = decode_stream(buffer).map_err(|e| err(&self.cfg.service, e))?;
        Ok(Some(Received {
            batches,
            seq,
            sample_range: ptr.as_ptr() as usize..ptr.as_ptr() as usize + len,
        }))
    }

    /// The next message, sleeping on the edge's wake-up event for at most `timeout`.
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<Received>, ShmError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.receive()? {
                return Ok(Some(r));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            // Sleep until the publisher's notification. Notifications queue up in the listener,
            // so one sent between the check above and this wait is not lost (it only makes a
            // later wait return at once, and the loop looks again).
            spurious_ok(self.listener.timed_wait(|_| {}, left))
                .map_err(|e| err(&self.cfg.service, e))?;
        }
    }
}

/// A listener wait cut short by a signal is a spurious wake-up, and the caller looks again:
/// a node stopped and continued (SIGSTOP/SIGCONT: a job scheduler suspending it, Ctrl-Z and
/// `fg`) must go on. Terminating signals keep their default action (the SDK installs no
/// handler), so this never hides a stop request.
fn spurious_ok(
    r: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
) -> Result<(), iceoryx2::port::listener::ListenerWaitError> {
    match r {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(e),
    }
}

/// Remove what dead iceoryx2 nodes left behind (a killed process cannot clean up after itself);
/// returns how many dead nodes were cleaned.
pub fn remove_stale_resources() -> usize {
    quiet_logs();
    let mut cleaned = 0;
    let _ = Node::<Svc>::list(config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}
