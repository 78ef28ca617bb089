//! `stablehand synth`: write a synthetic corpus as clip `.npz` files and print its statistics.

use crate::progress::bar;
use anyhow::{Context, Result, bail};
use stablehand_data::ClipFile;
use stablehand_synth::{Clip, CorpusStats, Difficulty, SynthConfig, generate_clip};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "This is a synthetic test corpus for tests, the demo and CPU training. \
Results on it are not results on HOT3D or ARCTIC.\n\nFiles: DIR/<clip_id>.npz (format in data/README.md) \
and DIR/corpus.json (config + statistics)."
)]
pub struct Args {
    /// Number of clips.
    #[arg(long, default_value_t = 16)]
    pub clips: usize,
    /// Corpus seed; the same seed gives byte-identical clips.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per clip.
    #[arg(long, default_value_t = 150)]
    pub frames: usize,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Difficulty preset: easy, medium, hard, real (a family of real-like estimators: per-run
    /// depth re-locks, finger under-articulation, loose confidence, knobs randomised per clip,
    /// seated and standing wearers),
    /// or family (real, with a second kind of estimator on half the clips: wrist errors per
    /// detection run, a confidence that follows its own error).
    #[arg(long, default_value = "medium", value_parser = parse_difficulty)]
    pub difficulty: Difficulty,
    /// Each finger hinge's own slow wander, radians per term, over the preset's (0: the fingers
    /// move only with the scripted grips). 0.1 brings the median finger-joint speed to that of
    /// real takes (`realdev stats`). Only the fingers change: the rest of every clip is the same.
    #[arg(long, value_parser = parse_wander)]
    pub finger_wander: Option<f64>,
    /// Each digit's own slow closure and opening, in units of a full grip per term, over the
    /// preset's (0: the digits close only together). Its joints flex together, as a real
    /// digit's do, so articulation spreads over more synergies (`realdev stats`). Only the
    /// fingers change.
    #[arg(long, value_parser = parse_wander)]
    pub digit_wander: Option<f64>,
    /// Print the statistics as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// A `--difficulty` preset by name.
pub fn parse_difficulty(name: &str) -> Result<Difficulty, String> {
    Difficulty::preset(name).ok_or_else(|| {
        format!("unknown preset '{name}' (expected easy, medium, hard, real or family)")
    })
}

/// A `--finger-wander` or `--digit-wander` amplitude: finite, 0–0.5.
pub fn parse_wander(v: &str) -> Result<f64, String> {
    match v.parse::<f64>() {
        Ok(x) if (0.0..=0.5).contains(&x) => Ok(x),
        _ => Err(format!("expected a number from 0 to 0.5, got '{v}'")),
    }
}

/// `difficulty` with its finger and digit wander set where one is given.
pub fn with_wander(difficulty: Difficulty, finger: Option<f64>, digit: Option<f64>) -> Difficulty {
    Difficulty {
        finger_wander: finger.unwrap_or(difficulty.finger_wander),
        digit_wander: digit.unwrap_or(difficulty.digit_wander),
        ..difficulty
    }
}

pub fn config(a: &Args) -> Result<SynthConfig> {
    let difficulty = with_wander(a.difficulty, a.finger_wander, a.digit_wander);
    if a.frames < 3 {
        bail!(
            "--frames: need at least 3 frames per clip, got {}",
            a.frames
        );
    }
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        bail!("--fps: must be positive, got {}", a.fps);
    }
    Ok(SynthConfig {
        seed: a.seed,
        frames: a.frames,
        fps: a.fps,
        difficulty,
    })
}

/// Generate clips 0..n, writing each atomically to `out`.
pub fn write_corpus(cfg: &SynthConfig, n: usize, out: &Path) -> Result<Vec<Clip>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let pb = bar(n, "synth");
    let mut clips = Vec::with_capacity(n);
    for i in 0..n {
        let clip = generate_clip(cfg, i);
        let path = out.join(format!("{}.npz", clip.id));
        ClipFile::from_synth(&clip).write(&path)?;
        pb.set_message(clip.id.clone());
        pb.inc(1);
        clips.push(clip);
    }
    pb.finish_and_clear();
    Ok(clips)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let cfg = config(&a)?;
    let clips = write_corpus(&cfg, a.clips, &a.out)?;
    let stats = CorpusStats::compute(&clips);
    let doc = serde_json::json!({
        "note": "synthetic test corpus (stablehand synth); not a benchmark",
        "config": cfg,
        "stats": stats,
    });
    stablehand_data::write_atomic(
        &a.out.join("corpus.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&stats)?);
    } else {
        print_table(&stats, &a.out);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(s: &CorpusStats, out: &Path) {
    let pct = |v: f64| format!("{:5.1} %", 100.0 * v);
    println!(
        "synthetic corpus: {} clips, {} frames -> {}",
        s.clips,
        s.frames,
        out.display()
    );
    println!("{:<28} {:>9} {:>9}", "", "left", "right");
    for (name, v) in [
        ("missing (no detection)", s.missing_fraction),
        ("in view", s.in_view_fraction),
        ("occluded (fingers degraded)", s.occluded_fraction),
        ("finger lock-in", s.locked_fraction),
    ] {
        println!("{name:<28} {:>9} {:>9}", pct(v[0]), pct(v[1]));
    }
    println!(
        "{:<28} {:>9}",
        "handedness flipped",
        pct(s.flipped_fraction)
    );
    println!("observation error (mm)        p50       p80       p95");
    for (name, e) in [
        ("wrist e_W", s.wrist_error_mm),
        ("fingers e_F", s.finger_error_mm),
    ] {
        println!("  {name:<26} {:>7.1} {:>9.1} {:>9.1}", e[0], e[1], e[2]);
    }
    match s.sigma {
        Some(sig) => println!(
            "calibrated sigma (mm): wrist {:.2}, fingers {:.2}",
            sig.wrist_mm, sig.fingers_mm
        ),
        None => println!("calibrated sigma: undefined (no detections)"),
    }
}
