//! `stablehand release`: the parity harness for the authors' released checkpoints. Each
//! command reads named f32 arrays from an `.npz`, runs one module of the release family (or a
//! whole solve) and writes its outputs to an `.npz`, so a porter can compare them with dumps of
//! the official PyTorch code (`tests/fixtures/release/` shows how such dumps are made).

use crate::release::{ReleaseDit, load_dit, load_qn};
use anyhow::{Context, Result, bail};
use candle_core::{Device, Tensor};
use stablehand_data::Npz;
use stablehand_data::array::{Array, Dtype};
use stablehand_geometry::state::STATE_DIM;
use stablehand_nets::release::{DitInputs, QnInputs, sampler};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
    /// Where the models run: cpu, or cuda:N in a build with `--features cuda`.
    #[arg(long, global = true, default_value = "cpu")]
    pub device: String,
}

/// Where a command reads and writes its arrays.
#[derive(clap::Args, Clone)]
pub struct Io {
    /// args.json of the checkpoint (default: the one beside the .pt).
    #[arg(long)]
    args: Option<PathBuf>,
    /// .npz of named f32 input arrays.
    #[arg(long)]
    inputs: PathBuf,
    /// .npz to write (atomically).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Derived configuration, parameters per module and ignored tensors of a checkpoint.
    Info {
        /// DiT checkpoint directory or its model.pt.
        #[arg(long)]
        dit: Option<PathBuf>,
        /// Quality network model.pt (or its directory).
        #[arg(long)]
        qn: Option<PathBuf>,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Quality network: proposal_cam, proposal_conf, cam_feats, da3_depth_signal, sigma →
    /// qn_raw_out, error_mm, quality.
    Qn {
        /// The QN checkpoint (`save/qn/model.pt`: `{quality_net, …}` or a bare state_dict).
        #[arg(long)]
        qn: PathBuf,
        #[command(flatten)]
        io: Io,
    },
    /// Quality gate: proposal, q_for_gate, vit_feats_perhand → out [B,2T,D].
    Gate {
        /// The DiT checkpoint directory (model.pt, args.json, mean.pt, std.pt) or its model.pt.
        #[arg(long)]
        dit: PathBuf,
        #[command(flatten)]
        io: Io,
    },
    /// One DiT forward: x, timestep, effective_t and the conditioning → out [B,108,T].
    Dit {
        /// The DiT checkpoint directory (model.pt, args.json, mean.pt, std.pt) or its model.pt.
        #[arg(long)]
        dit: PathBuf,
        #[command(flatten)]
        io: Io,
    },
    /// A whole solve: the conditioning, x_proposal, q_per_dim, quality_per_hand, noise →
    /// x_init, time_grid, states, velocities, x_final.
    Solve {
        /// The DiT checkpoint directory (model.pt, args.json, mean.pt, std.pt) or its model.pt.
        #[arg(long)]
        dit: PathBuf,
        /// Euler steps (the release uses 20).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[command(flatten)]
        io: Io,
    },
}

pub fn run(a: Args) -> Result<ExitCode> {
    let dev = crate::release::device(&a.device)?;
    match a.what {
        What::Info { dit, qn, json } => info(dit.as_deref(), qn.as_deref(), json)?,
        What::Qn { qn, io } => {
            let model = load_qn(&qn, io.args.as_deref(), &dev)?;
            let inp = Inputs::read(&io.inputs, &dev)?;
            let proposal = inp.get("proposal_cam", &[None, None, Some(STATE_DIM)])?;
            let (b, t) = (proposal.dim(0)?, proposal.dim(1)?);
            let cfg = model.net.config();
            let conf = inp.get("proposal_conf", &[Some(b), Some(t), Some(2)])?;
            let cam = inp.get("cam_feats", &[Some(b), Some(t), Some(cfg.cam)])?;
            let depth = (cfg.depth > 0)
                .then(|| {
                    inp.get(
                        "da3_depth_signal",
                        &[Some(b), Some(t), Some(2), Some(cfg.depth)],
                    )
                })
                .transpose()?;
            let sigma: Vec<f32> = inp.get("sigma", &[Some(4)])?.to_vec1()?;
            if sigma.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                bail!(
                    "{}: 'sigma' must be positive, got {sigma:?}",
                    io.inputs.display()
                );
            }
            let raw = model.net.forward(&QnInputs {
                proposal_cam: &proposal,
                confidence: &conf,
                cam_feats: &cam,
                depth: depth.as_ref(),
            })?;
            let o: Vec<f32> = raw.flatten_all()?.to_vec1()?;
            let (error, quality) =
                sampler::quality_from_output(&o, [sigma[0], sigma[1], sigma[2], sigma[3]]);
            let mut out = Npz::new(io.out.display().to_string());
            put(&mut out, "qn_raw_out", &[b, t, 4], &o);
            put(&mut out, "error_mm", &[b, t, 4], &error);
            put(&mut out, "quality", &[b, t, 4], &quality);
            out.write(&io.out)?;
        }
        What::Gate { dit, io } => {
            let model = load_dit(&dit, io.args.as_deref(), &dev)?;
            let inp = Inputs::read(&io.inputs, &dev)?;
            let out = gate_tokens(&model, &inp)?;
            write(&io.out, &[("out", &out)])?;
        }
        What::Dit { dit, io } => {
            let model = load_dit(&dit, io.args.as_deref(), &dev)?;
            let inp = Inputs::read(&io.inputs, &dev)?;
            let x = inp.get("x", &[None, Some(STATE_DIM), None])?;
            let (b, t) = (x.dim(0)?, x.dim(2)?);
            let cond = conditioning(&model, &inp, b, t)?;
            let timestep = inp.get("timestep", &[Some(b)])?;
            let eff_t = inp.get("effective_t", &[Some(b), Some(2), Some(t)])?;
            let out = model.dit.forward(&x, &timestep, &eff_t, &cond)?;
            write(&io.out, &[("out", &out)])?;
        }
        What::Solve { dit, steps, io } => {
            if steps == 0 {
                bail!("--steps must be at least 1");
            }
            let model = load_dit(&dit, io.args.as_deref(), &dev)?;
            let inp = Inputs::read(&io.inputs, &dev)?;
            let x_prop = inp.get("x_proposal", &[None, Some(STATE_DIM), None])?;
            let (b, t) = (x_prop.dim(0)?, x_prop.dim(2)?);
            let cond = conditioning(&model, &inp, b, t)?;
            let q_dim = inp.get("q_per_dim", &[Some(b), Some(STATE_DIM), Some(t)])?;
            let q_hand = inp.get("quality_per_hand", &[Some(b), Some(2), Some(t)])?;
            let noise = inp.get("noise", &[Some(b), Some(STATE_DIM), Some(t)])?;
            let sol = sampler::solve(
                &model.dit,
                &sampler::SolveInputs {
                    x_proposal: &x_prop,
                    q_dim: &q_dim,
                    q_hand: &q_hand,
                    noise: &noise,
                    cond: &cond,
                },
                steps,
                true,
            )?;
            let grid = Tensor::new(sol.time_grid.as_slice(), &dev)?;
            write(
                &io.out,
                &[
                    ("x_init", &sol.x_init),
                    ("time_grid", &grid),
                    ("states", &Tensor::stack(&sol.states, 0)?),
                    ("velocities", &Tensor::stack(&sol.velocities, 0)?),
                    ("x_final", &sol.x_final),
                ],
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn gate_tokens(model: &ReleaseDit, inp: &Inputs) -> Result<Tensor> {
    let proposal = inp.get("proposal", &[None, None, Some(STATE_DIM)])?;
    let (b, t) = (proposal.dim(0)?, proposal.dim(1)?);
    let q = inp.get("q_for_gate", &[Some(b), Some(t), Some(2)])?;
    let v = model.gate.config().visual;
    let visual = (v > 0)
        .then(|| inp.get("vit_feats_perhand", &[Some(b), Some(t), Some(2), Some(v)]))
        .transpose()?;
    Ok(model.gate.forward(&proposal, &q, visual.as_ref())?)
}

/// The DiT's step-invariant inputs of a `dit` or `solve` input file.
fn conditioning(model: &ReleaseDit, inp: &Inputs, b: usize, t: usize) -> Result<DitInputs> {
    let cfg = model.dit.config();
    let d = cfg.dim();
    if inp.npz.arrays.contains_key("attention_mask") {
        let mask: Vec<f32> = inp
            .get("attention_mask", &[Some(b), Some(t)])?
            .flatten_all()?
            .to_vec1()?;
        if mask.contains(&0.0) {
            bail!(
                "{}: 'attention_mask' masks frames; release inference always attends to every frame (an all-true mask)",
                inp.file
            );
        }
    }
    let q_per_frame = if cfg.q_adaln_dim > 0 || inp.npz.arrays.contains_key("q_per_frame") {
        inp.get("q_per_frame", &[Some(b), Some(t), Some(4)])?
    } else {
        Tensor::zeros((b, t, 4), candle_core::DType::F32, &inp.device)?
    };
    Ok(DitInputs {
        crop_info: inp.get("crop_info", &[Some(b), Some(3)])?,
        head_motion: inp.get("head_motion_feats", &[Some(b), Some(t), Some(9)])?,
        obs_tokens: inp.get("obs_gated_tokens", &[Some(b), Some(2 * t), Some(d)])?,
        scene: (cfg.scene_dim > 0)
            .then(|| inp.get("scene_feats", &[Some(b), Some(t), Some(cfg.scene_dim)]))
            .transpose()?,
        betas: inp.get("betas", &[Some(b), Some(20)])?,
        q_per_frame,
    })
}

/// Named f32 input arrays.
struct Inputs {
    file: String,
    npz: Npz,
    device: Device,
}

impl Inputs {
    fn read(path: &Path, device: &Device) -> Result<Self> {
        Ok(Self {
            file: path.display().to_string(),
            npz: Npz::read(path)?,
            device: device.clone(),
        })
    }

    /// Array `key`, which must be f32 of this shape (`None` = any size on that axis).
    fn get(&self, key: &str, shape: &[Option<usize>]) -> Result<Tensor> {
        let a = self.npz.get(key)?;
        if a.dtype != Dtype::F32 {
            bail!(
                "{}: '{key}' is {:?}; the harness takes float32 arrays",
                self.file,
                a.dtype
            );
        }
        let fits = a.shape.len() == shape.len()
            && a.shape
                .iter()
                .zip(shape)
                .all(|(&n, want)| want.is_none_or(|w| w == n));
        if !fits {
            let want: Vec<String> = shape
                .iter()
                .map(|s| s.map_or("*".into(), |n| n.to_string()))
                .collect();
            bail!(
                "{}: '{key}' has shape {:?}, expected [{}]",
                self.file,
                a.shape,
                want.join(", ")
            );
        }
        let values: Vec<f32> = a
            .as_f64()
            .with_context(|| format!("{}: '{key}' is not numeric", self.file))?
            .iter()
            .map(|&v| v as f32)
            .collect();
        Ok(Tensor::from_vec(values, a.shape.as_slice(), &self.device)?)
    }
}

fn put(npz: &mut Npz, key: &str, shape: &[usize], values: &[f32]) {
    npz.insert(
        key,
        Array::num(
            shape,
            Dtype::F32,
            values.iter().map(|&v| f64::from(v)).collect(),
        ),
    );
}

fn write(path: &Path, arrays: &[(&str, &Tensor)]) -> Result<()> {
    let mut npz = Npz::new(path.display().to_string());
    for (key, t) in arrays {
        let values: Vec<f32> = t.flatten_all()?.to_vec1()?;
        put(&mut npz, key, t.dims(), &values);
    }
    npz.write(path)?;
    Ok(())
}

fn info(dit: Option<&Path>, qn: Option<&Path>, json: bool) -> Result<()> {
    if dit.is_none() && qn.is_none() {
        bail!("give --dit and/or --qn");
    }
    let dev = Device::Cpu;
    let mut report = serde_json::Map::new();
    if let Some(path) = dit {
        let m = load_dit(path, None, &dev)?;
        report.insert(
            "dit".into(),
            serde_json::json!({
                "file": m.file,
                "config": m.dit.config(),
                "quality_gate": m.gate.config(),
                "parameters": m.params.iter().map(|(k, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
                "normaliser": m.norm.is_some(),
                "ignored": m.ignored,
                "args": m.args.raw,
            }),
        );
    }
    if let Some(path) = qn {
        let m = load_qn(path, None, &dev)?;
        report.insert(
            "qn".into(),
            serde_json::json!({
                "file": m.file,
                "config": m.net.config(),
                "parameters": m.params,
                "ignored": m.ignored,
                "args": m.args.raw,
            }),
        );
    }
    if json {
        println!("{}", serde_json::Value::Object(report));
        return Ok(());
    }
    if let Some(d) = report.get("dit") {
        println!("DiT {}", d["file"].as_str().unwrap_or(""));
        println!("  config        {}", d["config"]);
        println!("  quality gate  {}", d["quality_gate"]);
        if let Some(p) = d["parameters"].as_object() {
            for (k, v) in p {
                println!("  {k:<28} {v:>12} parameters");
            }
        }
        println!(
            "  normaliser    {}",
            if d["normaliser"] == true {
                "mean.pt/std.pt found"
            } else {
                "not found"
            }
        );
        println!("  ignored       {}", d["ignored"]);
    }
    if let Some(q) = report.get("qn") {
        println!("QN {}", q["file"].as_str().unwrap_or(""));
        println!("  config        {}", q["config"]);
        println!("  parameters    {}", q["parameters"]);
        println!("  ignored       {}", q["ignored"]);
    }
    Ok(())
}
