//! `stablehand realdev loo`: leave-one-take-out over the seven real takes of `../shared/realdata`
//! (issue: the learned prior on real motion). Fold K trains both networks on the six other takes
//! (`graph/train-release.yaml`) and scores take K on the development set's own noise seeds
//! (`graph/realdev.yaml`), beside the no-learning pipeline and the sampler trusting every
//! observation. Between the two, the pair's wrist bandwidth σ_W is calibrated on a fresh noise
//! draw of the six training takes (`graph/calibrate-release.yaml`), as a lab calibrates on
//! held-out clips of its own; the held-out take never enters it. `--all` trains on all seven
//! takes and scores nothing. Each step keeps its output and is skipped when it is there, and
//! training resumes from its checkpoints, so a stopped fold goes on where it stopped;
//! `realdev loo-summary` tables every fold done so far. Weights trained here derive from CC BY-NC material: they stay under
//! `--out` (never commit, embed or ship them).
//!
//! What the folds share: the one real head trajectory (about 11 s, so every clip's head window
//! overlaps others'), and the observation model — training sets are built by the development
//! set's own builder (`tests/realdev/build.py`) with other noise seeds (1000 + j), so a fold
//! measures transfer to unseen motion, not to an unseen estimator.

use super::realdev::{build_set, fit_manipnet};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub const TRAIN_GRAPH: &str = include_str!("../../../graph/train-release.yaml");
pub const DEV_GRAPH: &str = include_str!("../../../graph/realdev.yaml");
pub const CALIBRATE_GRAPH: &str = include_str!("../../../graph/calibrate-release.yaml");

/// The methods a fold compares, in the table's order.
const METHODS: [&str; 3] = [
    crate::eval::GAIN.0,
    crate::node::NO_LEARNING,
    crate::node::TRUST_ALL,
];

#[derive(clap::Args)]
pub struct Args {
    /// The held-out take, 0–6 in name order (cube_med2, cyl_med3, mug1, mug3, teapot2, teapot3,
    /// wineglass3).
    #[arg(long, required_unless_present = "all")]
    pub fold: Option<usize>,
    /// Train on all seven takes instead (no take held out, nothing scored), into
    /// `OUT/all-takes/weights`: weights for other real sets, for evaluation only.
    #[arg(long, conflicts_with = "fold")]
    pub all: bool,
    /// The shared real-motion material (`manipnet/`, `aria_trajectory/`).
    #[arg(long, default_value = "../shared/realdata")]
    pub realdata: PathBuf,
    /// Where every fold keeps its sets, weights and scores (never commit it).
    #[arg(long, default_value = "out/loo")]
    pub out: PathBuf,
    /// Noise seeds of the training sets (each: the six takes observed once more).
    #[arg(long, default_value_t = 4)]
    pub train_seeds: u64,
    /// Development noise seeds the held-out take is scored on (0..N, as `realdev build --seed`).
    #[arg(long, default_value_t = 6)]
    pub dev_seeds: u64,
    /// Denoiser training steps (about 0.7 s each on 2 cores, small preset, batch 8).
    #[arg(long, default_value_t = 2500)]
    pub dit_steps: usize,
    /// Quality-network training steps.
    #[arg(long, default_value_t = 400)]
    pub qn_steps: usize,
    /// What the quality network reads (as `train --qn-inputs`).
    #[arg(long, value_enum, default_value_t = crate::training::Inputs::Paper)]
    pub qn_inputs: crate::training::Inputs,
    /// Share of the quality network's windows perturbed by the paper's 𝒜 (as `train
    /// --qn-augment`).
    #[arg(long, default_value_t = 1.0, value_parser = crate::training::share)]
    pub qn_augment: f64,
    /// Where the denoiser's training paths start (as `train --dit-start`). The sampler's own
    /// start on the fingers and the paper's on the wrists by default: over the seven folds it beat
    /// the paper's start on the mean of PA (−2.7 %) and was level on W and WA (docs/results.md,
    /// "The sampler's own start in training").
    #[arg(long, value_enum, default_value_t = crate::training::Start::Fingers)]
    pub dit_start: crate::training::Start,
    /// Share of the denoiser's windows perturbed by 𝒜 (as `train --dit-augment`).
    #[arg(long, default_value_t = 1.0, value_parser = crate::training::share)]
    pub dit_augment: f64,
    /// Calibrate the trained pair's wrist bandwidth σ_W before scoring
    /// (`graph/calibrate-release.yaml`, on a fresh noise draw of the six training takes:
    /// never the held-out one); `false` deploys with the paper's σ̂ alone.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub calibrate: bool,
    /// A Python with numpy and scipy (the builder).
    #[arg(long, default_value = "python3")]
    pub python: String,
}

