pub mod bench;
pub mod demo;
pub mod metrics;
pub mod synth;
