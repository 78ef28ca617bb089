//! What a node's links wait for and how they fail: shared by the node SDK (`node`) and the
//! replica sets (`replica`), which the SDK builds on.

use crate::remote::ZenohError;
use crate::shm::ShmError;
use stablehand_schemas::SchemaError;
use std::time::Duration;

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
    /// A replica's dealer went away before the end of its stream (its host stopped): the
    /// replica ends with this error, so that its launcher starts it again to rejoin the dealer
    /// that the producer's host starts when it comes back.
    #[error(
        "input '{input}' from {from}: its dealer went away before the end of the stream; \
         waiting for it to come back (this host's launcher starts the replica again)"
    )]
    DealerGone { input: String, from: String },
}
