//! `stablehand realdev`: the real-motion development set (issue: real motion). Real two-hand mocap
//! (ManipNet BVH, CC BY-NC) is fitted with the open skeleton, carried by a real Aria head
//! trajectory and observed through an estimator-noise model of its own
//! (`tests/realdev/build.py`, whose doc states the model), in the release cache layout that
//! `graph/realdev.yaml` evaluates. Inputs are read from the shared material at run time; outputs
//! go where `--out` says and must never be committed, shipped or trained on.

use anyhow::{Context, Result, bail};
use stablehand_data::ClipFile;
use stablehand_data::bvh::{Frame, read_take};
use stablehand_geometry::state::split_hands;
use stablehand_synth::motion_stats::MotionStats;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// The dev-set builder, run with `python3 -c` (numpy + scipy).
const BUILD: &str = include_str!("../../../tests/realdev/build.py");

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Fit every take of a BVH mocap directory and write one ground-truth clip file per take.
    Fit {
        /// One take per subdirectory: `leftHand.bvh[.gz]` + `rightHand.bvh[.gz]`.
        #[arg(long)]
        bvh: PathBuf,
        /// Directory for one clip file per take.
        #[arg(long)]
        out: PathBuf,
        /// Metres per BVH unit (ManipNet: decimetres).
        #[arg(long, default_value_t = 0.1)]
        bvh_scale: f64,
        /// The BVH world is right-handed (ManipNet's Unity world is left-handed: z is negated).
        #[arg(long)]
        right_handed: bool,
        /// Frame rate to resample the takes to.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
    },
    /// Build the development set: `fit`, then the head, cameras and observations, in the
    /// release cache layout under OUT (clips_gt/, wilor/, camera/).
    Build {
        /// The shared real-motion material (`manipnet/`, `aria_trajectory/`).
        #[arg(long, default_value = "../shared/realdata")]
        realdata: PathBuf,
        /// Where to write the set (never commit it: it derives from CC BY-NC material).
        #[arg(long, default_value = "out/realdev")]
        out: PathBuf,
        /// Seed of the observation model: its noise, occlusions, swaps and camera drift (the takes
        /// and head windows stay the same). Sets of other seeds measure how much a result owes
        /// to the draws (README, Results on real motion).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames per clip.
        #[arg(long, default_value_t = 150)]
        frames: usize,
        /// Stop after this many clips (0: every clip of every take).
        #[arg(long, default_value_t = 0)]
        max_clips: usize,
        /// A Python with numpy and scipy.
        #[arg(long, default_value = "python3")]
        python: String,
        /// Switch error sources off to measure what each costs (`drift`: an exact camera,
        /// `depth`: no error along the viewing ray, `occlusion`: misses only outside the image,
        /// `orientation`: no global-orientation error, `fingers`: no finger error);
        /// the random draws are unchanged, so the rest of the set stays the same.
        #[arg(long, value_enum, value_delimiter = ',')]
        without: Vec<ErrorSource>,
        /// The observation model: `a`, the development set's; `b`, a second, frozen estimator
        /// that no training run uses (another world convention — y-up, a random heading,
        /// metres of offset: evaluate with `--set GRAVITY=0,-1,0` — other error laws, a flat
        /// confidence; `tests/realdev/build.py` states both).
        #[arg(long, default_value = "a", value_parser = ["a", "b"])]
        model: String,
    },
    /// Leave-one-take-out: train both networks on six takes, score the seventh on the
    /// development seeds beside the no-learning pipeline (resumable; `loo-summary` tables the
    /// folds). Weights trained here stay under `--out`: never commit or ship them.
    Loo(super::loo::Args),
    /// The table of every leave-one-take-out fold scored so far.
    LooSummary {
        #[arg(long, default_value = "out/loo")]
        out: PathBuf,
    },
    /// Compare the ground-truth motion of clip-file directories (e.g. `out/realdev/mocap`, the
    /// fitted real takes, beside a corpus from `stablehand synth`): wrist and finger speeds,
    /// finger bends, grasp synergies and joint coupling, one column per directory.
    Stats {
        /// Directories of clip files (`.npz`).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
    },
}

/// An error source of the dev-set builder's observation model (`realdev build --without`).
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ErrorSource {
    Drift,
    Depth,
    Occlusion,
    Orientation,
    Fingers,
}

