//! `stablehand model`: facts about the networks.

use crate::training::Preset;
use anyhow::Result;
use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use stablehand_nets::train::count_params;
use stablehand_nets::{Denoiser, QualityNet};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(clap::Subcommand)]
pub enum What {
    /// Parameter counts and configuration of a preset, counted from the built VarMaps.
    Info {
        #[arg(long, value_enum, default_value_t = Preset::Paper)]
        preset: Preset,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(a: Args) -> Result<ExitCode> {
    let What::Info { preset, json } = a.what;
    let (dcfg, qcfg) = preset.configs();
    let count = |build: &dyn Fn(VarBuilder) -> candle_core::Result<()>| -> Result<usize> {
        let vm = VarMap::new();
        build(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
        Ok(count_params(&vm))
    };
    let dit = count(&|vb| Denoiser::new(&dcfg, vb).map(|_| ()))?;
    let qn = count(&|vb| QualityNet::new(&qcfg, vb).map(|_| ()))?;
    if json {
        println!(
            "{}",
            serde_json::json!({"preset": preset, "dit_params": dit, "qn_params": qn, "dit": dcfg, "qn": qcfg})
        );
    } else {
        println!("preset {preset}");
        println!(
            "  denoiser (DiT)   {dit:>12} parameters  ({} blocks, width {}, {} heads)",
            dcfg.depth, dcfg.hidden, dcfg.heads
        );
        println!(
            "  quality network  {qn:>12} parameters  ({} layers, width {}, {} heads)",
            qcfg.layers, qcfg.hidden, qcfg.heads
        );
    }
    Ok(ExitCode::SUCCESS)
}
