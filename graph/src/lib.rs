//! The streaming runtime: the graph file — one YAML file that defines a pipeline's nodes, their
//! outputs and inputs, where each runs, and how each edge is carried — with a loader that
//! validates everything and points at the offending line and node; the launcher/supervisor
//! that runs it; and the node SDK over iceoryx2 (same host) and Zenoh (across hosts).

pub mod cgroup;
pub mod coordinate;
pub mod kinds;
pub mod launch;
pub mod ledger;
pub mod link;
pub mod netns;
pub mod node;
pub mod progress;
pub mod remote;
pub mod replica;
pub mod shard;
pub mod shm;
pub mod spec;
pub mod vars;
pub mod wiring;

pub use spec::{Edge, Graph, GraphError, Transport, load};
