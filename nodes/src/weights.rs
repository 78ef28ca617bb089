//! Loading a trained pair (`qn/`, `dit/` checkpoints as written by `stablehand train`).

use crate::checkpoint::{load_weights, read_state};
use anyhow::{Context, Result};
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_nets::infer::Pipeline;
use stablehand_nets::layers::frozen;
use stablehand_nets::normalization::Normalization;
use stablehand_nets::train::{DenoiserCheckpoint, TrainState};
use stablehand_nets::{Denoiser, QualityNet, QualityNetConfig};
use stablehand_quality::Sigma;
use std::path::Path;

pub struct Trained {
    pub qn: QualityNet,
    pub dit: Denoiser,
    /// The bandwidth q̂ = exp(−ê/σ) is computed with: the calibrated one (`calibration.json`,
    /// written by the calibrate node) when present, else `sigma_hat`.
    pub sigma: Sigma,
    /// The paper's deployment σ̂ = p80(ê)/ln 10 (eq. deploy_sigma), recorded at training.
    pub sigma_hat: Sigma,
    pub norm: Normalization,
    pub window: usize,
    pub base: Option<BaseConfig>,
}

impl Trained {
    /// The inference pipeline of these weights: `steps` ODE steps (0: quality only), noise
    /// scaled by `temperature` (0: start at the observation), no gap bridging.
    pub fn pipeline(&self, steps: usize, temperature: f64) -> Pipeline<'_> {
        Pipeline {
            qn: &self.qn,
            dit: &self.dit,
            sigma: self.sigma,
            norm: &self.norm,
            window: self.window,
            base: self.base,
            steps,
            temperature,
            stage: stablehand_nets::output_stage::OutputStage::OFF,
            device: Device::Cpu,
        }
    }
}

pub fn load(dir: &Path) -> Result<Trained> {
    let dev = Device::Cpu;
    let qs: TrainState<QualityNetConfig> = read_state(&dir.join("qn"))?;
    let ds: TrainState<DenoiserCheckpoint> = read_state(&dir.join("dit"))?;
    let (qcfg, dcfg, window, base) = (
        qs.config,
        ds.config.denoiser,
        ds.config.window,
        ds.config.translation_base,
    );
    // The checkpoints are checked and loaded into the networks' variables (every name and
    // shape), then the networks are built on frozen copies: inference-only, so the gemm reads
    // their weights in place (`layers::frozen`).
    let (vq, vd) = (VarMap::new(), VarMap::new());
    QualityNet::new(&qcfg, VarBuilder::from_varmap(&vq, DType::F32, &dev))?;
    Denoiser::new(&dcfg, VarBuilder::from_varmap(&vd, DType::F32, &dev))?;
    load_weights(&dir.join("qn"), &vq)?;
    load_weights(&dir.join("dit"), &vd)?;
    let qn = QualityNet::new(&qcfg, frozen(&vq, &dev)?)?;
    let dit = Denoiser::new(&dcfg, frozen(&vd, &dev)?)?;
    let sigma_hat = ds.sigma.context("dit/train_state.json: no sigma")?;
    let sigma = deployed_sigma(dir, sigma_hat)?;
    Ok(Trained {
        qn,
        dit,
        sigma,
        sigma_hat,
        norm: ds
            .normalization
            .context("dit/train_state.json: no normalization")?,
        window,
        base,
    })
}

/// `calibration.json` beside the checkpoints: the deployment bandwidth chosen on a calibration
/// set (see the calibrate node), with the sweep that chose it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    pub sigma: Sigma,
    /// The σ̂ of the weights it was made for.
    pub sigma_hat: Sigma,
    /// `sigma.wrist_mm / sigma_hat.wrist_mm`.
    pub wrist_scale: f64,
    pub selected_by: String,
    /// The calibration clips' ids.
    pub clips: Vec<String>,
    pub sweep: Vec<SweepPoint>,
}

/// One bandwidth of the calibration sweep, scored under the paper protocol.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct SweepPoint {
    pub wrist_scale: f64,
    pub sigma_wrist_mm: f64,
    pub pa_mpjpe_mm: Option<f64>,
    pub w_mpjpe_mm: Option<f64>,
    pub wa_mpjpe_mm: Option<f64>,
    pub accel_err_m_s2: Option<f64>,
}

pub const CALIBRATION: &str = "calibration.json";

/// The calibration beside the weights at `dir`, if there is one.
pub fn read_calibration(dir: &Path) -> Result<Option<Calibration>> {
    let path = dir.join(CALIBRATION);
    if !path.exists() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let c: Calibration = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a calibration", path.display()))?;
    if !(c.sigma.wrist_mm > 0.0 && c.sigma.fingers_mm > 0.0) {
        anyhow::bail!(
            "{}: sigma must be positive, got {:?}",
            path.display(),
            c.sigma
        );
    }
    Ok(Some(c))
}

