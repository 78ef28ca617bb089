//! `stablehand metrics`: score one hand of one clip from a JSON case file, for scripting and for
//! cross-checking against other tools.

use anyhow::{Context, Result, bail};
use serde_json::Value;
use stablehand_geometry::Vec3;
use stablehand_metrics::{Protocol, Track, evaluate_hand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
#[command(
    after_help = "case.json: {\"pred_joints_mm\": [T][J][3], \"gt_joints_mm\": [T][J][3], \
\"valid\": [T] (bools), \"fps\": 30 (optional)}\n\nPrints {\"protocol\", \"pa_mpjpe_mm\", \"w_mpjpe_mm\", \
\"wa_mpjpe_mm\", \"accel_err_m_s2\", \"n_frames_scored\"}; a metric the protocol leaves undefined \
for this mask is null."
)]
pub struct Args {
    /// paper, release or hawor (shared/specs/metrics.md).
    #[arg(long)]
    pub protocol: Protocol,
    /// The case file.
    #[arg(long)]
    pub input: PathBuf,
}

/// `[T][J][3]` numbers → (flattened joints in metres, T, J), with errors naming the element.
fn joints(v: &Value, field: &str) -> Result<(Vec<Vec3>, usize, usize)> {
    let frames = v
        .as_array()
        .with_context(|| format!("{field}: expected an array of frames"))?;
    let mut out = Vec::new();
    let mut j = None;
    for (t, frame) in frames.iter().enumerate() {
        let row = frame
            .as_array()
            .with_context(|| format!("{field}[{t}]: expected an array of joints"))?;
        match j {
            None => j = Some(row.len()),
            Some(n) if n != row.len() => bail!(
                "{field}[{t}]: ragged array: {} joints, frame 0 has {n}",
                row.len()
            ),
            _ => {}
        }
        for (k, p) in row.iter().enumerate() {
            let xyz = p.as_array().filter(|a| a.len() == 3);
            let xyz = xyz.with_context(|| format!("{field}[{t}][{k}]: expected 3 numbers"))?;
            let mut c = [0.0; 3];
            for (i, x) in xyz.iter().enumerate() {
                c[i] = x.as_f64().filter(|x| x.is_finite()).with_context(|| {
                    format!("{field}[{t}][{k}][{i}]: not a finite number ({x})")
                })?;
            }
            out.push(Vec3::from(c) / 1000.0);
        }
    }
    Ok((out, frames.len(), j.unwrap_or(0)))
}

pub fn run(a: Args) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&a.input)
        .with_context(|| format!("reading {}", a.input.display()))?;
    let case: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", a.input.display()))?;
    let field = |k: &str| case.get(k).with_context(|| format!("{k}: missing"));
    let (pred, tp, jp) = joints(field("pred_joints_mm")?, "pred_joints_mm")?;
    let (gt, tg, jg) = joints(field("gt_joints_mm")?, "gt_joints_mm")?;
    let valid: Vec<bool> = field("valid")?
        .as_array()
        .context("valid: expected an array of bools")?
        .iter()
        .enumerate()
        .map(|(t, v)| match v {
            Value::Bool(b) => Ok(*b),
            Value::Number(n) if n.as_f64() == Some(0.0) || n.as_f64() == Some(1.0) => {
                Ok(n.as_f64() == Some(1.0))
            }
            other => bail!("valid[{t}]: expected a bool, got {other}"),
        })
        .collect::<Result<_>>()?;
    let fps = match case.get("fps") {
        None => 30.0,
        Some(v) => v
            .as_f64()
            .filter(|f| *f > 0.0 && f.is_finite())
            .with_context(|| format!("fps: expected a positive number, got {v}"))?,
    };
    if tg != tp {
        bail!("gt_joints_mm: {tg} frames but pred_joints_mm has {tp}");
    }
    if jg != jp {
        bail!("gt_joints_mm: {jg} joints per frame but pred_joints_mm has {jp}");
    }
    if valid.len() != tp {
        bail!(
            "valid: {} entries but the joint arrays have {tp} frames",
            valid.len()
        );
    }
    if jp < 3 {
        bail!("pred_joints_mm: {jp} joints per frame; alignment needs at least 3");
    }
    let need = a.protocol.min_frames();
    if tp < need {
        bail!(
            "valid: {tp} frames; protocol {} needs at least {need}",
            a.protocol.name()
        );
    }
    let track = Track {
        pred: &pred,
        gt: &gt,
        valid: &valid,
        joints: jp,
        transl: None,
    };
    let m = evaluate_hand(a.protocol, &track, fps);
    let mean = |f: fn(&stablehand_metrics::HandMetrics) -> &stablehand_metrics::Stat| {
        m.as_ref().and_then(|h| f(h).mean())
    };
    let out = serde_json::json!({
        "protocol": a.protocol.name(),
        "pa_mpjpe_mm": mean(|h| &h.pa_mpjpe_mm),
        "w_mpjpe_mm": mean(|h| &h.w_mpjpe_mm),
        "wa_mpjpe_mm": mean(|h| &h.wa_mpjpe_mm),
        "accel_err_m_s2": mean(|h| &h.accel_err_m_s2),
        "n_frames_scored": m.map_or(0, |h| h.n_frames),
    });
    println!("{out}");
    Ok(ExitCode::SUCCESS)
}
