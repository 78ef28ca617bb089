//! Local edges over iceoryx2 shared memory: one `[u8]` publish–subscribe service per output,
//! 64-byte payload alignment, a static slice of `max_bytes`; each message is one Arrow IPC
//! stream (the wire format of `stablehand-schemas`). The receiver decodes **zero-copy**: the
//! `RecordBatch` buffers point into the shared-memory sample, which stays borrowed until the
//! last array referencing it is dropped.

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use stablehand_schemas::ipc::{decode_stream, encode_stream};
use std::ptr::NonNull;
use std::sync::Arc;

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

/// Every queue depth, size and policy of a service, spelled out where it is created.
#[derive(Clone, Debug)]
pub struct EdgeConfig {
    pub service: String,
    pub max_bytes: usize,
    pub max_subscribers: usize,
    /// Per-subscriber queue depth.
    pub queue: usize,
    pub history: usize,
    /// How many received messages a subscriber may hold at once (live RecordBatches).
    pub max_borrowed: usize,
}

/// iceoryx2 warns on stderr when no config file exists; keep its own logs to errors unless
/// `IOX2_LOG_LEVEL` says otherwise.
fn quiet_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

type Factory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>;

/// An iceoryx2 node and the edge's service, opened or created with every limit of `cfg`.
fn open(cfg: &EdgeConfig) -> Result<(Node<Svc>, Factory), ShmError> {
    quiet_logs();
    let node = NodeBuilder::new()
        .create::<Svc>()
        .map_err(|e| err(&cfg.service, e))?;
    let name: ServiceName = cfg
        .service
        .as_str()
        .try_into()
        .map_err(|e| err(&cfg.service, e))?;
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .payload_alignment(Alignment::new(64).expect("64 is a power of two"))
        .max_publishers(1)
        .max_subscribers(cfg.max_subscribers)
        .subscriber_max_buffer_size(cfg.queue)
        .subscriber_max_borrowed_samples(cfg.max_borrowed)
        .history_size(cfg.history)
        .open_or_create()
        .map_err(|e| err(&cfg.service, e))?;
    Ok((node, service))
}

pub struct ShmPublisher {
    cfg: EdgeConfig,
    publisher: Publisher<Svc, [u8], ()>,
    _node: Node<Svc>,
}

impl ShmPublisher {
    pub fn new(cfg: EdgeConfig) -> Result<Self, ShmError> {
        let (node, service) = open(&cfg)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(cfg.max_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        Ok(Self {
            cfg,
            publisher,
            _node: node,
        })
    }

    /// Send batches as one IPC stream. A message over `max_bytes` is an error naming the edge.
    /// (The stream is encoded into a buffer and copied once into the loan.)
    pub fn send(&self, batches: &[RecordBatch]) -> Result<(), ShmError> {
        let bytes = encode_stream(batches).map_err(|e| err(&self.cfg.service, e))?;
        if bytes.len() > self.cfg.max_bytes {
            return Err(err(
                &self.cfg.service,
                format!(
                    "message of {} bytes exceeds max_bytes {}",
                    bytes.len(),
                    self.cfg.max_bytes
                ),
            ));
        }
        let sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| err(&self.cfg.service, e))?;
        sample
            .write_from_slice(&bytes)
            .send()
            .map_err(|e| err(&self.cfg.service, e))?;
        Ok(())
    }
}

/// Keeps a received sample alive for as long as any Arrow buffer points into it.
struct SampleOwner(#[allow(dead_code)] Sample<Svc, [u8], ()>);
// SAFETY: the owner is only kept alive and dropped, never read through a shared reference.
unsafe impl Sync for SampleOwner {}
impl std::panic::RefUnwindSafe for SampleOwner {}

pub struct ShmSubscriber {
    cfg: EdgeConfig,
    subscriber: Subscriber<Svc, [u8], ()>,
    _node: Node<Svc>,
}

/// A received message: its batches alias the shared-memory sample.
pub struct Received {
    pub batches: Vec<RecordBatch>,
    /// Address range of the sample, for zero-copy checks.
    pub sample_range: std::ops::Range<usize>,
}

impl ShmSubscriber {
    pub fn new(cfg: EdgeConfig) -> Result<Self, ShmError> {
        let (node, service) = open(&cfg)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| err(&cfg.service, e))?;
        Ok(Self {
            cfg,
            subscriber,
            _node: node,
        })
    }

    /// The next message, decoded without copying, or `None` when the queue is empty.
    pub fn receive(&self) -> Result<Option<Received>, ShmError> {
        let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| err(&self.cfg.service, e))?
        else {
            return Ok(None);
        };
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
            sample_range: ptr.as_ptr() as usize..ptr.as_ptr() as usize + len,
        }))
    }
}