/// The takes (sorted names) and, per take, its clips' range in the development set's order
/// (the builder numbers clips across the takes in name order, `frames` per clip).
fn takes(mocap: &Path, frames: usize) -> Result<Vec<(String, std::ops::Range<usize>)>> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(mocap)
        .with_context(|| format!("reading {}", mocap.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "npz"))
        .collect();
    names.sort();
    let mut start = 0;
    names
        .iter()
        .map(|p| {
            let c = stablehand_data::ClipFile::read(p)?;
            let n = c.frames() / frames;
            let name = p
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            start += n;
            Ok((name, start - n..start))
        })
        .collect()
}

/// Link every file of `from/<d>` for d in the release layout into `to/<d>`, named `prefix` + its
/// name, keeping only the clips `keep` admits (by file stem).
fn link_release(from: &Path, to: &Path, prefix: &str, keep: &dyn Fn(&str) -> bool) -> Result<()> {
    for d in ["clips_gt", "wilor", "camera"] {
        let dir = to.join(d);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for e in std::fs::read_dir(from.join(d))
            .with_context(|| format!("reading {}", from.join(d).display()))?
        {
            let p = e?.path();
            let stem = p
                .file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            let link = dir.join(format!(
                "{prefix}{}",
                p.file_name().unwrap_or_default().to_string_lossy()
            ));
            if keep(&stem) && !link.exists() {
                std::os::unix::fs::symlink(std::fs::canonicalize(&p)?, &link)
                    .with_context(|| format!("linking {}", link.display()))?;
            }
        }
    }
    Ok(())
}

/// A fold trained before is scored as it is: refuse one whose denoiser was trained from
/// another start or 𝒜 share than this run asks for, rather than report it under these flags.
fn trained_as_asked(a: &Args, weights: &Path) -> Result<()> {
    use stablehand_nets::train::{DenoiserCheckpoint, TrainState};
    let dit = weights.join("dit");
    let found: TrainState<DenoiserCheckpoint> = crate::checkpoint::read_state(&dit)?;
    let asked = stablehand_nets::flow::PathStart::from(a.dit_start);
    let (start, augment) = (found.config.path_start, found.config.augment);
    if start != asked || augment != a.dit_augment {
        bail!(
            "{}: trained with --dit-start {} --dit-augment {augment}, this run asks for \
             --dit-start {} --dit-augment {}; pass those flags to score it, or use another --out",
            dit.display(),
            serde_json::to_value(start)?.as_str().unwrap_or("?"),
            value_name(&a.dit_start),
            a.dit_augment
        );
    }
    Ok(())
}

/// A set of the builder, unless a finished one is there (its `done` marker, written after the
/// builder returns).
fn built(a: &Args, mocap: &Path, out: &Path, seed: u64) -> Result<()> {
    let done = out.join("done");
    if !done.exists() {
        build_set(&a.python, &a.realdata, mocap, out, seed, 150, 0, "", "a")?;
        std::fs::write(&done, b"")?;
    }
    Ok(())
}

/// A value enum as its command line spells it (for a `--set`).
fn value_name(v: &impl clap::ValueEnum) -> String {
    v.to_possible_value()
        .map_or_else(String::new, |v| v.get_name().to_string())
}

/// Run a graph (text, `--set` values) with a state directory, so that a stopped run resumes.
fn run_graph(text: &str, name: &str, set: &[String], state: &Path) -> Result<()> {
    let graph = crate::graph_file::parse_graph(text, name, set, None)?;
    crate::graph_file::preflight(&graph, name, None)?;
    stablehand_graph::launch::run_with(
        &graph,
        &stablehand_graph::launch::RunOptions {
            run_id: format!("loo-{}", std::process::id()),
            host: None,
            state: Some(state.to_path_buf()),
        },
    )
    .map_err(|e| anyhow::anyhow!("{name}: {e} (the same command resumes)"))?;
    Ok(())
}