/// The bandwidth to deploy the weights at `dir` (σ̂ = `sigma_hat`) with: their calibration's, or
/// σ̂ when there is none. A calibration made for other weights (another σ̂: retrained since) is
/// refused rather than applied.
fn deployed_sigma(dir: &Path, sigma_hat: Sigma) -> Result<Sigma> {
    match read_calibration(dir)? {
        None => Ok(sigma_hat),
        Some(c) if c.sigma_hat == sigma_hat => Ok(c.sigma),
        Some(c) => anyhow::bail!(
            "{}: made for weights with σ̂ {:?}, these have {:?} (retrained since?); rerun \
             graph/calibrate.yaml or delete it",
            dir.join(CALIBRATION).display(),
            c.sigma_hat,
            sigma_hat
        ),
    }
}

/// Where the embedded default weights live, relative to a checkout.
pub const DEFAULT: &str = "data/weights/small";

/// `dir` as given, except that the default path, when it is not under the working directory,
/// falls back to the checkout this binary was built from (so the demo runs from anywhere).
pub fn resolve(dir: &Path) -> std::path::PathBuf {
    let built = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(DEFAULT);
    if dir == Path::new(DEFAULT) && !dir.exists() && built.exists() {
        built
    } else {
        dir.to_path_buf()
    }
}

/// `--weights`: a trained pair's directory (`qn/`, `dit/`), or `none` for a graph that runs
/// the baselines only (the quality node then emits the detection mask as q, the sampler's
/// method gets an empty outcome per clip). A directory named `none` is `./none`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WeightsArg {
    None,
    Dir(std::path::PathBuf),
}

impl std::str::FromStr for WeightsArg {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(if s == "none" {
            Self::None
        } else {
            Self::Dir(s.into())
        })
    }
}

impl std::fmt::Display for WeightsArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::None => f.write_str("none"),
            Self::Dir(d) => write!(f, "{}", d.display()),
        }
    }
}

impl WeightsArg {
    /// The directory, resolved ([`resolve`]) and checked to hold a trained pair; `None` for
    /// `none`. A missing or incomplete directory is an error naming the path: a wrong path must
    /// fail the run, not turn it into a baseline-only run that reports success.
    pub fn checked(&self) -> Result<Option<std::path::PathBuf>> {
        let Self::Dir(dir) = self else {
            return Ok(None);
        };
        let dir = resolve(dir);
        if !dir.is_dir() {
            anyhow::bail!(
                "--weights {}: no such directory (a trained pair is a directory with qn/ and dit/, \
                 as `stablehand train` writes; `--weights none` runs the baselines only)",
                dir.display()
            );
        }
        for part in ["qn", "dit"] {
            let state = dir.join(part).join("train_state.json");
            if !state.is_file() {
                anyhow::bail!(
                    "--weights {}: {} is missing (not a trained pair, or an unfinished training run)",
                    dir.display(),
                    state.display()
                );
            }
        }
        Ok(Some(dir))
    }

    /// The trained pair, or `None` for `none` (said on stderr, naming `node`).
    pub fn open(&self, node: &str) -> Result<Option<Trained>> {
        match self.checked()? {
            Some(dir) => {
                Ok(Some(load(&dir).with_context(|| {
                    format!("loading the weights at {}", dir.display())
                })?))
            }
            None => {
                eprintln!("{node}: --weights none: no networks, the baselines' inputs only");
                Ok(None)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_calibration_applies_only_to_the_weights_it_was_made_for() {
        let dir = std::env::temp_dir().join(format!("sh-calibration-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let hat = Sigma {
            wrist_mm: 40.0,
            fingers_mm: 2.0,
        };
        assert_eq!(deployed_sigma(&dir, hat).unwrap(), hat, "none: σ̂");
        let cal = Calibration {
            sigma: Sigma {
                wrist_mm: 120.0,
                ..hat
            },
            sigma_hat: hat,
            wrist_scale: 3.0,
            selected_by: "test".into(),
            clips: vec![],
            sweep: vec![],
        };
        std::fs::write(dir.join(CALIBRATION), serde_json::to_vec(&cal).unwrap()).unwrap();
        assert_eq!(deployed_sigma(&dir, hat).unwrap(), cal.sigma);
        let other = Sigma {
            wrist_mm: 41.0,
            ..hat
        };
        let err = deployed_sigma(&dir, other).unwrap_err().to_string();
        assert!(
            err.contains(CALIBRATION) && err.contains("retrained"),
            "{err}"
        );
        std::fs::write(dir.join(CALIBRATION), b"{\"sigma\": 1}").unwrap();
        let err = deployed_sigma(&dir, hat).unwrap_err().to_string();
        assert!(err.contains("not a calibration"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
