//! The crate's integration tests, one module per concern, linked into one test binary (one
//! link of the dependency tree instead of one per file: see `core/nets/README.md`, CI time).

mod aria_mps;
mod arrow_interop;
mod augmentation;
mod embedded_default;
mod mano_files;
mod metrics_reference;
mod parquet_dataset;
mod raw_datasets;
mod real_mocap;
mod release_caches;
