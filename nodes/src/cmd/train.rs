//! `stablehand train`: fit the quality network on GT errors of augmented observations, then the
//! denoiser conditioned on the frozen network's q̂ (the paper's order), from a directory of clips.

use crate::checkpoint;
use crate::clips::{read_dir, world_clip};
use crate::cmd::model::presets;
use crate::progress::bar;
use anyhow::{Result, bail};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::OpenSkeleton;
use stablehand_nets::examples::{
    WorldClip, denoiser_inputs, predicted_errors, quality_batch, quality_tensor,
};
use stablehand_nets::train::{
    AdamW, DenoiserBatch, Normalization, OptimConfig, TrainState, denoiser_loss, quality_loss,
};
use stablehand_nets::{Denoiser, QualityNet};
use stablehand_quality::{Sigma, predicted_quality};
use stablehand_rng::Rng;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Directory of clip files (`stablehand synth` output, or any source in the clip format).
    #[arg(long)]
    pub clips: PathBuf,
    /// Output directory: `qn/` and `dit/` checkpoints.
    #[arg(long)]
    pub out: PathBuf,
    /// Network sizes: small or paper.
    #[arg(long, default_value = "small")]
    pub preset: String,
    #[arg(long, default_value_t = 2000)]
    pub qn_steps: usize,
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
}

fn optim(a: &Args, steps: usize) -> OptimConfig {
    OptimConfig {
        lr: a.lr,
        warmup_steps: a.warmup.min(steps / 2),
        ..OptimConfig::paper(steps)
    }
}

/// `n` random training windows of `window` frames (whole clips when 0), each augmented by 𝒜.
fn pick(
    rng: &mut Rng,
    clips: &[WorldClip],
    n: usize,
    window: usize,
    sigma: &Sigma,
) -> Vec<WorldClip> {
    (0..n)
        .map(|_| {
            let c = &clips[(rng.uniform() * clips.len() as f64) as usize % clips.len()];
            let w = if window == 0 || window >= c.frames() {
                c.clone()
            } else {
                let start = (rng.uniform() * (c.frames() - window + 1) as f64) as usize;
                c.window(start, window)
            };
            w.augmented(rng, sigma, &OpenSkeleton)
        })
        .collect()
}