impl ErrorSource {
    fn name(self) -> &'static str {
        match self {
            Self::Drift => "drift",
            Self::Depth => "depth",
            Self::Occlusion => "occlusion",
            Self::Orientation => "orientation",
            Self::Fingers => "fingers",
        }
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.what {
        What::Fit {
            bvh,
            out,
            bvh_scale,
            right_handed,
            fps,
        } => {
            let frame = Frame {
                scale: bvh_scale,
                flip_z: !right_handed,
            };
            fit(&bvh, &out, frame, fps)?;
        }
        What::Build {
            realdata,
            out,
            seed,
            frames,
            max_clips,
            python,
            without,
            model,
        } => {
            let mocap = out.join("mocap");
            fit_manipnet(&realdata, &mocap)?;
            let without: Vec<&str> = without.iter().map(|w| w.name()).collect();
            build_set(
                &python,
                &realdata,
                &mocap,
                &out,
                seed,
                frames,
                max_clips,
                &without.join(","),
                &model,
            )?;
        }
        What::Loo(a) => return super::loo::fold(&a),
        What::LooSummary { out } => return super::loo::summary(&out),
        What::Stats { dirs } => {
            let stats = dirs
                .iter()
                .map(|d| motion_stats(d))
                .collect::<Result<Vec<_>>>()?;
            print!("{}", stats_table(&dirs, &stats));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The ManipNet takes under `realdata/manipnet` fitted into `mocap` (one GT clip file per take).
pub fn fit_manipnet(realdata: &Path, mocap: &Path) -> Result<()> {
    let frame = Frame {
        scale: 0.1,
        flip_z: true,
    };
    fit(&realdata.join("manipnet"), mocap, frame, 30.0)
}

/// One set of the dev-set builder (`tests/realdev/build.py`) from the fitted takes in `mocap`
/// into `out`: `seed` draws the observation noise, `without` (comma-separated) switches error
/// sources off, `model` picks the observation model (`a`, `b`).
#[allow(clippy::too_many_arguments)]
pub fn build_set(
    python: &str,
    realdata: &Path,
    mocap: &Path,
    out: &Path,
    seed: u64,
    frames: usize,
    max_clips: usize,
    without: &str,
    model: &str,
) -> Result<()> {
    let aria = realdata.join("aria_trajectory/closed_loop_trajectory.csv.gz");
    if !aria.is_file() {
        bail!("{}: no Aria trajectory", aria.display());
    }
    let status = Command::new(python)
        .args(["-c", BUILD])
        .arg(mocap)
        .arg(&aria)
        .arg(out)
        .args(["--seed", &seed.to_string(), "--frames", &frames.to_string()])
        .args(["--max-clips", &max_clips.to_string()])
        .arg(format!("--without={without}"))
        .arg(format!("--model={model}"))
        .status()
        .with_context(|| format!("running {python} (numpy and scipy are needed)"))?;
    if !status.success() {
        bail!("the dev-set builder failed ({status})");
    }
    Ok(())
}

/// The ground-truth motion statistics of every clip file in `dir` (each at its own frame rate,
/// which must agree).
fn motion_stats(dir: &Path) -> Result<MotionStats> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "npz"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{}: no clip files (.npz)", dir.display());
    }
    let mut tracks = Vec::new();
    let mut fps = None;
    for f in &files {
        let c = ClipFile::read(f).with_context(|| format!("reading {}", f.display()))?;
        if let Some(first) = fps.filter(|&r| r != c.fps) {
            bail!(
                "{}: {} fps where the others have {first}",
                f.display(),
                c.fps
            );
        }
        fps = Some(c.fps);
        let states = c.gt_state.iter().map(|x| {
            let (l, r) = split_hands(x);
            [l, r]
        });
        tracks.push((states.collect(), c.gt_valid.clone()));
    }
    Ok(MotionStats::compute(&tracks, fps.unwrap_or(30.0)))
}

fn stats_table(dirs: &[PathBuf], stats: &[MotionStats]) -> String {
    let mut s = format!(
        "| statistic | {} |\n|---|{}\n",
        dirs.iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(" | "),
        "---:|".repeat(dirs.len())
    );
    type Row = (&'static str, fn(&MotionStats) -> String);
    let rows: [Row; 7] = [
        ("hand-frames", |m| m.frames.to_string()),
        ("wrist speed p50 / p95 (m/s)", |m| {
            format!("{:.2} / {:.2}", m.wrist_speed_m_s[0], m.wrist_speed_m_s[1])
        }),
        ("finger joint speed p50 / p95 (rad/s)", |m| {
            format!(
                "{:.2} / {:.2}",
                m.finger_speed_rad_s[0], m.finger_speed_rad_s[1]
            )
        }),
        ("finger joint bend p50 / p95 (rad)", |m| {
            format!("{:.2} / {:.2}", m.finger_bend_rad[0], m.finger_bend_rad[1])
        }),
        ("articulation variance in PC1", |m| {
            format!("{:.2}", m.synergy_pc1)
        }),
        ("articulation variance in PC1–2", |m| {
            format!("{:.2}", m.synergy_pc2)
        }),
        ("PIP–DIP bend correlation", |m| {
            format!("{:.2}", m.distal_coupling)
        }),
    ];
    for (name, f) in &rows {
        let cells: Vec<String> = stats.iter().map(f).collect();
        s += &format!("| {name} | {} |\n", cells.join(" | "));
    }
    s
}

/// Every take under `dir` → `<out>/<take>.npz` (GT only), with the fit residual printed.
fn fit(dir: &Path, out: &Path, frame: Frame, fps: f64) -> Result<()> {
    let mut takes: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    takes.sort();
    if takes.is_empty() {
        bail!("{}: no take directories", dir.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for take in takes {
        let (clip, fits) = read_take(&take, frame, fps)?;
        for (side, f) in ["left", "right"].iter().zip(&fits) {
            let mut r = f.residual_m.clone();
            r.sort_by(f64::total_cmp);
            eprintln!(
                "{} {side}: {} frames, scale {:.3}, fit residual median {:.1} mm, max {:.1} mm",
                clip.clip_id,
                r.len(),
                f.scale,
                r[r.len() / 2] * 1e3,
                r[r.len() - 1] * 1e3
            );
        }
        clip.write(&out.join(format!("{}.npz", clip.clip_id)))?;
    }
    Ok(())
}
