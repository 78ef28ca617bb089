//! Loading a trained pair (`qn/`, `dit/` checkpoints as written by `stablehand train`).

use crate::checkpoint::{load_weights, read_state};
use anyhow::{Context, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_nets::train::Normalization;
use stablehand_nets::{Denoiser, DenoiserConfig, QualityNet, QualityNetConfig};
use stablehand_quality::Sigma;
use std::path::Path;

pub struct Trained {
    pub qn: QualityNet,
    pub dit: Denoiser,
    pub sigma: Sigma,
    pub norm: Normalization,
    pub window: usize,
    pub base: Option<BaseConfig>,
    _maps: (VarMap, VarMap),
}

pub fn load(dir: &Path) -> Result<Trained> {
    let dev = Device::Cpu;
    let qs = read_state(&dir.join("qn"))?;
    let ds = read_state(&dir.join("dit"))?;
    let qcfg: QualityNetConfig =
        serde_json::from_value(qs.config.clone()).context("qn/train_state.json: config")?;
    let dcfg: DenoiserConfig = serde_json::from_value(ds.config["denoiser"].clone())
        .context("dit/train_state.json: config.denoiser")?;
    let window = ds.config["window"].as_u64().unwrap_or(0) as usize;
    let base = match ds.config.get("translation_base") {
        Some(v) => Some(
            serde_json::from_value(v.clone())
                .context("dit/train_state.json: config.translation_base")?,
        ),
        None => None,
    };
    let (vq, vd) = (VarMap::new(), VarMap::new());
    let qn = QualityNet::new(&qcfg, VarBuilder::from_varmap(&vq, DType::F32, &dev))?;
    let dit = Denoiser::new(&dcfg, VarBuilder::from_varmap(&vd, DType::F32, &dev))?;
    load_weights(&dir.join("qn"), &vq)?;
    load_weights(&dir.join("dit"), &vd)?;
    Ok(Trained {
        qn,
        dit,
        sigma: ds.sigma.context("dit/train_state.json: no sigma")?,
        norm: ds
            .normalization
            .context("dit/train_state.json: no normalization")?,
        window,
        base,
        _maps: (vq, vd),
    })
}

/// Where the embedded default weights live, relative to a checkout.
pub const DEFAULT: &str = "data/weights/small";

/// `dir` as given, except that the default path, when it is not under the working directory,
/// falls back to the checkout this binary was built from (so the demo runs from anywhere).
fn resolve(dir: &Path) -> std::path::PathBuf {
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(DEFAULT);
    if dir == Path::new(DEFAULT) && !dir.exists() && built.exists() {
        built
    } else {
        dir.to_path_buf()
    }
}

/// The trained pair at `dir`, or `None` (said on stderr, naming `node`) when there is none.
pub fn load_if_present(dir: &Path, node: &str) -> Result<Option<Trained>> {
    let dir = &resolve(dir);
    if dir.join("dit").exists() && dir.join("qn").exists() {
        Ok(Some(load(dir)?))
    } else {
        eprintln!(
            "{node}: no trained weights at {} (run `stablehand train` or `stablehand run graph/train.yaml`)",
            dir.display()
        );
        Ok(None)
    }
}
