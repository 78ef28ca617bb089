//! The authors' release checkpoints on disk (spec §2): a DiT `model.pt` holding the `model` and
//! `quality_gate` state_dicts (its embedded `quality_net` is never used at inference), a QN
//! `model.pt` holding `{quality_net, …}` or a bare state_dict, `args.json` beside each, and the
//! normaliser `mean.pt`/`std.pt` (bare tensors, f32 or f64). Loaded strictly: every tensor is
//! consumed or on an explicit ignore list.

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Tensor};
use stablehand_data::torch_pt::{PtData, PtFile, PtTensor};
use stablehand_geometry::state::STATE_DIM;
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_nets::release::clip::{ClipSettings, Release};
use stablehand_nets::release::{
    DitConfig, GateConfig, HandDit, QnConfig, QualityGate, ReleaseArgs, ReleaseQualityNet,
    StateDict, dit,
};
use stablehand_quality::Sigma;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// `cpu`, `cuda` or `cuda:N` (CUDA needs a build with `--features cuda`).
pub fn device(name: &str) -> Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        _ => {
            let ordinal = match name.strip_prefix("cuda") {
                Some("") => 0,
                Some(n) => n
                    .strip_prefix(':')
                    .and_then(|n| n.parse().ok())
                    .ok_or_else(|| anyhow::anyhow!("--device {name}: expected cpu or cuda:N"))?,
                None => bail!("--device {name}: expected cpu or cuda:N"),
            };
            Device::new_cuda(ordinal).with_context(|| {
                format!("--device {name} (CUDA needs a build with `--features cuda`)")
            })
        }
    }
}

/// Top-level entries of a DiT checkpoint that are read but not used.
const DIT_ENTRIES_IGNORED: &[&str] = &["quality_net", "step"];

