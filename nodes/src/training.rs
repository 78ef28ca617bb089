//! Training both networks, as `stablehand train` and the streaming `train` node run it: the
//! quality network on GT errors of augmented observations, then the denoiser conditioned on the
//! frozen network's q̂ (the paper's order); one [`Stage`] loop for both, with checkpoints,
//! `--stop-after` and bit-identical `--resume`. Network presets by name.

use crate::checkpoint;
use crate::progress::bar;
use anyhow::{Result, bail};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use stablehand_geometry::state::STATE_DIM;
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_geometry::{OpenSkeleton, Vec3};
use stablehand_nets::batch::{denoiser_inputs, predicted_errors, quality_batch, quality_tensor};
use stablehand_nets::clip::WorldClip;
use stablehand_nets::flow::PathStart;
use stablehand_nets::normalization::Normalization;
use stablehand_nets::quality_net::QnInputs;
use stablehand_nets::seeded::seeded_var_builder;
use stablehand_nets::train::{
    AdamW, DenoiserBatch, DenoiserCheckpoint, OptimConfig, TrainState, denoiser_loss, quality_loss,
};
use stablehand_nets::{Denoiser, DenoiserConfig, QualityNet, QualityNetConfig};
use stablehand_quality::{Sigma, predicted_quality};
use stablehand_rng::Rng;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Everything about a training run but where its clips come from (shared with the streaming
/// `train` node).
#[derive(clap::Args, Clone)]
pub struct Opts {
    /// Output directory: `qn/` and `dit/` checkpoints.
    #[arg(long)]
    pub out: PathBuf,
    /// Network sizes.
    #[arg(long, value_enum, default_value_t = Preset::Small)]
    pub preset: Preset,
    /// What the quality network reads.
    #[arg(long, value_enum, default_value_t = Inputs::Paper)]
    pub qn_inputs: Inputs,
    /// Share of the quality network's training windows cut from clips perturbed by the
    /// paper's augmentation 𝒜 (supplement E: 1, every window); the rest show the source's own
    /// estimator errors. 𝒜's depth scaling and noise make errors no estimator of the family
    /// makes, which a network reading the evidence learns to spot instead of the estimator's.
    #[arg(long, default_value_t = 1.0, value_parser = share)]
    pub qn_augment: f64,
    #[arg(long, default_value_t = 2000)]
    pub qn_steps: usize,
    /// Where the denoiser's training paths start.
    #[arg(long, value_enum, default_value_t = Start::Clean)]
    pub dit_start: Start,
    /// Share of the denoiser's training windows cut from clips perturbed by 𝒜 (the paper: 1).
    /// A denoiser started from the observation (`--dit-start observation`) learns to undo the
    /// errors it is shown, 𝒜's among them, which no estimator of the family makes.
    #[arg(long, default_value_t = 1.0, value_parser = share)]
    pub dit_augment: f64,
    #[arg(long, default_value_t = 20000)]
    pub dit_steps: usize,
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Training window in frames (random crops of each clip); 0 = whole clips. Inference runs
    /// overlapping windows of the same length and blends them.
    #[arg(long, default_value_t = 0)]
    pub window: usize,
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Peak learning rate (paper 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Linear warm-up steps before the cosine decay (paper 1000).
    #[arg(long, default_value_t = 1000)]
    pub warmup: usize,
    /// Continue from the checkpoints in `--out` (bit-identical to an uninterrupted run).
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many optimiser steps in this invocation (both stages together), writing a
    /// checkpoint; continue later with `--resume`. For time-limited jobs.
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Write a checkpoint every this many steps of each stage.
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: usize,
}

/// A share in [0, 1] (`--qn-augment`).
pub fn share(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` is not a share between 0 and 1")),
    }
}

/// The step to start a stage from: a resumed checkpoint's, or 0. A checkpoint of another
/// configuration than `config` (other network sizes, window or base) is an error.
fn resume<C>(
    a: &Opts,
    dir: &std::path::Path,
    vm: &VarMap,
    opt: &mut AdamW,
    config: &C,
) -> Result<usize>
where
    C: serde::de::DeserializeOwned + PartialEq + std::fmt::Debug,
{
    if a.resume && dir.join("train_state.json").exists() {
        let found: TrainState<C> = checkpoint::read_state(dir)?;
        if found.config != *config {
            bail!(
                "{}: the checkpoint was trained with {:?}, this run asks for {config:?}; resume \
                 with the flags it was started with, or train into a new --out",
                dir.display(),
                found.config
            );
        }
        let state: TrainState<C> = checkpoint::load(dir, vm, opt)?;
        eprintln!("resuming {} at step {}", dir.display(), state.step);
        return Ok(state.step);
    }
    Ok(0)
}

fn optim(a: &Opts, steps: usize) -> OptimConfig {
    OptimConfig {
        lr: a.lr,
        warmup_steps: a.warmup.min(steps / 2),
        ..OptimConfig::paper(steps)
    }
}

/// Network sizes (`--preset`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The paper's sizes (supplement A).
    Paper,
    /// The embedded default's: CPU-trainable.
    Small,
}

impl Preset {
    /// The denoiser's and the quality network's configurations.
    pub fn configs(self) -> (DenoiserConfig, QualityNetConfig) {
        match self {
            Self::Paper => (DenoiserConfig::paper(), QualityNetConfig::paper()),
            Self::Small => (DenoiserConfig::small(), QualityNetConfig::small()),
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(match self {
            Self::Paper => "paper",
            Self::Small => "small",
        })
    }
}

/// What the quality network reads (`--qn-inputs`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Inputs {
    /// The paper's: world-frame ȳ and the camera feature g.
    Paper,
    /// Camera-frame observations and per-hand cues the same in any world, the estimator's
    /// confidence among them (`stablehand_nets::evidence`).
    Evidence,
}

impl From<Inputs> for QnInputs {
    fn from(i: Inputs) -> Self {
        match i {
            Inputs::Paper => Self::Paper,
            Inputs::Evidence => Self::Evidence,
        }
    }
}

/// Where the denoiser's training paths start (`--dit-start`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// The paper's (eq. forward): the clean motion wherever the quality trusts the channel.
    Clean,
    /// The sampler's own start on detected frames, the observation wherever the quality trusts
    /// it (eq. qs_init): the network learns to carry the estimator's output to the clean
    /// motion, where the paper's path never shows it an observation error.
    Observation,
    /// The sampler's start on the finger channels, the paper's on the wrists.
    Fingers,
}

impl From<Start> for PathStart {
    fn from(s: Start) -> Self {
        match s {
            Start::Clean => Self::Clean,
            Start::Observation => Self::Observation,
            Start::Fingers => Self::Fingers,
        }
    }
}

/// One training stage: optimiser steps `first..steps`, checkpointed into `dir`.
struct Stage<'a> {
    name: &'static str,
    dir: &'a std::path::Path,
    steps: usize,
    first: usize,
}

impl Stage<'_> {
    /// Run the stage's steps, each on the loss `loss(step)` returns (with its line for the
    /// progress bar), checkpointing every `--checkpoint-every` steps (the caller writes the
    /// stage's final checkpoint, with what it computes after the last step). `budget` is
    /// what `--stop-after` leaves for both stages; when it runs out, write a checkpoint and
    /// return `None`; else the stage's seconds.
    fn run<C: serde::Serialize>(
        &self,
        a: &Opts,
        vm: &VarMap,
        opt: &mut AdamW,
        budget: &mut usize,
        state: &dyn Fn(&AdamW) -> TrainState<C>,
        mut loss: impl FnMut(usize) -> Result<(Tensor, String)>,
    ) -> Result<Option<f64>> {
        let pb = bar(self.steps, self.name);
        pb.set_position(self.first as u64);
        let start = Instant::now();
        for step in self.first..self.steps {
            if *budget == 0 {
                checkpoint::save(self.dir, vm, opt, &state(opt))?;
                eprintln!(
                    "stopped at {} step {step} (--stop-after); continue with --resume",
                    self.name
                );
                return Ok(None);
            }
            *budget -= 1;
            let (l, shown) = loss(step)?;
            let stats = opt.step(vm, &l.backward()?)?;
            pb.set_message(format!(
                "{shown} lr {:.2e} {:.2} it/s",
                stats.lr,
                (step + 1 - self.first) as f64 / start.elapsed().as_secs_f64()
            ));
            pb.inc(1);
            if (step + 1) % a.checkpoint_every.max(1) == 0 {
                checkpoint::save(self.dir, vm, opt, &state(opt))?;
                // The bar is hidden off a terminal (a graph's node log): a line per checkpoint.
                if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                    let rate = (step + 1 - self.first) as f64 / start.elapsed().as_secs_f64();
                    eprintln!(
                        "{}: step {}/{}, {shown}, {rate:.2} steps/s, about {:.0} min to go; \
                         checkpoint in {}",
                        self.name,
                        step + 1,
                        self.steps,
                        (self.steps - step - 1) as f64 / rate.max(1e-9) / 60.0,
                        self.dir.display()
                    );
                }
            }
        }
        pb.finish_and_clear();
        Ok(Some(start.elapsed().as_secs_f64()))
    }
}

/// The shares of training windows shown without the estimator's confidence, with a flat one
/// (the same wherever a hand is seen: it says nothing), and with one drawn from the training
/// family's confidence law (`WorldClip::rescored`); the rest keep the source's own.
const NO_CONFIDENCE: f64 = 0.2;
const FLAT: f64 = 0.15;
const RESCORED: f64 = 0.5;

/// How a stage's training windows are drawn.
#[derive(Clone, Copy)]
struct Draws {
    /// The share of windows cut from clips perturbed by 𝒜 (1: all, the paper's).
    augment: f64,
    /// Whether each window's confidence is drawn from the estimator family (for a quality
    /// network that reads it); otherwise nothing is drawn for it, so training a network that
    /// does not read one is what it was before.
    confidences: bool,
}

/// `n` random training windows of `window` frames (shorter clips padded and masked), each cut
/// from a clip (augmented by 𝒜 as `draws` says), with that clip's translation base over the
/// window.
fn pick(
    rng: &mut Rng,
    clips: &[WorldClip],
    (n, window): (usize, usize),
    sigma: &Sigma,
    base: &BaseConfig,
    draws: Draws,
) -> Vec<(WorldClip, Vec<[Vec3; 2]>)> {
    (0..n)
        .map(|_| {
            let c = &clips[(rng.uniform() * clips.len() as f64) as usize % clips.len()];
            // At 1 no draw is spent on the choice, so the paper's stream is what it was.
            let mut c = if draws.augment >= 1.0 || rng.uniform() < draws.augment {
                c.augmented(rng, sigma, &OpenSkeleton)
            } else {
                c.clone()
            };
            // Estimators of every kind: some give no confidence, some one that follows their
            // error at a random strength (after 𝒜, which changed the error), the rest the
            // source's own.
            if draws.confidences {
                let u = rng.uniform();
                if u < NO_CONFIDENCE {
                    c.features.confidence = None;
                } else if u < NO_CONFIDENCE + FLAT {
                    c = c.flat_confidence(rng.range(0.3, 1.0) as f32);
                } else if u < NO_CONFIDENCE + FLAT + RESCORED {
                    c = c.rescored(rng, sigma, &OpenSkeleton);
                }
            }
            let mut b = c.translation_base(base);
            if window >= c.frames() {
                b.resize(window, b.last().copied().unwrap_or_default());
                (c.padded(window), b)
            } else {
                let start = (rng.uniform() * (c.frames() - window + 1) as f64) as usize;
                (c.window(start, window), b[start..start + window].to_vec())
            }
        })
        .collect()
}

/// Fit both networks on `clips` (from `source`); `failures` are the clips already skipped.
pub fn fit(
    a: &Opts,
    mut clips: Vec<WorldClip>,
    source: &str,
    failures: Vec<String>,
) -> Result<ExitCode> {
    let (dcfg, mut qcfg) = a.preset.configs();
    qcfg.inputs = a.qn_inputs.into();
    let reads_confidence = qcfg.inputs == QnInputs::Evidence;
    clips.retain(|c| c.frames() > 0);
    if clips.is_empty() {
        bail!("{source}: no usable clips");
    }
    // Whole clips (`--window 0`) train at the longest clip's length, the others padded.
    let window = match a.window {
        0 => clips.iter().map(WorldClip::frames).max().unwrap_or(0),
        w => w,
    };
    let dev = Device::Cpu;
    let model = OpenSkeleton;
    let errors: Vec<_> = clips.iter().flat_map(|c| c.errors(&model)).collect();
    let sigma_train = Sigma::calibrate(&errors)?;
    eprintln!(
        "training on {} clips, windows of {window} frames; GT σ: wrist {:.2} mm, fingers {:.2} mm",
        clips.len(),
        sigma_train.wrist_mm,
        sigma_train.fingers_mm
    );

    let base = BaseConfig::default();

    // Stage 1: the quality network on GT errors of augmented observations.
    let vq = VarMap::new();
    let qn = QualityNet::new(&qcfg, seeded_var_builder(&vq, a.seed, &dev))?;
    let mut opt = AdamW::new(&vq, optim(a, a.qn_steps))?;
    let qdir = a.out.join("qn");
    let first = resume(a, &qdir, &vq, &mut opt, &qcfg)?;
    let qn_state = |opt: &AdamW, sigma| TrainState {
        step: opt.step,
        seed: a.seed,
        config: qcfg.clone(),
        optim: opt.cfg.clone(),
        normalization: None,
        sigma,
    };
    let mut budget = a.stop_after.unwrap_or(usize::MAX);
    let stage = Stage {
        name: "QN",
        dir: &qdir,
        steps: a.qn_steps,
        first,
    };
    let qn_loss = |step: usize| -> Result<(Tensor, String)> {
        let mut rng = Rng::derive(a.seed, step as u64);
        let batch = pick(
            &mut rng,
            &clips,
            (a.batch, window),
            &sigma_train,
            &base,
            Draws {
                augment: a.qn_augment,
                confidences: reads_confidence,
            },
        );
        let refs: Vec<&WorldClip> = batch.iter().map(|(c, _)| c).collect();
        let loss = quality_loss(&qn, &quality_batch(qcfg.inputs, &refs, &model, &dev)?)?;
        let shown = format!("loss {:.4}", loss.to_scalar::<f32>()?);
        Ok((loss, shown))
    };
    let state = |opt: &AdamW| qn_state(opt, None);
    let Some(secs) = stage.run(a, &vq, &mut opt, &mut budget, &state, qn_loss)? else {
        return Ok(ExitCode::SUCCESS);
    };

    // σ̂ from the frozen network's predictions on the (un-augmented) training clips (eq. deploy_sigma).
    let mut pred = Vec::new();
    for c in &clips {
        // One clip at a time: clips may differ in length.
        pred.extend(predicted_errors(&qn, &[c], &dev)?);
    }
    let masked: Vec<[Option<f64>; 4]> = pred
        .iter()
        .zip(&clips)
        .flat_map(|(p, c)| {
            p.iter()
                .zip(&c.detected)
                .map(|(e, d)| std::array::from_fn(|k| d[k / 2].then_some(e[k])))
        })
        .collect();
    // An undertrained network can predict ê ≈ 0 everywhere, leaving σ̂ undefined: say so and fall
    // back to the corpus's GT σ rather than failing after the QN stage.
    let sigma_hat = Sigma::calibrate(&masked).unwrap_or_else(|e| {
        eprintln!("warning: {e}; using the training corpus's GT σ for q̂");
        sigma_train
    });
    eprintln!(
        "QN done in {secs:.0} s; deployment σ̂: wrist {:.2} mm, fingers {:.2} mm",
        sigma_hat.wrist_mm, sigma_hat.fingers_mm
    );
    checkpoint::save(&qdir, &vq, &opt, &qn_state(&opt, Some(sigma_hat)))?;

    // Stage 2: the denoiser, conditioned on the frozen network's q̂.
    // Wrists relative to each clip's translation base.
    let rows: Vec<[f64; STATE_DIM]> = clips
        .iter()
        .flat_map(|c| c.residual(&base).0.gt)
        .map(|p| stablehand_geometry::state::join_hands(&p[0], &p[1]))
        .collect();
    let norm = Normalization::fit(&rows);
    let vd = VarMap::new();
    let dit = Denoiser::new(&dcfg, seeded_var_builder(&vd, a.seed ^ 0xD17, &dev))?;
    let mut opt = AdamW::new(&vd, optim(a, a.dit_steps))?;
    let ddir = a.out.join("dit");
    let trained = DenoiserCheckpoint {
        denoiser: dcfg.clone(),
        window,
        translation_base: Some(base),
        path_start: a.dit_start.into(),
        augment: a.dit_augment,
    };
    let first = resume(a, &ddir, &vd, &mut opt, &trained)?;
    let dit_state = |opt: &AdamW| TrainState {
        step: opt.step,
        seed: a.seed,
        config: trained.clone(),
        optim: opt.cfg.clone(),
        normalization: Some(norm.clone()),
        sigma: Some(sigma_hat),
    };
    let stage = Stage {
        name: "DiT",
        dir: &ddir,
        steps: a.dit_steps,
        first,
    };
    let dit_loss = |step: usize| -> Result<(Tensor, String)> {
        let mut rng = Rng::derive(a.seed ^ 0xD17, step as u64);
        let batch = pick(
            &mut rng,
            &clips,
            (a.batch, window),
            &sigma_train,
            &base,
            Draws {
                augment: trained.augment,
                confidences: false,
            },
        );
        let refs: Vec<&WorldClip> = batch.iter().map(|(c, _)| c).collect();
        let q: Vec<Vec<[f64; 4]>> = predicted_errors(&qn, &refs, &dev)?
            .iter()
            .zip(&refs)
            .map(|(e, c)| {
                e.iter()
                    .zip(&c.detected)
                    .map(|(e, d)| predicted_quality(e, d, &sigma_hat))
                    .collect()
            })
            .collect();
        // The quality network saw the observations; the denoiser sees them relative to the base.
        let residual: Vec<WorldClip> = batch.iter().map(|(c, b)| c.minus_base(b)).collect();
        let (x1, cond) = denoiser_inputs(&residual.iter().collect::<Vec<_>>(), &norm, &dcfg, &dev)?;
        let db = DenoiserBatch {
            x1,
            quality: quality_tensor(&q, &dev)?,
            cond,
        };
        let loss = denoiser_loss(&dit, &db, trained.path_start, &mut rng)?;
        let shown = format!(
            "loss {:.4} (fm {:.4})",
            loss.total.to_scalar::<f32>()?,
            loss.fm.to_scalar::<f32>()?
        );
        Ok((loss.total, shown))
    };
    let Some(secs) = stage.run(a, &vd, &mut opt, &mut budget, &dit_state, dit_loss)? else {
        return Ok(ExitCode::SUCCESS);
    };
    checkpoint::save(&ddir, &vd, &opt, &dit_state(&opt))?;
    eprintln!(
        "DiT done in {secs:.0} s; checkpoints in {}",
        a.out.display()
    );
    if !failures.is_empty() {
        eprintln!("{} clip(s) were skipped:", failures.len());
        failures.iter().for_each(|f| eprintln!("  {f}"));
        // Trained, but not on everything: the launcher's "finished with skipped inputs".
        return Ok(ExitCode::from(stablehand_graph::launch::EXIT_PARTIAL));
    }
    Ok(ExitCode::SUCCESS)
}
