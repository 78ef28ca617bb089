//! The streaming runtime. So far: the graph file — one YAML file that defines a pipeline's
//! nodes, their outputs and inputs, where each runs, and how each edge is carried — with a
//! loader that validates everything and points at the offending line and node.

pub mod launch;
pub mod shm;
pub mod spec;

pub use spec::{Edge, Graph, GraphError, Transport, load};