/// A loaded release DiT with its quality gate and normaliser.
pub struct ReleaseDit {
    pub file: PathBuf,
    pub args: ReleaseArgs,
    pub dit: HandDit,
    pub gate: QualityGate,
    /// `mean.pt`/`std.pt` [108], where found.
    pub norm: Option<(Vec<f32>, Vec<f32>)>,
    pub params: Vec<(&'static str, usize)>,
    /// Stored tensors on the ignore list, and ignored top-level entries.
    pub ignored: Vec<String>,
}

pub struct ReleaseQn {
    pub file: PathBuf,
    pub args: ReleaseArgs,
    pub net: ReleaseQualityNet,
    pub params: usize,
    pub ignored: Vec<String>,
}

/// `path` is a checkpoint directory (holding `model.pt`) or the `.pt` itself; `args` defaults
/// to the `args.json` beside the `.pt`.
fn locate(path: &Path, args: Option<&Path>) -> Result<(PathBuf, ReleaseArgs)> {
    let pt = if path.is_dir() {
        path.join("model.pt")
    } else {
        path.to_path_buf()
    };
    if !pt.is_file() {
        bail!("{}: no such checkpoint file", pt.display());
    }
    let args_path = match args {
        Some(a) => a.to_path_buf(),
        None => pt.with_file_name("args.json"),
    };
    let text = std::fs::read_to_string(&args_path).with_context(|| {
        format!(
            "reading {} (the checkpoint's args.json; pass --args to name another)",
            args_path.display()
        )
    })?;
    let args =
        ReleaseArgs::parse(&text).map_err(|e| anyhow::anyhow!("{}: {e}", args_path.display()))?;
    Ok((pt, args))
}

fn tensor(t: &PtTensor, device: &Device) -> Result<Tensor> {
    let shape = t.shape.as_slice();
    Ok(match &t.data {
        PtData::F32(v) => Tensor::from_slice(v, shape, device)?,
        PtData::F64(v) => Tensor::from_slice(v, shape, device)?.to_dtype(DType::F32)?,
        PtData::I64(v) => Tensor::from_slice(v, shape, device)?,
    })
}

fn state_dict(file: &PtFile, key: Option<&str>, device: &Device) -> Result<StateDict> {
    let source = match key {
        Some(k) => format!("{}: '{k}'", file.file),
        None => file.file.clone(),
    };
    let tensors = file
        .state_dict(key)?
        .iter()
        .map(|(name, t)| Ok((name.clone(), tensor(t, device)?)))
        .collect::<Result<HashMap<_, _>>>()?;
    Ok(StateDict::new(source, tensors))
}

/// Top-level entries other than `used` must be on `ignored`.
fn check_entries(file: &PtFile, used: &[&str], ignored: &[&str]) -> Result<Vec<String>> {
    let mut skipped = Vec::new();
    for key in file.keys() {
        if used.contains(&key) {
            continue;
        }
        if !ignored.contains(&key) {
            bail!(
                "{}: unexpected entry '{key}' (expected {})",
                file.file,
                [used, ignored].concat().join(", ")
            );
        }
        skipped.push(format!("entry '{key}'"));
    }
    Ok(skipped)
}

/// A bare 108-d tensor file (`mean.pt`, `std.pt`).
fn vector(path: &Path) -> Result<Vec<f32>> {
    let file = PtFile::read(path)?;
    let t = file.tensor()?;
    if t.shape != [STATE_DIM] {
        bail!(
            "{}: shape {:?}, expected [{STATE_DIM}]",
            path.display(),
            t.shape
        );
    }
    Ok(t.to_f32())
}

/// The normaliser beside the checkpoint, or in `normalizer_dir` of args.json.
fn normaliser(pt: &Path, args: &ReleaseArgs) -> Result<Option<(Vec<f32>, Vec<f32>)>> {
    let mut dirs = vec![pt.parent().unwrap_or(Path::new(".")).to_path_buf()];
    if let Some(d) = args.string("normalizer_dir")? {
        dirs.push(PathBuf::from(d));
    }
    for dir in dirs {
        let (mean, std) = (dir.join("mean.pt"), dir.join("std.pt"));
        if mean.is_file() && std.is_file() {
            return Ok(Some((vector(&mean)?, vector(&std)?)));
        }
    }
    Ok(None)
}

pub fn load_dit(path: &Path, args: Option<&Path>, device: &Device) -> Result<ReleaseDit> {
    load_dit_as(path, args, device, DType::F32)
}

/// [`load_dit`] with the parameters in `dtype` (f64 runs the composed ops on CPU too).
pub fn load_dit_as(
    path: &Path,
    args: Option<&Path>,
    device: &Device,
    dtype: DType,
) -> Result<ReleaseDit> {
    let (pt, args) = locate(path, args)?;
    args.check_supported()?;
    let file = PtFile::read(&pt)?;
    let mut ignored = check_entries(&file, &["model", "quality_gate"], DIT_ENTRIES_IGNORED)?;
    let model = state_dict(&file, Some("model"), device)?;
    let gate_sd = state_dict(&file, Some("quality_gate"), device)?;
    let cfg = DitConfig::from_weights(&model, &args)?;
    let (vb, used) = model.builder_as(device, dtype);
    let dit_model = HandDit::new(&cfg, vb)?;
    ignored.extend(model.check_consumed(&used, dit::IGNORED)?);
    let gcfg = GateConfig::from_weights(&gate_sd, &args)?;
    if gcfg.dim != cfg.dim() {
        bail!(
            "{}: the quality gate's width {} differs from the DiT's {}",
            pt.display(),
            gcfg.dim,
            cfg.dim()
        );
    }
    let (vb, used) = gate_sd.builder_as(device, dtype);
    let gate = QualityGate::new(&gcfg, vb)?;
    ignored.extend(gate_sd.check_consumed(&used, &[])?);
    let unused = dit::IGNORED
        .iter()
        .map(|p| model.count_under(&format!("{p}.")))
        .sum::<usize>();
    let blocks = model.count_under("transformer_blocks.");
    let all = model
        .tensors
        .values()
        .map(|t| t.elem_count())
        .sum::<usize>();
    Ok(ReleaseDit {
        norm: normaliser(&pt, &args)?,
        file: pt,
        args,
        dit: dit_model,
        gate,
        params: vec![
            ("dit", all),
            ("dit.transformer_blocks", blocks),
            ("dit.unused_single_token", unused),
            (
                "quality_gate",
                gate_sd.tensors.values().map(|t| t.elem_count()).sum(),
            ),
        ],
        ignored,
    })
}

pub fn load_qn(path: &Path, args: Option<&Path>, device: &Device) -> Result<ReleaseQn> {
    let (pt, args) = locate(path, args)?;
    args.check_supported()?;
    args.check_quality_net()?;
    let file = PtFile::read(&pt)?;
    // `state.get("quality_net") or state`, as the release loads it: the other entries of a
    // dict checkpoint (a DiT file's `model`, `step`, …) are not the QN's.
    let (sd, ignored) = if file.keys().contains(&"quality_net") {
        let ignored = file
            .keys()
            .into_iter()
            .filter(|k| *k != "quality_net")
            .map(|k| format!("entry '{k}'"))
            .collect();
        (state_dict(&file, Some("quality_net"), device)?, ignored)
    } else {
        (state_dict(&file, None, device)?, vec![])
    };
    let cfg = QnConfig::from_weights(&sd, &args)?;
    let (vb, used) = sd.builder(device);
    let net = ReleaseQualityNet::new(&cfg, vb)?;
    sd.check_consumed(&used, &[])?;
    Ok(ReleaseQn {
        file: pt,
        args,
        net,
        params: sd.tensors.values().map(|t| t.elem_count()).sum(),
        ignored,
    })
}

/// A release checkpoint ready to run a clip: DiT + gate + normaliser, the QN where the node
/// needs it, and the pipeline settings of its `args.json`.
pub struct ReleaseModel {
    pub dit: ReleaseDit,
    pub qn: Option<ReleaseQn>,
    pub settings: ClipSettings,
    pub device: Device,
}

/// σ of the released QN (`quality --sigma`): the checkpoint's benchmark (`auto`), or fixed
/// per channel [W, F, W, F] in mm (`hot3d`, `arctic`: the release's values; or `W,F`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum ReleaseSigma {
    #[default]
    Auto,
    Fixed([f32; 4]),
}

