//! `stablehand bench model`: network speed at paper size, as achieved GFLOP/s, as a ratio to a
//! plain f32 1024³ matmul measured in the same run (the faster of candle's and, with `--torch`,
//! PyTorch's: the machine's practical peak for this work), and with `--torch` beside the same
//! architecture in PyTorch (`nodes/benches/torch_model.py`) on inputs of the same shapes.
//!
//! With `--torch`, ours and PyTorch's runs alternate part by part (one DiT block, each solve
//! batch, the quality network, the release family) for `--rounds` rounds, so that both sides of
//! a ratio see the same minute of the machine; each row gives the median and the spread, and the
//! 1-minute load average before and after says whether the machine was quiet enough for the
//! ratio to mean anything (other processes on the cores move it either way: PyTorch's threads
//! suffer more from contention).

use anyhow::Result;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::state::STATE_DIM;
use stablehand_nets::denoiser::Block;
use stablehand_nets::flops;
use stablehand_nets::flow::PathStart;
use stablehand_nets::layers::{Rope, frozen};
use stablehand_nets::seeded::{rand_uniform, randn};
use stablehand_nets::train::{
    AdamW, DenoiserBatch, OptimConfig, QualityBatch, denoiser_loss, quality_loss,
};
use stablehand_nets::{
    Conditioning, Denoiser, DenoiserConfig, QualityInput, QualityNet, QualityNetConfig,
};
use stablehand_rng::Rng;
use std::process::{Command, ExitCode};
use std::time::Instant;

/// The PyTorch twin of the paper-size networks, run by `--torch`.
const TORCH_MODEL: &str = include_str!("../../benches/torch_model.py");
/// Times the official release's own modules, run by `--torch --official DIR`.
const TORCH_RELEASE: &str = include_str!("../../benches/torch_release.py");

#[derive(clap::Args, Clone)]
pub struct Args {
    /// Batch sizes for the full ODE solve.
    #[arg(long, value_delimiter = ',', default_value = "1,8")]
    pub batches: Vec<usize>,
    /// ODE steps of the solve (the paper uses 20).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Batch of the DiT training step (the paper trains at 16 on an H100; CPU memory and time
    /// make a smaller default sensible here).
    #[arg(long, default_value_t = 2)]
    pub train_batch: usize,
    /// Frames per clip.
    #[arg(long, default_value_t = 150)]
    pub frames: usize,
    /// Inference only (no training steps): for profiling the solve and the QN.
    #[arg(long)]
    pub no_train: bool,
    /// Time only these parts (default: all; the matmul peak always runs), e.g. `--only qn`
    /// under a profiler.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub only: Vec<Part>,
    #[arg(long)]
    pub json: bool,
    /// Also time the same architecture in PyTorch with this Python (one that can `import
    /// torch`), on the same shapes and threads, and print the ratio.
    #[arg(long, value_name = "PYTHON", num_args = 0..=1, default_missing_value = "python3")]
    pub torch: Option<String>,
    /// A checkout of the authors' release code (`huajian-zeng/stablehand`): with `--torch`,
    /// time its own PyTorch modules at the released size on the same shapes
    /// (`nodes/benches/torch_release.py` imports them; nothing of it is in this repository).
    #[arg(long, value_name = "DIR", requires = "torch")]
    pub official: Option<std::path::PathBuf>,
    /// With `--torch`: rounds of ours then PyTorch's, alternating (each row: the median and the
    /// spread over the rounds).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub rounds: u64,
}

/// Below this 1-minute load average before the run, the machine counts as quiet: a ratio
/// measured on a busier one is flagged as unreliable.
const QUIET_LOAD: f64 = 0.3;

/// The 1-minute load average (`/proc/loadavg`), where the system has one.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    /// One DiT block.
    Block,
    /// The full ODE solve at each `--batches`.
    Solve,
    /// The quality network.
    Qn,
    /// The release family's solve and QN.
    Release,
    /// Training steps of both networks.
    Train,
}

