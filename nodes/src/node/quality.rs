//! `quality`: the quality network → ê, q̂ per frame (σ from the weights' `calibration.json`, else
//! the σ̂ recorded at training; δ overrides). Without weights it says so and emits the detection
//! mask as q (the binary-q ablation), ê = 0.

use super::Skipped;
use super::convert::world_clip_from_rows;
use crate::cmd::weights::{Trained, load_if_present};
use anyhow::Result;
use stablehand_graph::node::NodeContext;
use stablehand_nets::infer::Pipeline;
use stablehand_schemas::rows::{QualityRow, WorldObservation};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Parser)]
pub struct Args {
    /// Trained weights (`qn/`, `dit/` as written by `stablehand train`).
    #[arg(long, default_value = "data/weights/small")]
    weights: PathBuf,
}

pub fn pipeline(t: &Trained, steps: usize) -> Pipeline<'_> {
    Pipeline {
        qn: &t.qn,
        dit: &t.dit,
        sigma: t.sigma,
        norm: &t.norm,
        window: t.window,
        base: t.base,
        steps,
        temperature: 1.0,
        device: candle_core::Device::Cpu,
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("world")?;
    let mut out = ctx.output("q")?;
    let trained = load_if_present(&a.weights, ctx.id())?;
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = input.next_clip_rows::<WorldObservation>()? {
        let w = match world_clip_from_rows(&clip, &rows) {
            Ok(w) => w,
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        let (errors, quality) = match &trained {
            Some(t) => pipeline(t, 0).quality(&w)?,
            None => (
                vec![[0.0; 4]; w.frames()],
                w.detected
                    .iter()
                    .map(|d| [d[0], d[0], d[1], d[1]].map(|x| f64::from(u8::from(x))))
                    .collect(),
            ),
        };
        let rows: Vec<QualityRow> = (0..w.frames())
            .map(|t| QualityRow {
                clip_id: clip.clone(),
                frame: t as u32,
                error_mm: errors[t].map(|x| x as f32),
                quality: quality[t].map(|x| x as f32),
            })
            .collect();
        out.send_rows(&rows)?;
        out.end_clip(&clip)?;
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