impl std::str::FromStr for ReleaseSigma {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(Self::Auto),
            other => parse_sigma(other).map(Self::Fixed),
        }
    }
}

/// σ by benchmark name (`hot3d`, `arctic`, the release's fixed values) or as `W,F` in mm.
fn parse_sigma(s: &str) -> Result<[f32; 4]> {
    let (w, f) = match s {
        "hot3d" => (
            Sigma::HOT3D_RELEASE.wrist_mm,
            Sigma::HOT3D_RELEASE.fingers_mm,
        ),
        "arctic" => (
            Sigma::ARCTIC_RELEASE.wrist_mm,
            Sigma::ARCTIC_RELEASE.fingers_mm,
        ),
        other => {
            let v: Vec<f64> = other
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| anyhow::anyhow!("expected auto, hot3d, arctic or W,F in mm"))?;
            match v[..] {
                [w, f] if w > 0.0 && f > 0.0 => (w, f),
                _ => bail!("expected two positive values W,F in mm, got {other}"),
            }
        }
    };
    Ok([w as f32, f as f32, w as f32, f as f32])
}

/// Where a released model's quality network comes from.
#[derive(Clone, Copy, Debug)]
pub enum QnSource<'a> {
    /// None (a sampler, which is given q).
    Without,
    /// The release layout's sibling of the DiT: `save/qn/model.pt` beside `save/dit_hot3d/`.
    Beside,
    /// This `model.pt`.
    At(&'a Path),
}

/// What [`load_model`] loads beside the released DiT, and how it runs.
#[derive(Clone, Copy, Debug)]
pub struct LoadOptions<'a> {
    pub qn: QnSource<'a>,
    /// σ of the quality network: fixed, or (`Auto`) the benchmark of `gravity_canonical`'s.
    pub sigma: ReleaseSigma,
    /// ODE steps of the solve (0 where nothing is solved).
    pub steps: usize,
}

impl<'a> LoadOptions<'a> {
    /// The quality node's: the QN at `qn` (else beside the DiT) with σ `sigma`, no solve.
    pub fn quality(qn: Option<&'a Path>, sigma: ReleaseSigma) -> Self {
        Self {
            qn: qn.map_or(QnSource::Beside, QnSource::At),
            sigma,
            steps: 0,
        }
    }

    /// The sampler node's: no QN, a solve of `steps` ODE steps.
    pub fn sampler(steps: usize) -> Self {
        Self {
            qn: QnSource::Without,
            sigma: ReleaseSigma::Auto,
            steps,
        }
    }
}

