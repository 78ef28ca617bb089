//! `stablehand aria camera-track MPS_DIR`: the RGB camera's track of a Project Aria recording
//! (its MPS `closed_loop_trajectory.csv` and `online_calibration.jsonl`) at the frames of a
//! video of it, matched by device time, as the plain per-frame camera file the video graph reads
//! beside a video (`<video stem>.camera.json`, data/README.md).

use anyhow::{Context, Result};
use stablehand_data::aria::CameraTrack;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Write the RGB camera's pose at each video frame (and its intrinsics) as a camera file.
    CameraTrack(CameraTrackArgs),
}

#[derive(clap::Args)]
pub struct CameraTrackArgs {
    /// The recording's MPS folder (`slam/closed_loop_trajectory.csv`,
    /// `slam/online_calibration.jsonl`).
    pub mps: PathBuf,
    /// The video frames' device times: a text file with one `tracking_timestamp_us` per line
    /// (a CSV with that column, or `timestamp_ns`, is read by its header).
    #[arg(long, group = "times")]
    pub timestamps: Option<PathBuf>,
    /// The first frame's device time (µs), with `--fps` and `--count`: frames evenly spaced.
    #[arg(long, group = "times", requires_all = ["fps", "count"])]
    pub start_us: Option<i64>,
    /// Frames per second of the video (with `--start-us`).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Number of frames (with `--start-us`).
    #[arg(long)]
    pub count: Option<usize>,
    /// The camera file to write, e.g. `clip.camera.json` beside `clip.mp4`.
    #[arg(long)]
    pub out: PathBuf,
}

/// Device times (µs) from a timestamps file: one number per line, or the `tracking_timestamp_us`
/// (or `timestamp_ns`) column of a CSV with a header.
fn read_times(path: &Path) -> Result<Vec<i64>> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty()).peekable();
    let first = lines.peek().copied().unwrap_or_default();
    let (col, scale) = if first.trim().parse::<f64>().is_ok() {
        (0, 1.0)
    } else {
        let header: Vec<&str> = first.split(',').map(str::trim).collect();
        lines.next();
        match (
            header.iter().position(|h| *h == "tracking_timestamp_us"),
            header.iter().position(|h| *h == "timestamp_ns"),
        ) {
            (Some(c), _) => (c, 1.0),
            (None, Some(c)) => (c, 1e-3),
            _ => anyhow::bail!(
                "{}: no 'tracking_timestamp_us' or 'timestamp_ns' column (header: {first})",
                path.display()
            ),
        }
    };
    let times = lines
        .enumerate()
        .map(|(i, l)| {
            let cell = l.split(',').nth(col).unwrap_or_default().trim();
            cell.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .map(|v| (v * scale).round() as i64)
                .with_context(|| {
                    format!("{}: row {}: '{cell}' is not a time", path.display(), i + 1)
                })
        })
        .collect::<Result<Vec<i64>>>()?;
    anyhow::ensure!(!times.is_empty(), "{}: no timestamps", path.display());
    Ok(times)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let What::CameraTrack(a) = a.what;
    let times = match (&a.timestamps, a.start_us, a.fps, a.count) {
        (Some(p), ..) => read_times(p)?,
        (None, Some(t0), Some(fps), Some(n)) if fps > 0.0 && fps.is_finite() => (0..n)
            .map(|k| t0 + (k as f64 * 1e6 / fps).round() as i64)
            .collect(),
        _ => {
            anyhow::bail!("give --timestamps FILE, or --start-us with a positive --fps and --count")
        }
    };
    let track = CameraTrack::of_folder(&a.mps)?;
    let camera = times
        .iter()
        .map(|&t| track.feature_at(t))
        .collect::<Result<Vec<_>, _>>()?;
    let k = track.calibration_at(times[0]).pinhole();
    let doc = serde_json::json!({
        "camera": camera,
        "timestamps_us": times,
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
        "source": format!("Project Aria MPS {}: camera-rgb, a pinhole of the fisheye's field of view", a.mps.display()),
    });
    stablehand_data::write_atomic(&a.out, serde_json::to_string(&doc)?.as_bytes())?;
    eprintln!(
        "aria: {} camera pose(s) from {} → {} (world z-up: the video graph's world node takes GRAVITY=0,0,-1)",
        camera.len(),
        a.mps.display(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