pub fn fold(a: &Args) -> Result<ExitCode> {
    let started = std::time::Instant::now();
    let mocap = a.out.join("mocap");
    fit_manipnet(&a.realdata, &mocap)?;
    let all = takes(&mocap, 150)?;
    // The held-out take: its index, name and development clips (`None` with `--all`).
    let held_out = match a.fold {
        Some(k) => {
            let (take, range) = all.get(k).cloned().ok_or_else(|| {
                anyhow::anyhow!(
                    "--fold {k}: there are {} takes (0–{})",
                    all.len(),
                    all.len().saturating_sub(1)
                )
            })?;
            Some((k, take, range))
        }
        None => None,
    };
    let (base, take) = match &held_out {
        Some((k, take, range)) => {
            let base = a.out.join(format!("fold-{k}-{take}"));
            eprintln!(
                "loo: fold {k} holds out {take} (development clips {range:?}) → {}",
                base.display()
            );
            (base, take.as_str())
        }
        None => {
            let base = a.out.join("all-takes");
            eprintln!(
                "loo: training on all {} takes → {}",
                all.len(),
                base.display()
            );
            (base, "")
        }
    };
    // The training takes (all but the held-out one), observed with training seeds 1000 + j.
    let train_mocap = base.join("mocap");
    std::fs::create_dir_all(&train_mocap)?;
    for (name, _) in all.iter().filter(|(n, _)| *n != take) {
        let link = train_mocap.join(format!("{name}.npz"));
        if !link.exists() {
            std::os::unix::fs::symlink(
                std::fs::canonicalize(mocap.join(format!("{name}.npz")))?,
                &link,
            )?;
        }
    }
    let train = base.join("train/all");
    for j in 0..a.train_seeds {
        let set = base.join(format!("train/s{j}"));
        built(a, &train_mocap, &set, 1000 + j)?;
        link_release(&set, &train, &format!("s{j}-"), &|_| true)?;
    }
    let weights = base.join("weights");
    if base.join("trained").exists() {
        trained_as_asked(a, &weights)?;
    }
    if !weights.join("dit/model.safetensors").exists() || !base.join("trained").exists() {
        eprintln!(
            "loo: training on {} (QN {} steps, DiT {} steps)",
            train.display(),
            a.qn_steps,
            a.dit_steps
        );
        let set = [
            format!("DATA={}", train.display()),
            format!("OUT={}", weights.display()),
            format!("QN_STEPS={}", a.qn_steps),
            format!("DIT_STEPS={}", a.dit_steps),
            format!("QN_INPUTS={}", value_name(&a.qn_inputs)),
            format!("QN_AUGMENT={}", a.qn_augment),
            format!("DIT_START={}", value_name(&a.dit_start)),
            format!("DIT_AUGMENT={}", a.dit_augment),
        ];
        run_graph(
            TRAIN_GRAPH,
            "graph/train-release.yaml",
            &set,
            &base.join("train-state"),
        )?;
        std::fs::write(base.join("trained"), b"")?;
    }
    if a.calibrate && !weights.join("calibration.json").exists() {
        // The next noise seed after the training sets': the same six takes, other draws.
        let calib = base.join("calib");
        built(a, &train_mocap, &calib, 1000 + a.train_seeds)?;
        eprintln!("loo: calibrating σ_W on {}", calib.display());
        let set = [
            format!("DEV={}", calib.display()),
            format!("WEIGHTS={}", weights.display()),
        ];
        run_graph(
            CALIBRATE_GRAPH,
            "graph/calibrate-release.yaml",
            &set,
            &base.join("calib-state"),
        )?;
        // Scores of the uncalibrated pair (a fold run before this step) are kept beside.
        let (eval, kept) = (base.join("eval"), base.join("eval-uncalibrated"));
        if eval.exists() && !kept.exists() {
            std::fs::rename(&eval, &kept)?;
        }
    }
    let Some((_, _, range)) = &held_out else {
        eprintln!(
            "loo: weights in {} ({:.0} s; trained on CC BY-NC material: for evaluation only, never \
             commit or ship them)",
            weights.display(),
            started.elapsed().as_secs_f64()
        );
        return Ok(ExitCode::SUCCESS);
    };
    // The held-out take on every development seed, through the development graph.
    for s in 0..a.dev_seeds {
        let dev = a.out.join(format!("dev/s{s}"));
        built(a, &mocap, &dev, s)?;
        let test = base.join(format!("test/s{s}"));
        let ids: Vec<String> = range.clone().map(|i| format!("clip-{i:06}")).collect();
        link_release(&dev, &test, "", &|stem| ids.iter().any(|i| i == stem))?;
        let eval = base.join(format!("eval/s{s}"));
        if !eval.join("metrics.json").exists() {
            let set = [
                format!("DEV={}", test.display()),
                format!("OUT={}", eval.display()),
                format!("WEIGHTS={}", weights.display()),
            ];
            run_graph(
                DEV_GRAPH,
                "graph/realdev.yaml",
                &set,
                &base.join(format!("eval-state-s{s}")),
            )?;
        }
    }
    println!("{}", table(&[base])?);
    eprintln!(
        "loo: fold {take} done in {:.0} s",
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// release-protocol PA, W, WA (mm) of `method` in one `metrics.json`.
fn scores(metrics: &Path, method: &str) -> Result<[f64; 3]> {
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(metrics)
            .with_context(|| format!("reading {}", metrics.display()))?,
    )?;
    let row = &m["protocols"]["release"]["methods"][method];
    let get = |k: &str| {
        row[k]
            .as_f64()
            .with_context(|| format!("{}: no release {k} for {method}", metrics.display()))
    };
    Ok([get("pa_mpjpe_mm")?, get("w_mpjpe_mm")?, get("wa_mpjpe_mm")?])
}

/// The folds' table: per fold the mean over its development seeds of each method's PA, W, WA,
/// and the method's W gain over the no-learning pipeline; then the mean over the folds.
fn table(folds: &[PathBuf]) -> Result<String> {
    let mut s = String::from(
        "| fold | seeds | stablehand PA / W / WA (mm) | no-learning PA / W / WA | trust-all PA / W / WA | W vs no-learning | W vs trust-all |\n|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut sums = [[0.0; 3]; 3];
    let mut n = 0;
    for f in folds {
        let mut evals: Vec<PathBuf> = std::fs::read_dir(f.join("eval"))
            .map(|d| {
                d.filter_map(|e| e.ok().map(|e| e.path().join("metrics.json")))
                    .filter(|p| p.exists())
                    .collect()
            })
            .unwrap_or_default();
        evals.sort();
        if evals.is_empty() {
            continue;
        }
        let mut mean = [[0.0; 3]; 3];
        for e in &evals {
            for (k, m) in METHODS.iter().enumerate() {
                let v = scores(e, m)?;
                (0..3).for_each(|i| mean[k][i] += v[i] / evals.len() as f64);
            }
        }
        let cell = |v: &[f64; 3]| format!("{:.2} / {:.1} / {:.1}", v[0], v[1], v[2]);
        let gain = |b: f64| format!("{:+.1} %", 100.0 * (mean[0][1] - b) / b);
        let name = f.file_name().unwrap_or_default().to_string_lossy();
        s += &format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            evals.len(),
            cell(&mean[0]),
            cell(&mean[1]),
            cell(&mean[2]),
            gain(mean[1][1]),
            gain(mean[2][1])
        );
        (0..3).for_each(|k| (0..3).for_each(|i| sums[k][i] += mean[k][i]));
        n += 1;
    }
    if n > 1 {
        let m: Vec<[f64; 3]> = sums.iter().map(|v| v.map(|x| x / n as f64)).collect();
        s += &format!(
            "| mean of {n} folds | | {:.2} / {:.1} / {:.1} | {:.2} / {:.1} / {:.1} | {:.2} / {:.1} / {:.1} | {:+.1} % | {:+.1} % |\n",
            m[0][0],
            m[0][1],
            m[0][2],
            m[1][0],
            m[1][1],
            m[1][2],
            m[2][0],
            m[2][1],
            m[2][2],
            100.0 * (m[0][1] - m[1][1]) / m[1][1],
            100.0 * (m[0][1] - m[2][1]) / m[2][1],
        );
    }
    Ok(s)
}

/// `realdev loo-summary`: every fold under `out` scored so far.
pub fn summary(out: &Path) -> Result<ExitCode> {
    let mut folds: Vec<PathBuf> = std::fs::read_dir(out)
        .with_context(|| format!("reading {}", out.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("fold-"))
        })
        .collect();
    folds.sort();
    if folds.is_empty() {
        bail!(
            "{}: no folds yet (stablehand realdev loo --fold K)",
            out.display()
        );
    }
    print!("{}", table(&folds)?);
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        loo: Args,
    }

    /// A fold's weights are scored only under the start and 𝒜 share they were trained with.
    #[test]
    fn a_fold_trained_from_another_start_is_refused_by_name() {
        let embedded = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/weights/small/dit");
        let mut doc: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(embedded.join("train_state.json")).unwrap(),
        )
        .unwrap();
        let weights = std::env::temp_dir().join(format!("sh-loo-start-{}", std::process::id()));
        std::fs::create_dir_all(weights.join("dit")).unwrap();
        let check = |doc: &serde_json::Value, flags: &[&str]| {
            std::fs::write(weights.join("dit/train_state.json"), doc.to_string()).unwrap();
            let cli = Cli::try_parse_from([&["loo", "--fold", "0"], flags].concat()).unwrap();
            trained_as_asked(&cli.loo, &weights).map_err(|e| format!("{e:#}"))
        };
        // The embedded denoiser: the paper's start, every window under 𝒜.
        check(&doc, &["--dit-start", "clean"]).unwrap();
        let err = check(&doc, &["--dit-start", "fingers"]).unwrap_err();
        assert!(
            err.contains("trained with --dit-start clean --dit-augment 1")
                && err.contains("asks for --dit-start fingers --dit-augment 1"),
            "{err}"
        );
        doc["config"]["path_start"] = "fingers".into();
        doc["config"]["augment"] = 0.5.into();
        check(&doc, &["--dit-start", "fingers", "--dit-augment", "0.5"]).unwrap();
        let err = check(&doc, &["--dit-start", "fingers"]).unwrap_err();
        assert!(err.contains("--dit-augment 0.5, this run"), "{err}");
        std::fs::remove_dir_all(&weights).unwrap();
    }
}