/// `dir` is the DiT checkpoint directory (`save/dit_hot3d/`); `opts` say which quality network
/// comes with it, its σ and the solve's steps.
pub fn load_model(dir: &Path, opts: &LoadOptions, device: &Device) -> Result<ReleaseModel> {
    let with_qn = !matches!(opts.qn, QnSource::Without);
    let dit = load_dit(dir, None, device)?;
    dit.args.check_pipeline()?;
    let Some((mean, std)) = dit.norm.clone() else {
        bail!(
            "{}: no mean.pt/std.pt beside the checkpoint or in its normalizer_dir",
            dit.file.display()
        );
    };
    let args = &dit.args;
    let sigma = match (opts.sigma, args.string("gravity_canonical")?.as_deref()) {
        (ReleaseSigma::Fixed(s), _) => s,
        (ReleaseSigma::Auto, Some(b @ ("hot3d" | "arctic"))) => parse_sigma(b)?,
        (ReleaseSigma::Auto, other) if with_qn => bail!(
            "{}: gravity_canonical is {other:?}, so σ is unknown: pass --sigma hot3d|arctic|W,F",
            dit.file.display()
        ),
        (ReleaseSigma::Auto, _) => [1.0; 4],
    };
    let smooth_win = args
        .number("trans_base_smooth_win")?
        .unwrap_or(0.0)
        .max(0.0) as usize;
    let flip_guard = args.flag("anchor_flip_guard")?;
    let base = args.flag("trans_residual")?.then_some(BaseConfig {
        smooth_win,
        flip_guard,
        zero_pad: true,
    });
    let settings = ClipSettings {
        base,
        anchor_conf_min: args.number("anchor_conf_min")?.unwrap_or(0.0),
        mean,
        std,
        sigma,
        steps: opts.steps,
    };
    let path = match opts.qn {
        QnSource::Without => None,
        QnSource::At(p) => Some(p.to_path_buf()),
        QnSource::Beside => {
            let save = dit
                .file
                .parent()
                .and_then(Path::parent)
                .unwrap_or(Path::new("."));
            Some(save.join("qn").join("model.pt"))
        }
    };
    let qn = path
        .map(|path| {
            load_qn(&path, None, device).with_context(|| {
                format!(
                    "the quality network for {} (--release-qn names another)",
                    dir.display()
                )
            })
        })
        .transpose()?;
    Ok(ReleaseModel {
        dit,
        qn,
        settings,
        device: device.clone(),
    })
}

impl ReleaseModel {
    pub fn release(&self) -> Release<'_> {
        Release {
            qn: self.qn.as_ref().map(|q| &q.net),
            dit: &self.dit.dit,
            gate: &self.dit.gate,
            settings: &self.settings,
            device: self.device.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_data::Npz;
    use stablehand_nets::release::DitInputs;

    /// The composed ops (what CUDA runs) agree with the fused CPU kernels on a release
    /// checkpoint: the same forward with f64 inputs takes the composed path everywhere.
    #[test]
    fn the_composed_path_matches_the_fused_one_on_a_release_checkpoint() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/release/scene");
        let m32 = load_dit(&root.join("dit"), None, &Device::Cpu).unwrap();
        let m64 = load_dit_as(&root.join("dit"), None, &Device::Cpu, DType::F64).unwrap();
        let z = Npz::read(&root.join("dit_in.npz")).unwrap();
        let get = |k: &str, dtype: DType| {
            let a = z.get(k).unwrap();
            Tensor::from_slice(a.as_f64().unwrap(), a.shape.as_slice(), &Device::Cpu)
                .unwrap()
                .to_dtype(dtype)
                .unwrap()
        };
        let run = |dtype: DType| -> Vec<f64> {
            let inp = DitInputs {
                crop_info: get("crop_info", dtype),
                head_motion: get("head_motion_feats", dtype),
                obs_tokens: get("obs_gated_tokens", dtype),
                scene: Some(get("scene_feats", dtype)),
                betas: get("betas", dtype),
                q_per_frame: get("q_per_frame", dtype),
            };
            let m = if dtype == DType::F32 { &m32 } else { &m64 };
            let out = m
                .dit
                .forward(
                    &get("x", dtype),
                    &get("timestep", dtype),
                    &get("effective_t", dtype),
                    &inp,
                )
                .unwrap();
            out.to_dtype(DType::F64)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let (fused, composed) = (run(DType::F32), run(DType::F64));
        let worst = fused
            .iter()
            .zip(&composed)
            .map(|(a, b)| (a - b).abs())
            .fold(0f64, f64::max);
        assert!(worst < 1e-4, "fused vs composed differ by {worst}");
    }
}