pub fn run(a: Args) -> Result<ExitCode> {
    let (dcfg, qcfg) = presets(&a.preset)?;
    let loaded = read_dir(&a.clips)?;
    let mut failures = loaded.failures;
    let mut clips = Vec::new();
    for c in &loaded.clips {
        match world_clip(c) {
            Ok(w) => clips.push(w),
            Err(e) => {
                eprintln!("skipping clip: {e}");
                failures.push(e);
            }
        }
    }
    let frames = clips.first().map(WorldClip::frames).unwrap_or(0);
    clips.retain(|c| c.frames() == frames);
    if clips.is_empty() {
        bail!("{}: no usable clips", a.clips.display());
    }
    let dev = Device::Cpu;
    let model = OpenSkeleton;
    let errors: Vec<_> = clips.iter().flat_map(|c| c.errors(&model)).collect();
    let sigma_train = Sigma::calibrate(&errors)?;
    eprintln!(
        "training on {} clips × {frames} frames; GT σ: wrist {:.2} mm, fingers {:.2} mm",
        clips.len(),
        sigma_train.wrist_mm,
        sigma_train.fingers_mm
    );

    // Stage 1: the quality network on GT errors of augmented observations.
    let vq = VarMap::new();
    let qn = QualityNet::new(&qcfg, VarBuilder::from_varmap(&vq, DType::F32, &dev))?;
    let mut opt = AdamW::new(&vq, optim(&a, a.qn_steps))?;
    let pb = bar(a.qn_steps, "QN");
    let start = Instant::now();
    for step in 0..a.qn_steps {
        let mut rng = Rng::derive(a.seed, step as u64);
        let batch = pick(&mut rng, &clips, a.batch, a.window, &sigma_train);
        let loss = quality_loss(
            &qn,
            &quality_batch(&batch.iter().collect::<Vec<_>>(), &model, &dev)?,
        )?;
        let stats = opt.step(&vq, &loss.backward()?)?;
        pb.set_message(format!(
            "loss {:.4} lr {:.2e} {:.1} it/s",
            loss.to_scalar::<f32>()?,
            stats.lr,
            (step + 1) as f64 / start.elapsed().as_secs_f64()
        ));
        pb.inc(1);
    }
    pb.finish_and_clear();

    // σ̂ from the frozen network's predictions on the (un-augmented) training clips (eq. deploy_sigma).
    let mut pred = Vec::new();
    for chunk in clips.chunks(a.batch.max(1)) {
        pred.extend(predicted_errors(
            &qn,
            &chunk.iter().collect::<Vec<_>>(),
            &dev,
        )?);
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
    let sigma_hat = Sigma::calibrate(&masked)?;
    eprintln!(
        "QN done in {:.0} s; deployment σ̂: wrist {:.2} mm, fingers {:.2} mm",
        start.elapsed().as_secs_f64(),
        sigma_hat.wrist_mm,
        sigma_hat.fingers_mm
    );
    let qn_state = TrainState {
        step: opt.step,
        seed: a.seed,
        config: serde_json::to_value(&qcfg)?,
        optim: opt.cfg.clone(),
        normalization: None,
        sigma: Some(sigma_hat),
    };
    checkpoint::save(&a.out.join("qn"), &vq, &opt, &qn_state)?;

    // Stage 2: the denoiser, conditioned on the frozen network's q̂.
    let rows: Vec<[f64; 108]> = clips
        .iter()
        .flat_map(|c| {
            c.gt.iter()
                .map(|p| stablehand_geometry::state::join_hands(&p[0], &p[1]))
        })
        .collect();
    let norm = Normalization::fit(&rows);
    let vd = VarMap::new();
    let dit = Denoiser::new(&dcfg, VarBuilder::from_varmap(&vd, DType::F32, &dev))?;
    let mut opt = AdamW::new(&vd, optim(&a, a.dit_steps))?;
    let pb = bar(a.dit_steps, "DiT");
    let start = Instant::now();
    for step in 0..a.dit_steps {
        let mut rng = Rng::derive(a.seed ^ 0xD17, step as u64);
        let batch = pick(&mut rng, &clips, a.batch, a.window, &sigma_train);
        let refs: Vec<&WorldClip> = batch.iter().collect();
        let q: Vec<Vec<[f64; 4]>> = predicted_errors(&qn, &refs, &dev)?
            .iter()
            .zip(&batch)
            .map(|(e, c)| {
                e.iter()
                    .zip(&c.detected)
                    .map(|(e, d)| predicted_quality(e, d, &sigma_hat))
                    .collect()
            })
            .collect();
        let (x1, cond) = denoiser_inputs(&refs, &norm, &dev)?;
        let db = DenoiserBatch {
            x1,
            quality: quality_tensor(&q, &dev)?,
            cond,
        };
        let loss = denoiser_loss(&dit, &db, &mut rng)?;
        let stats = opt.step(&vd, &loss.total.backward()?)?;
        pb.set_message(format!(
            "loss {:.4} (fm {:.4}) lr {:.2e} {:.2} it/s",
            loss.total.to_scalar::<f32>()?,
            loss.fm.to_scalar::<f32>()?,
            stats.lr,
            (step + 1) as f64 / start.elapsed().as_secs_f64()
        ));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let dit_state = TrainState {
        step: opt.step,
        seed: a.seed,
        config: serde_json::json!({"denoiser": dcfg, "window": a.window}),
        optim: opt.cfg.clone(),
        normalization: Some(norm),
        sigma: Some(sigma_hat),
    };
    checkpoint::save(&a.out.join("dit"), &vd, &opt, &dit_state)?;
    eprintln!(
        "DiT done in {:.0} s; checkpoints in {}",
        start.elapsed().as_secs_f64(),
        a.out.display()
    );
    if !failures.is_empty() {
        eprintln!("{} clip(s) were skipped:", failures.len());
        failures.iter().for_each(|f| eprintln!("  {f}"));
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}
