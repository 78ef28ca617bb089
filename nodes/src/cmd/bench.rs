//! `stablehand bench`: speed measured against a baseline in the same run, reported as ratios.

use anyhow::Result;
use stablehand_geometry::Vec3;
use stablehand_metrics::{Protocol, Track, aggregate, evaluate_clip};
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Metrics for a HOT3D-sized evaluation (244 clips × 2 hands × 150 frames by default).
    Metrics {
        #[arg(long, default_value_t = 244)]
        clips: usize,
        #[arg(long, default_value_t = 150)]
        frames: usize,
        /// Repetitions; the median is reported.
        #[arg(long, default_value_t = 5)]
        reps: usize,
        /// Also print a machine-readable copy.
        #[arg(long)]
        json: bool,
    },
    /// The networks at paper size: one DiT block, the full ODE solve, the quality network, one
    /// training step of each; achieved GFLOP/s against an f32 matmul measured in the same run.
    Model(crate::cmd::bench_model::Args),
    /// Arrow frames of 4 KB … 16 MB over a local iceoryx2 edge and Zenoh TCP between two network
    /// namespaces, against memcpy of the same bytes.
    Transport(crate::cmd::bench_transport::Args),
    /// The fleet graph across network namespaces with 1, 2, 3 sampler replicas beside the same
    /// nodes on one host: clips/s, CPU per clip, bytes on the wire, the Zenoh hop's cost.
    Fleet(crate::cmd::bench_fleet::Args),
    /// Writing the dataset to an object store against the local file system: per-clip time of
    /// the Parquet writer's clip files, alternating, in the same run.
    Store(crate::cmd::bench_store::Args),
    /// The peer process of `bench transport`'s Zenoh leg (started by the benchmark).
    #[command(hide = true)]
    ZenohPeer(crate::cmd::bench_transport::PeerArgs),
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.what {
        What::Metrics {
            clips,
            frames,
            reps,
            json,
        } => bench_metrics(clips, frames, reps.max(1), json),
        What::Model(m) => crate::cmd::bench_model::run(m),
        What::Transport(t) => crate::cmd::bench_transport::run(t),
        What::Fleet(f) => crate::cmd::bench_fleet::run(f),
        What::Store(s) => crate::cmd::bench_store::run(s),
        What::ZenohPeer(p) => crate::cmd::bench_transport::peer(p),
    }
}

/// Deterministic joints: a moving hand-sized point cloud and a noisy prediction of it.
fn tracks(clips: usize, frames: usize) -> Vec<[Hand; 2]> {
    let mut s = 0x5eed_u64;
    let mut noise = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
    };
    (0..clips)
        .map(|c| {
            std::array::from_fn(|h| {
                let (mut p, mut g) = (Vec::new(), Vec::new());
                for t in 0..frames {
                    for k in 0..16 {
                        let (tf, kf) = (t as f64 * 0.03 + c as f64, k as f64);
                        let x = Vec3::new(
                            0.3 * tf.sin() + 0.01 * kf,
                            0.2 * tf.cos() + 0.02 * (kf * 1.3).sin(),
                            0.9 + 0.01 * kf.cos() + h as f64,
                        );
                        g.push(x);
                        p.push(x + Vec3::new(noise(), noise(), noise()));
                    }
                }
                let valid = (0..frames).map(|t| (t + c) % 37 != 0).collect();
                (p, g, valid)
            })
        })
        .collect()
}

type Hand = (Vec<Vec3>, Vec<Vec3>, Vec<bool>);

fn track(d: &Hand) -> Track<'_> {
    Track {
        pred: &d.0,
        gt: &d.1,
        valid: &d.2,
        joints: 16,
        transl: None,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_metrics(clips: usize, frames: usize, reps: usize, json: bool) -> Result<ExitCode> {
    let data = tracks(clips, frames);
    // Baseline: one unaligned MPJPE pass over the same joints — the memory-bound floor.
    let time = |f: &dyn Fn() -> f64| -> (f64, f64) {
        let mut out = 0.0;
        let t = median(
            (0..reps)
                .map(|_| {
                    let s = Instant::now();
                    out = f();
                    s.elapsed().as_secs_f64()
                })
                .collect(),
        );
        (t, out)
    };
    let (base, _) = time(&|| {
        data.iter()
            .flatten()
            .map(|d| {
                d.0.iter()
                    .zip(&d.1)
                    .map(|(p, g)| (p - g).norm())
                    .sum::<f64>()
            })
            .sum()
    });
    let mut rows = Vec::new();
    for p in Protocol::ALL {
        let (t, w) = time(&|| {
            let per_clip: Vec<_> = data
                .iter()
                .enumerate()
                .map(|(i, [l, r])| {
                    evaluate_clip(p, &i.to_string(), Some(&track(l)), Some(&track(r)), 30.0)
                })
                .collect();
            aggregate(p, &per_clip, &[0, 1])
                .w_mpjpe_mm
                .unwrap_or(f64::NAN)
        });
        rows.push((p.name(), t, w));
    }
    let hand_frames = (clips * 2 * frames) as f64;
    table!(
        json,
        "metrics benchmark: {clips} clips x 2 hands x {frames} frames x 16 joints, median of {reps} runs"
    );
    table!(
        json,
        "{:<22} {:>10} {:>14} {:>12}",
        "what",
        "time (ms)",
        "hand-frames/s",
        "x baseline"
    );
    table!(
        json,
        "{:<22} {:>10.2} {:>14.0} {:>12.1}",
        "baseline (plain MPJPE)",
        base * 1e3,
        hand_frames / base,
        1.0
    );
    for (name, t, _) in &rows {
        table!(
            json,
            "{:<22} {:>10.2} {:>14.0} {:>12.1}",
            format!("all metrics, {name}"),
            t * 1e3,
            hand_frames / t,
            t / base
        );
    }
    if json {
        let recs: Vec<_> = rows
            .iter()
            .map(|(n, t, _)| serde_json::json!({"protocol": n, "time_ms": t * 1e3, "baseline_ms": base * 1e3, "ratio_to_baseline": t / base}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&recs)?);
    }
    Ok(ExitCode::SUCCESS)
}
