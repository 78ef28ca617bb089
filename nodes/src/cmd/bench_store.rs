//! `stablehand bench store URL`: what writing the motion dataset to an object store costs per
//! clip against the local file system, in the same run — the same clip files written by the
//! Parquet writer's own `write_clip`, alternating between a local temporary directory and a
//! fresh prefix under URL (deleted afterwards), each write timed, medians and spread reported.

use anyhow::Result;
use stablehand_data::parquet_out::{Written, clip_file_name, write_clip};
use stablehand_data::store::Store;
use stablehand_schemas::rows::HandFrame;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The object-store prefix to write under (`s3://bucket/prefix`; credentials from the
    /// environment); the bench writes into a fresh `bench-<pid>` prefix there and deletes it.
    pub url: String,
    /// Clip files per store.
    #[arg(long, default_value_t = 32)]
    pub clips: usize,
    /// Frames per clip (two hands each: HOT3D-Clips have 150).
    #[arg(long, default_value_t = 150)]
    pub frames: u32,
    #[arg(long)]
    pub json: bool,
}

/// A clip's dataset rows: both hands of every frame, values that vary (so compression is not
/// flattered).
fn rows(clip: &str, frames: u32) -> Vec<HandFrame> {
    let v = |f: u32, k: usize| ((f as f32) * 0.013 + k as f32 * 0.71).sin();
    (0..frames)
        .flat_map(|f| {
            ["left", "right"].map(|hand| HandFrame {
                clip_id: clip.to_string(),
                frame: f,
                hand: hand.to_string(),
                method: "stablehand".into(),
                run_id: "bench".into(),
                detected: f % 7 != 0,
                wrist_m: std::array::from_fn(|k| v(f, k)),
                rot6d: std::array::from_fn(|k| v(f, 3 + k)),
                theta: std::array::from_fn(|k| v(f, 9 + k)),
                joints_m: std::array::from_fn(|k| v(f, 54 + k)),
                quality_wrist: v(f, 200).abs(),
                quality_fingers: v(f, 201).abs(),
            })
        })
        .collect()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(a: Args) -> Result<ExitCode> {
    anyhow::ensure!(
        stablehand_data::store::is_url(&a.url),
        "bench store: {} is not an object-store URL (s3://, gs://, az://)",
        a.url
    );
    anyhow::ensure!(
        a.clips > 0 && a.frames > 0,
        "--clips and --frames must be positive"
    );
    let tag = format!("bench-{}", std::process::id());
    let local_dir = std::env::temp_dir().join(format!("stablehand-{tag}"));
    let local = Store::Local(local_dir.clone());
    let remote = Store::open(&a.url)?;
    remote.check()?;
    let remote = remote.child(&tag);
    let (mut t_local, mut t_remote) = (Vec::new(), Vec::new());
    for i in 0..a.clips {
        let clip = format!("clip-{i:06}");
        let r = rows(&clip, a.frames);
        // Alternating, so that a change in the machine's load falls on both.
        for (store, times) in [(&local, &mut t_local), (&remote, &mut t_remote)] {
            let t0 = Instant::now();
            let w = write_clip(store, &clip, &r)?;
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            anyhow::ensure!(matches!(w, Written::New(_)), "{clip}: already there");
        }
    }
    let bytes = local.list(None)?.first().map_or(0, |e| e.size);
    for i in 0..a.clips {
        remote.delete(&clip_file_name(&format!("clip-{i:06}")))?;
    }
    let _ = std::fs::remove_dir_all(&local_dir);
    let spread = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        (s[s.len() / 10], s[(s.len() * 9) / 10])
    };
    let (ml, mr) = (median(&mut t_local.clone()), median(&mut t_remote.clone()));
    let (sl, sr) = (spread(&t_local), spread(&t_remote));
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "clips": a.clips, "frames": a.frames, "clip_bytes": bytes,
                "local_ms": {"median": ml, "p10": sl.0, "p90": sl.1},
                "store_ms": {"median": mr, "p10": sr.0, "p90": sr.1},
                "overhead_ms": mr - ml, "ratio": mr / ml,
            })
        );
    } else {
        println!(
            "{} clip files of {} frames × 2 hands ({} KiB each), written alternately:",
            a.clips,
            a.frames,
            bytes / 1024
        );
        println!(
            "  local file system  median {ml:7.2} ms  (p10 {:.2}, p90 {:.2})",
            sl.0, sl.1
        );
        println!(
            "  {:<17}  median {mr:7.2} ms  (p10 {:.2}, p90 {:.2})",
            a.url, sr.0, sr.1
        );
        println!(
            "  overhead per clip: {:.2} ms ({:.2}× the local write)",
            mr - ml,
            mr / ml
        );
    }
    Ok(ExitCode::SUCCESS)
}
