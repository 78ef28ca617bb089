/// A benchmark's table line: on stdout, or on stderr when `--json` owns stdout (so the JSON can be
/// piped as it is).
macro_rules! table {
    ($json:expr, $($arg:tt)*) => {
        if $json {
            eprintln!($($arg)*)
        } else {
            println!($($arg)*)
        }
    };
}

pub mod aria;
pub mod bench;
pub mod bench_fleet;
pub mod bench_model;
pub mod bench_store;
pub mod bench_transport;
pub mod dataset;
pub mod demo;
pub mod graph;
pub mod loo;
pub mod metrics;
pub mod model;
pub mod realdev;
pub mod release;
pub mod run;
pub mod schema;
pub mod synth;
pub mod train;
