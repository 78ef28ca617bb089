//! Loading a trained pair (`qn/`, `dit/` checkpoints as written by `stablehand train`).

use crate::checkpoint::{load_weights, read_state};
use anyhow::{Context, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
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
        _maps: (vq, vd),
    })
}

/// The trained pair at `dir`, or `None` (said on stderr, naming `node`) when there is none.
pub fn load_if_present(dir: &Path, node: &str) -> Result<Option<Trained>> {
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
