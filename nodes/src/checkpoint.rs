//! Training checkpoints on disk: `model.safetensors` (parameters), `optim.safetensors` (AdamW
//! moments) and `train_state.json` (step, seed, configs, normalisation, σ). A checkpoint is
//! written into a temporary sibling directory and renamed into place, so a crash never leaves a
//! half-written one.

use anyhow::{Context, Result};
use candle_core::Device;
use candle_nn::VarMap;
use serde::Serialize;
use serde::de::DeserializeOwned;
use stablehand_nets::train::{AdamW, TrainState, load_params, param_tensors};
use std::path::Path;

pub fn save<C: Serialize>(
    dir: &Path,
    params: &VarMap,
    opt: &AdamW,
    state: &TrainState<C>,
) -> Result<()> {
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    stablehand_data::remove_stale_temps(parent);
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    candle_core::safetensors::save(&param_tensors(params)?, tmp.join("model.safetensors"))?;
    candle_core::safetensors::save(&opt.state_tensors(), tmp.join("optim.safetensors"))?;
    std::fs::write(
        tmp.join("train_state.json"),
        serde_json::to_string_pretty(state)?,
    )?;
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("replacing {}", dir.display()))?;
    }
    std::fs::rename(&tmp, dir)
        .with_context(|| format!("moving checkpoint into {}", dir.display()))?;
    Ok(())
}

/// Read only `train_state.json` (to learn the configuration before building the model); an
/// unreadable one is an error naming the file and the field.
pub fn read_state<C: DeserializeOwned>(dir: &Path) -> Result<TrainState<C>> {
    let state_path = dir.join("train_state.json");
    let text = std::fs::read_to_string(&state_path)
        .with_context(|| format!("reading {}", state_path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a train state", state_path.display()))
}

/// Load parameters only (inference; `optim.safetensors` need not exist).
pub fn load_weights(dir: &Path, params: &VarMap) -> Result<()> {
    let model = dir.join("model.safetensors");
    let tensors = candle_core::safetensors::load(&model, &Device::Cpu)
        .with_context(|| format!("reading {}", model.display()))?;
    load_params(params, &tensors).with_context(|| model.display().to_string())?;
    Ok(())
}

/// Load into an already-built model and optimiser; returns the JSON state.
pub fn load<C: DeserializeOwned>(
    dir: &Path,
    params: &VarMap,
    opt: &mut AdamW,
) -> Result<TrainState<C>> {
    let state = read_state(dir)?;
    load_weights(dir, params)?;
    let optim = dir.join("optim.safetensors");
    let moments = candle_core::safetensors::load(&optim, &Device::Cpu)
        .with_context(|| format!("reading {}", optim.display()))?;
    opt.load_state_tensors(&moments, state.step)
        .with_context(|| optim.display().to_string())?;
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;
    use candle_nn::VarBuilder;
    use stablehand_nets::train::OptimConfig;
    use stablehand_nets::{QualityNet, QualityNetConfig};

    fn net() -> (VarMap, QualityNet, AdamW) {
        let vm = VarMap::new();
        let cfg = QualityNetConfig {
            hidden: 16,
            layers: 1,
            heads: 2,
            ffn: 32,
            head_hidden: 8,
            ..QualityNetConfig::small()
        };
        let qn =
            QualityNet::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        let opt = AdamW::new(&vm, OptimConfig::paper(10)).unwrap();
        (vm, qn, opt)
    }

    fn flat(vm: &VarMap) -> Vec<(String, Vec<f32>)> {
        let mut v: Vec<_> = param_tensors(vm)
            .unwrap()
            .into_iter()
            .map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1().unwrap()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    #[test]
    fn save_then_load_is_exact() {
        let (vm, _qn, mut opt) = net();
        // Give the optimiser non-trivial moments.
        let loss = vm
            .all_vars()
            .iter()
            .map(|v| v.as_tensor().sqr().unwrap().sum_all().unwrap())
            .reduce(|a, b| (a + b).unwrap())
            .unwrap();
        opt.step(&vm, &loss.backward().unwrap()).unwrap();
        let dir = std::env::temp_dir()
            .join(format!("sh-ckpt-{}", std::process::id()))
            .join("step-1");
        let state = TrainState {
            step: opt.step,
            seed: 42,
            config: QualityNetConfig::small(),
            optim: opt.cfg.clone(),
            normalization: None,
            sigma: None,
        };
        save(&dir, &vm, &opt, &state).unwrap();
        let (vm2, _qn2, mut opt2) = net();
        let back = load(&dir, &vm2, &mut opt2).unwrap();
        assert_eq!(back, state);
        assert_eq!(flat(&vm2), flat(&vm));
        assert_eq!(opt2.step, 1);
        for (k, t) in opt.state_tensors() {
            let u = &opt2.state_tensors()[&k];
            assert_eq!(
                t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                u.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                "{k}"
            );
        }
        std::fs::remove_dir_all(dir.parent().unwrap()).unwrap();
    }

    #[test]
    fn missing_files_are_named() {
        let (vm, _qn, mut opt) = net();
        let err =
            load::<QualityNetConfig>(Path::new("/nonexistent/ckpt"), &vm, &mut opt).unwrap_err();
        assert!(format!("{err:#}").contains("train_state.json"));
    }

    /// The embedded denoiser's `train_state.json` reads as its typed configuration; one from
    /// before the translation base reads with none; one without its window, or with a field
    /// no version wrote, is an error that names the field.
    #[test]
    fn a_denoiser_state_reads_by_its_fields() {
        use stablehand_nets::flow::PathStart;
        use stablehand_nets::train::DenoiserCheckpoint;
        let embedded = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/weights/small/dit");
        let state: TrainState<DenoiserCheckpoint> = read_state(&embedded).unwrap();
        assert!(state.config.window > 0 && state.config.translation_base.is_some());
        let doc: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(embedded.join("train_state.json")).unwrap(),
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("sh-ckpt-old-{}", std::process::id()));
        let read = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut d = doc.clone();
            edit(&mut d);
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join("train_state.json"), d.to_string()).unwrap();
            read_state::<DenoiserCheckpoint>(&dir).map_err(|e| format!("{e:#}"))
        };
        let old = read(&|d| {
            d["config"]
                .as_object_mut()
                .unwrap()
                .remove("translation_base");
        })
        .unwrap();
        assert_eq!(old.config.translation_base, None);
        assert_eq!(old.config.window, state.config.window);
        // Before the training start and 𝒜's share were recorded: the paper's, and a paper-trained
        // state writes neither (so older builds read it).
        assert_eq!(state.config.path_start, PathStart::Clean);
        assert_eq!(state.config.augment, 1.0);
        let written = serde_json::to_value(&state.config).unwrap();
        assert!(written.get("path_start").is_none() && written.get("augment").is_none());
        let new = read(&|d| {
            d["config"]["path_start"] = "observation".into();
            d["config"]["augment"] = 0.0.into();
        })
        .unwrap();
        assert_eq!(new.config.path_start, PathStart::Observation);
        assert_eq!(new.config.augment, 0.0);
        let err = read(&|d| {
            d["config"].as_object_mut().unwrap().remove("window");
        })
        .unwrap_err();
        assert!(err.contains("missing field `window`"), "{err}");
        let err = read(&|d| d["config"]["windows"] = 64.into()).unwrap_err();
        assert!(err.contains("unknown field `windows`"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
