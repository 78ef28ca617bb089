//! The crate's integration tests, one module per concern, linked into one test binary (one
//! link of the dependency tree instead of one per file: see `core/nets/README.md`, CI time).

mod bounded;
mod cli;
mod faults;
mod fleet;
mod objects;
mod pipeline;
mod release;
mod schedulers;
mod video;