impl Args {
    fn wants(&self, part: Part) -> bool {
        (self.only.is_empty() || self.only.contains(&part))
            && !(part == Part::Train && self.no_train)
    }
}

struct Row {
    name: String,
    seconds: f64,
    gflop: f64,
}

/// One row's timings over the rounds.
struct Samples {
    name: String,
    gflop: f64,
    ours: Vec<f64>,
    torch: Vec<f64>,
}

fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// PyTorch / ours per round (the two ran minutes apart at most, on the same machine): a ratio
/// the machine's drift between rounds does not move; empty when a side is missing a run.
fn paired_ratios(r: &Samples) -> Vec<f64> {
    if r.ours.len() != r.torch.len() {
        return Vec::new();
    }
    r.torch.iter().zip(&r.ours).map(|(t, o)| t / o).collect()
}

/// (max − min) / median, as a percentage.
fn spread_pct(xs: &[f64]) -> f64 {
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, 0f64), |(l, h), &x| (l.min(x), h.max(x)));
    100.0 * (hi - lo) / median(xs)
}

/// Runs the PyTorch twin; its rows carry the names of ours. An import failure is reported with
/// the interpreter named, and the bench goes on without the PyTorch column.
fn torch_rows(python: &str, a: &Args) -> Result<Vec<(String, f64)>> {
    let only: Vec<&str> = [
        (Part::Block, "block"),
        (Part::Solve, "solve"),
        (Part::Qn, "qn"),
    ]
    .into_iter()
    .filter(|&(p, _)| a.wants(p))
    .map(|(_, name)| name)
    .collect();
    let cfg = serde_json::json!({
        "frames": a.frames,
        "steps": a.steps,
        "batches": a.batches,
        "threads": rayon_threads(),
        "only": only,
    });
    let mut recs = python_rows(python, TORCH_MODEL, &cfg, "the PyTorch twin")?;
    if let Some(dir) = a.official.as_ref().filter(|_| a.wants(Part::Release)) {
        let cfg = serde_json::json!({
            "official": dir,
            "frames": a.frames,
            "steps": a.steps,
            "threads": rayon_threads(),
        });
        match python_rows(python, TORCH_RELEASE, &cfg, "the official release code") {
            Ok(r) => recs.extend(r),
            Err(e) => eprintln!("  {e:#}"),
        }
    }
    Ok(recs)
}

