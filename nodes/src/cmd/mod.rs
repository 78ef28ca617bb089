pub mod bench;
pub mod bench_model;
pub mod demo;
pub mod metrics;
pub mod model;
pub mod synth;
pub mod train;
pub mod weights;