fn python_rows(
    python: &str,
    script: &str,
    cfg: &serde_json::Value,
    what: &str,
) -> Result<Vec<(String, f64)>> {
    eprintln!("  {what} with {python}…");
    let out = Command::new(python)
        .args(["-c", script, &cfg.to_string()])
        .output()
        .map_err(|e| anyhow::anyhow!("--torch {python}: cannot start it: {e}"))?;
    if !out.status.success() {
        anyhow::bail!(
            "--torch {python}: {what} failed: {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    let recs: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout)?;
    Ok(recs
        .iter()
        .filter_map(|r| Some((r["name"].as_str()?.to_string(), r["ms"].as_f64()? / 1e3)))
        .collect())
}

/// The threads candle's CPU kernels use (rayon's global pool: `RAYON_NUM_THREADS` or the cores).
fn rayon_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Median seconds of `reps` runs after one warm-up run; `reps == 0` times a single cold run
/// (for the minutes-long solves).
fn time<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<f64> {
    if reps == 0 {
        let s = Instant::now();
        f()?;
        return Ok(s.elapsed().as_secs_f64());
    }
    f()?;
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        ts.push(s.elapsed().as_secs_f64());
    }
    ts.sort_by(f64::total_cmp);
    Ok(ts[ts.len() / 2])
}

fn conditioning(
    rng: &mut Rng,
    b: usize,
    t: usize,
    cfg: &DenoiserConfig,
    dev: &Device,
) -> Result<Conditioning> {
    Ok(Conditioning {
        camera: randn(rng, &[b, t, 9], dev)?,
        obs: randn(rng, &[b, t, STATE_DIM], dev)?,
        scene: (cfg.scene_dim > 0)
            .then(|| randn(rng, &[b, t, cfg.scene_dim], dev))
            .transpose()?,
        visual: (cfg.visual_dim > 0)
            .then(|| randn(rng, &[b, t, 2, cfg.visual_dim], dev))
            .transpose()?,
    })
}

pub fn run(a: Args) -> Result<ExitCode> {
    eprintln!(
        "bench model: paper presets on CPU, {} frames (the full solve takes minutes on 2 cores)",
        a.frames
    );
    let load_before = load_average();
    let rounds = if a.torch.is_some() { a.rounds } else { 1 };
    let mut samples: Vec<Samples> = Vec::new();
    for round in 1..=rounds {
        if rounds > 1 {
            eprintln!("round {round}/{rounds}");
        }
        for unit in units(&a) {
            for r in our_rows(&unit)? {
                match samples.iter_mut().find(|s| s.name == r.name) {
                    Some(s) => s.ours.push(r.seconds),
                    None => samples.push(Samples {
                        name: r.name,
                        gflop: r.gflop,
                        ours: vec![r.seconds],
                        torch: Vec::new(),
                    }),
                }
            }
            let Some(python) = unit.torch.as_deref().filter(|_| !unit.wants(Part::Train)) else {
                continue;
            };
            match torch_rows(python, &unit) {
                Ok(torch) => {
                    for (name, secs) in torch {
                        if let Some(s) = samples.iter_mut().find(|s| s.name == name) {
                            s.torch.push(secs);
                        }
                    }
                }
                Err(e) => eprintln!("  {e:#}"),
            }
        }
    }
    report(&samples, &a, rounds, (load_before, load_average()))
}

/// The parts to time, one at a time (each solve batch its own): ours and PyTorch's runs of a
/// part follow each other. Without `--torch`, everything in one unit.
fn units(a: &Args) -> Vec<Args> {
    if a.torch.is_none() {
        return vec![a.clone()];
    }
    let one = |part: Part, batches: Vec<usize>| Args {
        only: vec![part],
        batches,
        ..a.clone()
    };
    let mut out = Vec::new();
    for part in [
        Part::Block,
        Part::Solve,
        Part::Qn,
        Part::Release,
        Part::Train,
    ] {
        if !a.wants(part) {
            continue;
        }
        if part == Part::Solve {
            out.extend(a.batches.iter().map(|&b| one(part, vec![b])));
        } else {
            out.push(one(part, a.batches.clone()));
        }
    }
    out
}

/// Our timings of the parts `a` asks for; the first row is the 1024³ matmul.
fn our_rows(a: &Args) -> Result<Vec<Row>> {
    let dev = Device::Cpu;
    let t = a.frames;
    let mut rng = Rng::new(42);
    let mut rows = Vec::new();

    let n = 1024;
    let (ma, mb) = (
        randn(&mut rng, &[n, n], &dev)?,
        randn(&mut rng, &[n, n], &dev)?,
    );
    let peak_s = time(5, || Ok(ma.matmul(&mb)?))?;
    rows.push(Row {
        name: format!("f32 matmul {n}^3"),
        seconds: peak_s,
        gflop: 2.0 * (n as f64).powi(3) / 1e9,
    });

    let dcfg = DenoiserConfig::paper();
    if a.wants(Part::Block) {
        let vm = VarMap::new();
        Block::new(
            &dcfg,
            VarBuilder::from_varmap(&vm, DType::F32, &dev).pp("block"),
        )?;
        let block = Block::new(&dcfg, frozen(&vm, &dev)?.pp("block"))?;
        let tokens = 4 * t;
        let x = randn(&mut rng, &[1, tokens, dcfg.hidden], &dev)?;
        let m = randn(&mut rng, &[1, tokens, dcfg.hidden], &dev)?;
        let ctx = randn(&mut rng, &[1, tokens, dcfg.hidden], &dev)?;
        let pos: Vec<f32> = (0..tokens).map(|i| (i / 4) as f32).collect();
        let rope = Rope::new(&pos, dcfg.hidden / dcfg.heads, dcfg.rope_base, &dev)?;
        let cache = block.cache(&ctx, &rope, false)?;
        let m_act = candle_nn::ops::silu(&m)?;
        let s = time(10, || Ok(block.forward(&x, &m_act, &cache, &rope, false)?))?;
        rows.push(Row {
            name: format!("DiT block (1, {tokens}, {})", dcfg.hidden),
            seconds: s,
            gflop: flops::denoiser_block(&dcfg, 1, tokens, tokens) / 1e9,
        });
    }

    // Inference runs on frozen copies of the weights, as after loading a checkpoint
    // (`layers::frozen`); the training steps on the variables.
    let vm = VarMap::new();
    let dit_vars = Denoiser::new(&dcfg, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let dit = Denoiser::new(&dcfg, frozen(&vm, &dev)?)?;
    for &b in a.batches.iter().filter(|_| a.wants(Part::Solve)) {
        let cond = conditioning(&mut rng, b, t, &dcfg, &dev)?;
        let y = randn(&mut rng, &[b, t, STATE_DIM], &dev)?;
        let q = rand_uniform(&mut rng, &[b, t, 4], &dev)?;
        let eps = randn(&mut rng, &[b, t, STATE_DIM], &dev)?;
        eprintln!("  solving {} steps at batch {b}…", a.steps);
        let s = time(0, || Ok(dit.sample(&y, &q, &cond, &eps, a.steps)?))?;
        rows.push(Row {
            name: format!("{}-step solve, batch {b}", a.steps),
            seconds: s,
            gflop: a.steps as f64 * flops::denoiser_forward(&dcfg, b, t) / 1e9,
        });
    }

    let qcfg = QualityNetConfig::paper();
    let vq = VarMap::new();
    let qn_vars = QualityNet::new(&qcfg, VarBuilder::from_varmap(&vq, DType::F32, &dev))?;
    let qn = QualityNet::new(&qcfg, frozen(&vq, &dev)?)?;
    let qb = QualityBatch {
        obs: randn(&mut rng, &[1, t, STATE_DIM], &dev)?,
        detected: Tensor::ones((1, t, 2), DType::F32, &dev)?,
        context: randn(&mut rng, &[1, t, 9], &dev)?,
        target_log1p: rand_uniform(&mut rng, &[1, t, 4], &dev)?,
        valid: Tensor::ones((1, t, 2), DType::F32, &dev)?,
    };
    let input = QualityInput {
        obs: &qb.obs,
        detected: &qb.detected,
        context: &qb.context,
    };
    if a.wants(Part::Qn) {
        let s = time(20, || Ok(qn.forward(&input, false)?))?;
        rows.push(Row {
            name: format!("quality network, T = {t}"),
            seconds: s,
            gflop: flops::quality_forward(&qcfg, 1, t) / 1e9,
        });
    }

    if a.wants(Part::Release) {
        release_rows(&mut rows, &mut rng, a, &dev)?;
    }
    if a.wants(Part::Train) {
        train_rows(
            &mut rows, &mut rng, a, &vq, &qn_vars, &vm, &dit_vars, &dcfg, &dev,
        )?;
    }
    Ok(rows)
}

/// The release family at the released size (D 512, 8 layers, S 1024, V 1280 → P 256, QN d 256):
/// the quality gate and a whole-clip solve at batch 1 (as the release runs a clip), and the QN.
fn release_rows(rows: &mut Vec<Row>, rng: &mut Rng, a: &Args, dev: &Device) -> Result<()> {
    use stablehand_nets::release::sampler::{self, SolveInputs};
    use stablehand_nets::release::{
        DitConfig, DitInputs, GateConfig, HandDit, QnConfig, QnInputs, QualityGate,
        ReleaseQualityNet,
    };
    let t = a.frames;
    let cfg = DitConfig::released(1024);
    let d = cfg.dim();
    let vm = VarMap::new();
    let vars = VarBuilder::from_varmap(&vm, DType::F32, dev);
    HandDit::new(&cfg, vars.pp("model"))?;
    QualityGate::new(&GateConfig::released(d, 1280, 256), vars.pp("gate"))?;
    let vb = frozen(&vm, dev)?;
    let dit = HandDit::new(&cfg, vb.pp("model"))?;
    let gate = QualityGate::new(&GateConfig::released(d, 1280, 256), vb.pp("gate"))?;
    let q = rand_uniform(rng, &[1, t, 4], dev)?;
    let q_hand = sampler::per_hand(&q)?;
    let proposal = randn(rng, &[1, t, STATE_DIM], dev)?;
    let visual = randn(rng, &[1, t, 2, 1280], dev)?;
    let head = randn(rng, &[1, t, 9], dev)?;
    let scene = randn(rng, &[1, t, 1024], dev)?;
    let betas = randn(rng, &[1, 20], dev)?;
    let noise = randn(rng, &[1, STATE_DIM, t], dev)?;
    let crop = Tensor::new(&[[0f32, 1.0, 0.0]], dev)?;
    eprintln!(
        "  release DiT: {}-step solve at the released size…",
        a.steps
    );
    let s = time(0, || {
        let cond = DitInputs {
            crop_info: crop.clone(),
            head_motion: head.clone(),
            obs_tokens: gate.forward(&proposal, &q_hand, Some(&visual))?,
            scene: Some(scene.clone()),
            betas: betas.clone(),
            q_per_frame: q.clone(),
        };
        let x_prop = proposal.transpose(1, 2)?.contiguous()?;
        let q_dim = sampler::per_channel(&q)?;
        Ok(sampler::solve(
            &dit,
            &SolveInputs {
                x_proposal: &x_prop,
                q_dim: &q_dim,
                q_hand: &q_hand.transpose(1, 2)?.contiguous()?,
                noise: &noise,
                cond: &cond,
            },
            a.steps,
            false,
        )?)
    })?;
    rows.push(Row {
        name: format!("release {}-step solve, batch 1", a.steps),
        seconds: s,
        gflop: a.steps as f64 * flops::release_dit_forward(&cfg, 1, t) / 1e9,
    });
    let qcfg = QnConfig::released();
    let vq = VarMap::new();
    ReleaseQualityNet::new(&qcfg, VarBuilder::from_varmap(&vq, DType::F32, dev))?;
    let qn = ReleaseQualityNet::new(&qcfg, frozen(&vq, dev)?)?;
    let (pc, conf, cam, depth) = (
        randn(rng, &[1, t, STATE_DIM], dev)?,
        rand_uniform(rng, &[1, t, 2], dev)?,
        randn(rng, &[1, t, 9], dev)?,
        randn(rng, &[1, t, 2, 3], dev)?,
    );
    let s = time(5, || {
        Ok(qn.forward(&QnInputs {
            proposal_cam: &pc,
            confidence: &conf,
            cam_feats: &cam,
            depth: Some(&depth),
        })?)
    })?;
    rows.push(Row {
        name: format!("release QN, T = {t}"),
        seconds: s,
        gflop: flops::release_qn_forward(&qcfg, 1, t) / 1e9,
    });
    Ok(())
}

/// Training steps: forward + backward + AdamW; backward ≈ 2× forward in FLOPs.
#[allow(clippy::too_many_arguments)]
fn train_rows(
    rows: &mut Vec<Row>,
    rng: &mut Rng,
    a: &Args,
    vq: &VarMap,
    qn: &QualityNet,
    vm: &VarMap,
    dit: &Denoiser,
    dcfg: &DenoiserConfig,
    dev: &Device,
) -> Result<()> {
    let (t, qcfg) = (a.frames, qn.config().clone());
    let qb16 = QualityBatch {
        obs: randn(rng, &[16, t, STATE_DIM], dev)?,
        detected: Tensor::ones((16, t, 2), DType::F32, dev)?,
        context: randn(rng, &[16, t, 9], dev)?,
        target_log1p: rand_uniform(rng, &[16, t, 4], dev)?,
        valid: Tensor::ones((16, t, 2), DType::F32, dev)?,
    };
    let mut opt = AdamW::new(vq, OptimConfig::paper(1000))?;
    let s = time(2, || {
        let loss = quality_loss(qn, &qb16)?;
        Ok(opt.step(vq, &loss.backward()?)?)
    })?;
    rows.push(Row {
        name: "QN train step, batch 16".into(),
        seconds: s,
        gflop: 3.0 * flops::quality_forward(&qcfg, 16, t) / 1e9,
    });

    let tb = a.train_batch;
    let batch = DenoiserBatch {
        x1: randn(rng, &[tb, t, STATE_DIM], dev)?,
        quality: rand_uniform(rng, &[tb, t, 4], dev)?,
        cond: conditioning(rng, tb, t, dcfg, dev)?,
    };
    let mut opt = AdamW::new(vm, OptimConfig::paper(1000))?;
    eprintln!("  DiT training step at batch {tb}…");
    let s = time(1, || {
        let loss = denoiser_loss(dit, &batch, PathStart::Clean, &mut rng.clone())?;
        Ok(opt.step(vm, &loss.total.backward()?)?)
    })?;
    rows.push(Row {
        name: format!("DiT train step, batch {tb}"),
        seconds: s,
        gflop: 3.0 * flops::denoiser_forward(dcfg, tb, t) / 1e9,
    });

    Ok(())
}

/// Prints the table (and the JSON records): medians over the rounds, with their spread.
fn report(
    rows: &[Samples],
    a: &Args,
    rounds: u64,
    load: (Option<f64>, Option<f64>),
) -> Result<ExitCode> {
    // The machine's practical peak: the faster 1024³ matmul (first row), ours or PyTorch's.
    let first = &rows[0];
    let peak = first.gflop
        / std::iter::once(median(&first.ours))
            .chain((!first.torch.is_empty()).then(|| median(&first.torch)))
            .fold(f64::INFINITY, f64::min);
    table!(
        a.json,
        "{:<30} {:>11} {:>7} {:>9} {:>8} {:>11} {:>7} {:>9} {:>11}",
        "what",
        "time (ms)",
        "spread",
        "GFLOP/s",
        "x peak",
        "torch (ms)",
        "spread",
        "x torch",
        "range"
    );
    let spread = |xs: &[f64]| {
        if xs.len() > 1 {
            format!("{:.0}%", spread_pct(xs))
        } else {
            "-".into()
        }
    };
    for r in rows {
        let ours = median(&r.ours);
        let rate = r.gflop / ours;
        let ratios = paired_ratios(r);
        let (tms, tspread, speedup, range) = if r.torch.is_empty() {
            ("-".into(), "-".into(), "-".into(), "-".into())
        } else {
            let ts = median(&r.torch);
            let range = match ratios.len() {
                0 | 1 => "-".into(),
                _ => format!(
                    "{:.2}-{:.2}",
                    ratios.iter().copied().fold(f64::INFINITY, f64::min),
                    ratios.iter().copied().fold(0.0, f64::max)
                ),
            };
            (
                format!("{:.1}", ts * 1e3),
                spread(&r.torch),
                format!(
                    "{:.2}",
                    if ratios.is_empty() {
                        ts / ours
                    } else {
                        median(&ratios)
                    }
                ),
                range,
            )
        };
        table!(
            a.json,
            "{:<30} {:>11.1} {:>7} {:>9.1} {:>8.2} {:>11} {:>7} {:>9} {:>11}",
            r.name,
            ours * 1e3,
            spread(&r.ours),
            rate,
            rate / peak,
            tms,
            tspread,
            speedup,
            range
        );
    }
    table!(
        a.json,
        "peak = the faster 1024^3 matmul ({peak:.1} GFLOP/s); x torch = PyTorch time / ours (> 1: we are faster), the median over rounds of each round's ratio, range = its smallest and largest; times: medians of {rounds} round(s){}, spread = (max - min) / median; {} threads",
        if a.torch.is_some() && rounds > 1 {
            ", ours and PyTorch's alternating"
        } else {
            ""
        },
        rayon_threads()
    );
    let show = |l: Option<f64>| l.map_or("unknown".into(), |l| format!("{l:.2}"));
    let quiet = load.0.is_some_and(|l| l < QUIET_LOAD);
    table!(
        a.json,
        "1-minute load average {} before, {} after: {}",
        show(load.0),
        show(load.1),
        if quiet {
            "a quiet machine"
        } else {
            "NOT QUIET: the machine was busy before the run (quiet: below 0.3, nothing else running), so the ratios are unreliable"
        }
    );
    if a.json {
        let recs: Vec<_> = rows
            .iter()
            .map(|r| {
                let ours = median(&r.ours);
                let mut rec = serde_json::json!({"name": r.name, "ms": ours * 1e3, "ms_runs": r.ours.iter().map(|s| s * 1e3).collect::<Vec<_>>(), "gflop": r.gflop, "gflop_s": r.gflop / ours, "ratio_to_matmul_peak": r.gflop / ours / peak, "load_before": load.0, "load_after": load.1, "quiet": quiet});
                if !r.torch.is_empty() {
                    let ts = median(&r.torch);
                    rec["torch_ms"] = serde_json::json!(ts * 1e3);
                    rec["torch_ms_runs"] = serde_json::json!(r.torch.iter().map(|s| s * 1e3).collect::<Vec<_>>());
                    rec["torch_gflop_s"] = serde_json::json!(r.gflop / ts);
                    let ratios = paired_ratios(r);
                    rec["speedup_vs_torch"] = serde_json::json!(if ratios.is_empty() {
                        ts / ours
                    } else {
                        median(&ratios)
                    });
                    rec["speedup_vs_torch_runs"] = serde_json::json!(ratios);
                }
                rec
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&recs)?);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(ours: &[f64], torch: &[f64]) -> Samples {
        Samples {
            name: "row".into(),
            gflop: 1.0,
            ours: ours.to_vec(),
            torch: torch.to_vec(),
        }
    }

    #[test]
    fn medians_spreads_and_per_round_ratios() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(spread_pct(&[1.0, 2.0, 3.0]), 100.0);
        assert_eq!(spread_pct(&[5.0]), 0.0);
        // The machine slows 2× in round 2: each round's ratio is still 1.5.
        let r = samples(&[1.0, 2.0, 1.0], &[1.5, 3.0, 1.5]);
        assert_eq!(paired_ratios(&r), vec![1.5, 1.5, 1.5]);
        // A side missing a round: no pairing.
        assert!(paired_ratios(&samples(&[1.0, 2.0], &[1.0])).is_empty());
    }

    #[test]
    fn with_torch_each_part_and_solve_batch_is_its_own_unit() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            a: Args,
        }
        let cli =
            |args: &[&str]| Cli::parse_from(std::iter::once("bench").chain(args.iter().copied())).a;
        let plain = cli(&["--no-train", "--batches", "1,8"]);
        assert_eq!(units(&plain).len(), 1);
        let torch = cli(&["--no-train", "--batches", "1,8", "--torch", "python3"]);
        let parts: Vec<_> = units(&torch)
            .iter()
            .map(|u| (u.only.clone(), u.batches.clone()))
            .collect();
        assert_eq!(
            parts,
            vec![
                (vec![Part::Block], vec![1, 8]),
                (vec![Part::Solve], vec![1]),
                (vec![Part::Solve], vec![8]),
                (vec![Part::Qn], vec![1, 8]),
                (vec![Part::Release], vec![1, 8]),
            ]
        );
    }
}
