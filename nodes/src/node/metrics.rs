//! `metrics`: scores every method against the GT carried by the world stream, per clip and
//! hand, under every protocol; at the end of the stream writes `metrics.json` and `report.md`.
//! Input `world` carries the GT; `q` (optional) the quality stream, measured against the true
//! errors (`quality_eval`: ρ(q̂, q), deciles, figures), with the estimator's confidence from
//! `obs` (optional) beside it; every other input is one method's motion, named by the input.
//! Each clip's scores go to the node's ledger as they are made, so a new start of the run
//! (after a failure, or a resumed run) reports every clip once (`stablehand_graph::ledger`).

use super::Skipped;
use super::convert::{
    add_confidence, optional_input, prediction, take_observations, world_clip_of_world_rows,
};
use crate::eval::{ClipScores, MethodResult, MethodScores};
use crate::quality_eval::ClipSamples;
use crate::report::{metrics_json, report};
use anyhow::{Context, Result, bail};
use stablehand_data::store::{Staging, Store};
use stablehand_graph::node::{NodeContext, Receiver};
use stablehand_graph::shard::Shard;
use stablehand_schemas::rows::{MotionRow, QualityRow, WorldObservation};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

/// The metrics sink: scores every method input against the ground truth under three protocols
/// (without ground truth, reports what the run produced) and writes metrics.json, report.md and
/// the figures.
#[derive(clap::Parser)]
pub struct Args {
    /// Where `metrics.json` and `report.md` go: a directory, or an object-store prefix
    /// (`s3://bucket/relabel`: written locally, put there at the end).
    #[arg(long, value_name = "DIR|URL", default_value = "out/demo")]
    out: PathBuf,
    /// Frame rate of the clips (for AccEr).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// A line under the report's title (say what the data is).
    #[arg(long, default_value = "")]
    note: String,
}

/// One clip's scores of every method, as the ledger keeps them.
#[derive(serde::Serialize, serde::Deserialize)]
struct Scored {
    methods: BTreeMap<String, ClipScores>,
    /// The quality stream's samples against the true errors (with a `q` input).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quality: Option<ClipSamples>,
    /// Left-wrist paths of the first clip (for the trajectory figure).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    paths: Option<Vec<(String, Vec<[f64; 2]>)>>,
    /// The quality stream's q̂ per channel summed over observed frames (with a `q` input), for
    /// the report without ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    q_sums: Option<crate::motion_report::QualitySums>,
}

/// Where a method's rows go in the report, first to last: the method, the no-learning pipeline
/// it has to beat, the sampler trusting every observation, the paper's baselines, the ablations
/// (the sampler's other methods), the rest.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Row {
    Method,
    NoLearning,
    TrustAll,
    Baseline,
    Ablation,
    Other,
}

impl Row {
    fn of(name: &str) -> Self {
        use super::sampler::{Method, TRUST_ALL};
        match Method::named(name) {
            Some(Method::Stablehand) => Self::Method,
            Some(_) => Self::Ablation,
            None if name == super::baseline::NO_LEARNING => Self::NoLearning,
            None if name == TRUST_ALL => Self::TrustAll,
            None if name.starts_with(super::baseline::SLAM_PROJECTION) => Self::Baseline,
            None => Self::Other,
        }
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut world = ctx.input("world")?;
    let (mut q_in, mut obs_in) = (
        optional_input(&mut ctx, "q")?,
        optional_input(&mut ctx, "obs")?,
    );
    let mut names = ctx.input_names();
    names.sort_by_key(|n| (Row::of(n), n.clone()));
    let mut methods = names
        .iter()
        .map(|n| Ok((n.clone(), ctx.input(n)?, MethodScores::default())))
        .collect::<Result<Vec<_>>>()?;
    let mut skipped = Skipped::default();
    // Clips finished by an earlier start of this run (after a failure, or a resumed run) come
    // from the ledger; this start scores the rest and records each as it goes.
    let ledger = stablehand_graph::ledger::Ledger::from_env();
    let mut done: Vec<(String, Scored)> = ledger.as_ref().map(|l| l.entries()).unwrap_or_default();
    let kept = done.len();
    // A shard of a sharded run writes its own metrics beside the others'.
    let target = Shard::from_env()
        .map_err(|e| anyhow::anyhow!("metrics: {e}"))?
        .dir(&a.out);
    // Written here, put into an object store at the end (`--out s3://…`).
    let staging = Staging::new(Store::open_path(&target)?)
        .with_context(|| format!("creating {}", target.display()))?;
    staging.fetch(STATUS_FILE)?;
    let out = staging.dir().to_path_buf();
    let status = out.join(STATUS_FILE);
    restore_status(&status, &done)?;
    while let Some((clip, rows)) = world.next_clip_rows::<WorldObservation>()? {
        let obs_rows = take_observations(&mut obs_in, &clip)?;
        let w = match world_clip_of_world_rows(&clip, &rows) {
            Ok(mut w) => {
                add_confidence(&mut w, obs_rows.as_deref());
                w
            }
            Err(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        };
        let scored = score_clip(
            &clip,
            &w,
            q_in.as_mut(),
            &mut methods,
            done.is_empty(),
            a.fps,
        )?;
        if done.iter().any(|(c, _)| *c == clip) {
            continue; // a clip sent again: scored once
        }
        if let Some(l) = &ledger {
            l.commit(&clip, &scored)?;
        }
        append_status(&status, &status_line(&clip, done.len() + 1, &scored)?)?;
        done.push((clip, scored));
    }
    if kept > 0 {
        eprintln!(
            "{}: {kept} clip(s) scored by an earlier start of this run",
            ctx.id()
        );
    }
    let clips = done.len();
    let paths = done
        .first()
        .and_then(|(_, s)| s.paths.clone())
        .unwrap_or_default();
    let samples: Vec<&ClipSamples> = done
        .iter()
        .filter_map(|(_, s)| s.quality.as_ref())
        .collect();
    let quality =
        (!samples.is_empty()).then(|| crate::quality_eval::channels(samples.iter().copied()));
    for (_, s) in &done {
        for (name, _, scores) in &mut methods {
            if let Some(c) = s.methods.get(name) {
                scores.push(c.clone());
            }
        }
    }
    // Its own staged files only: a recording beside the report is the record node's (which
    // sweeps its own when it starts), and sweeping it here lost a live one under load.
    stablehand_data::remove_stale_temps_of(&out, |name| !name.ends_with(".mcap"));
    // Data without ground truth (your own video or landmarks): what the run produced, not
    // empty metric tables.
    let no_gt = clips > 0 && methods.iter().all(|(_, _, s)| s.motion.with_gt == 0);
    let table = if no_gt {
        let produced: Vec<(String, crate::motion_report::Motion)> = methods
            .iter()
            .map(|(n, _, s)| (n.clone(), s.motion))
            .collect();
        write_produced(&out, &a.note, &produced, &done, &paths)?
    } else {
        let results: Vec<_> = methods
            .iter()
            .map(|(n, _, s)| MethodResult::new(n, s))
            .collect();
        write_scored(&out, &a.note, &results, quality.as_deref(), &paths, clips)?
    };
    staging.publish()?;
    println!("{table}");
    let what = match no_gt {
        true => "no ground truth: wrote what the run produced to",
        false => "wrote",
    };
    eprintln!(
        "{}: {what} {}/metrics.json and report.md",
        ctx.id(),
        staging.location()
    );
    Ok(skipped.exit(ctx.id()))
}

/// The report of data without ground truth (your own video or landmarks): what the run
/// produced, not empty metric tables. Returns the Markdown table.
fn write_produced(
    out: &std::path::Path,
    note: &str,
    produced: &[(String, crate::motion_report::Motion)],
    done: &[(String, Scored)],
    paths: &[(String, Vec<[f64; 2]>)],
) -> Result<String> {
    let mut sums: Option<crate::motion_report::QualitySums> = None;
    for q in done.iter().filter_map(|(_, s)| s.q_sums.as_ref()) {
        let acc = sums.get_or_insert([(0.0, 0); 4]);
        for (a, b) in acc.iter_mut().zip(q) {
            a.0 += b.0;
            a.1 += b.1;
        }
    }
    let doc = crate::motion_report::json(note, produced, sums.as_ref());
    stablehand_data::write_atomic(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let title = format!("stablehand — {} clip(s)", done.len());
    let table = crate::motion_report::markdown(&title, note, produced, sums.as_ref());
    stablehand_data::write_atomic(&out.join("report.md"), table.as_bytes())?;
    let fig = crate::plot::paths("Left wrist, first clip, top-down (the world's x, y)", paths);
    crate::plot::write_figure(out, "trajectory", &fig)?;
    Ok(table)
}

/// The report of an evaluation with ground truth: `metrics.json`, `report.md` (with the
/// quality network's section where there is one) and the figures. Returns the Markdown table.
fn write_scored(
    out: &std::path::Path,
    note: &str,
    results: &[MethodResult],
    quality: Option<&[crate::quality_eval::Channel]>,
    paths: &[(String, Vec<[f64; 2]>)],
    clips: usize,
) -> Result<String> {
    let mut doc = metrics_json(results, note);
    if let Some(q) = quality {
        doc["quality_network"] = serde_json::json!({ "channels": q });
    }
    stablehand_data::write_atomic(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(&doc)?.as_bytes(),
    )?;
    let mut table = report(&format!("stablehand — {clips} clip(s)"), note, results);
    if let Some(q) = quality {
        table.push('\n');
        table.push_str(&crate::quality_eval::markdown(q));
        for (name, svg) in crate::quality_eval::figures(q) {
            crate::plot::write_figure(out, name, &svg)?;
        }
    }
    stablehand_data::write_atomic(&out.join("report.md"), table.as_bytes())?;
    write_figures(out, results, paths)?;
    Ok(table)
}

/// One clip's scores of every method (each method input's rows for it taken), its quality
/// samples (with a `q` input), and for the `first` clip the left-wrist paths of the figure.
fn score_clip(
    clip: &str,
    w: &stablehand_nets::clip::WorldClip,
    q_in: Option<&mut Receiver>,
    methods: &mut [(String, Receiver, MethodScores)],
    first: bool,
    fps: f64,
) -> Result<Scored> {
    let (quality, q_sums, q_frames) = match q_in {
        Some(i) => {
            let q = i.take_clip_rows::<QualityRow>(clip)?.unwrap_or_default();
            (
                Some(ClipSamples::new(w, &q)),
                Some(quality_sums(w, &q)),
                Some(per_frame(w.frames(), &q)),
            )
        }
        None => (None, None, None),
    };
    // The first clip's left-wrist paths (top-down x, y) for the trajectory figure, the
    // ground truth's where the clip has it.
    let gt_path: Vec<[f64; 2]> =
        w.gt.iter()
            .zip(&w.gt_valid)
            .filter(|(_, v)| v[0])
            .map(|(g, _)| [g[0].0[0], g[0].0[1]])
            .collect();
    let mut scored = Scored {
        quality,
        q_sums,
        methods: BTreeMap::new(),
        paths: first.then(|| {
            (!gt_path.is_empty())
                .then(|| ("GT".to_string(), gt_path))
                .into_iter()
                .collect()
        }),
    };
    for (name, input, _) in methods.iter_mut() {
        let rows = input.take_clip_rows::<MotionRow>(clip)?.unwrap_or_default();
        // One name per method in metrics, the report and the Parquet dataset (which files
        // a method under its rows' name): the input must be named after it.
        if let Some(r) = rows.iter().find(|r| r.method != *name) {
            bail!(
                "input '{name}' carries the motion of method '{}' (clip {clip}): name the \
                 input after the method, as the Parquet dataset files it",
                r.method
            );
        }
        let pred = prediction(&rows, w.frames());
        if let Some(paths) = &mut scored.paths {
            let p = pred
                .iter()
                .flat_map(|p| p[0].map(|h| [h.0[0], h.0[1]]))
                .collect();
            paths.push((name.clone(), p));
        }
        scored.methods.insert(
            name.clone(),
            ClipScores::new(w, &pred, q_frames.as_deref(), fps),
        );
    }
    Ok(scored)
}

/// q̂ per frame and channel from the quality stream's rows (NaN on a frame without one).
fn per_frame(frames: usize, q: &[QualityRow]) -> Vec<[f64; 4]> {
    let mut out = vec![[f64::NAN; 4]; frames];
    for r in q {
        if let Some(f) = out.get_mut(r.frame as usize) {
            *f = r.quality.map(f64::from);
        }
    }
    out
}

/// q̂ per channel summed over the frames where its hand is observed.
fn quality_sums(
    w: &stablehand_nets::clip::WorldClip,
    q: &[QualityRow],
) -> crate::motion_report::QualitySums {
    let mut s = [(0.0, 0); 4];
    for r in q {
        let Some(d) = w.detected.get(r.frame as usize) else {
            continue;
        };
        for (c, acc) in s.iter_mut().enumerate() {
            if d[c / 2] {
                acc.0 += f64::from(r.quality[c]);
                acc.1 += 1;
            }
        }
    }
    s
}

/// Per-clip status rows beside `metrics.json`, one JSON line per clip as it is scored, for a
/// dashboard to follow a long run (`tail -f`, DuckDB's `read_json`): the clip, its ordinal in
/// this run, the time (Unix seconds), and each method's paper-protocol W-, PA-, WA-MPJPE (mm)
/// and acceleration error (m/s²).
pub const STATUS_FILE: &str = "clips.jsonl";

/// One status row (a JSON line).
fn status_line(clip: &str, n: usize, scored: &Scored) -> Result<String> {
    let at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let methods: serde_json::Map<String, serde_json::Value> = scored
        .methods
        .iter()
        .map(|(name, c)| Ok((name.clone(), summary(&serde_json::to_value(c)?))))
        .collect::<Result<_>>()?;
    let mut line = serde_json::to_string(&serde_json::json!({
        "clip": clip,
        "n": n,
        "unix_s": at,
        "methods": methods,
    }))?;
    line.push('\n');
    Ok(line)
}

fn append_status(path: &std::path::Path, line: &str) -> Result<()> {
    use std::io::Write;
    // One write of a whole line, appended: a reader never sees half of one.
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("metrics: {}", path.display()))?;
    f.write_all(line.as_bytes())?;
    Ok(())
}

/// At the start of a run, the status rows are exactly the clips already scored (an earlier
/// start's, from the ledger): their rows are kept, a row a kill lost is made again, a row whose
/// clip the ledger does not have (killed before its commit: it is scored again) is dropped. So
/// every clip has one row, however often the run starts again.
fn restore_status(path: &std::path::Path, done: &[(String, Scored)]) -> Result<()> {
    let old = std::fs::read_to_string(path).unwrap_or_default();
    let mut kept: BTreeMap<String, String> = BTreeMap::new();
    for line in old.lines() {
        let clip = serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .and_then(|v| v["clip"].as_str().map(str::to_string));
        if let Some(c) = clip {
            kept.entry(c).or_insert_with(|| format!("{line}\n"));
        }
    }
    let mut text = String::new();
    for (i, (clip, scored)) in done.iter().enumerate() {
        match kept.get(clip) {
            Some(line) => text += line,
            None => text += &status_line(clip, i + 1, scored)?,
        }
    }
    stablehand_data::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// One clip's paper-protocol scores of one method, both hands pooled: each metric's sum over
/// its count (from the clip's accumulators as the ledger keeps them).
fn summary(clip: &serde_json::Value) -> serde_json::Value {
    let hands = clip["per_protocol"][0]["hands"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let metrics = ["w_mpjpe_mm", "pa_mpjpe_mm", "wa_mpjpe_mm", "accel_err_m_s2"];
    let out: serde_json::Map<String, serde_json::Value> = metrics
        .iter()
        .map(|m| {
            let field = |k: &str| hands.iter().filter_map(|h| h[m][k].as_f64()).sum::<f64>();
            let (sum, count) = (field("sum"), field("count"));
            let mean = (count > 0.0).then(|| sum / count);
            (m.to_string(), serde_json::json!(mean))
        })
        .collect();
    out.into()
}

/// `bars` (paper protocol, per method), `stratified` (W-MPJPE by missing fraction) and
/// `trajectory` (the first clip's left wrist, GT vs every method), each as SVG and PNG.
fn write_figures(
    out: &std::path::Path,
    results: &[crate::eval::MethodResult],
    paths: &[(String, Vec<[f64; 2]>)],
) -> Result<()> {
    use crate::eval::MISSING_BINS;
    use crate::plot;
    let bars: Vec<(String, Vec<Option<f64>>)> = results
        .iter()
        .map(|r| {
            let s = &r.both[0];
            (
                r.name.clone(),
                vec![s.pa_mpjpe_mm, s.w_mpjpe_mm, s.wa_mpjpe_mm, s.mrrpe_mm],
            )
        })
        .collect();
    let fig = plot::bars(
        "Per-method errors (paper protocol)",
        &["PA-MPJPE", "W-MPJPE", "WA-MPJPE", "MRRPE"],
        &bars,
    );
    plot::write_figure(out, "bars", &fig)?;
    let bins: Vec<String> = MISSING_BINS
        .iter()
        .map(|(lo, hi)| format!("{:.0}–{:.0} %", lo * 100.0, hi.min(1.0) * 100.0))
        .collect();
    let lines: Vec<(String, Vec<Option<f64>>)> = results
        .iter()
        .map(|r| {
            (
                r.name.clone(),
                r.stratified[0].iter().map(|(v, _)| *v).collect(),
            )
        })
        .collect();
    let fig = plot::lines(
        "W-MPJPE by missing-hand fraction (paper Fig. 4a layout)",
        &bins,
        &lines,
        "W-MPJPE (mm)",
    );
    plot::write_figure(out, "stratified", &fig)?;
    let fig = plot::paths("Left wrist, first clip, top-down (x, y)", paths);
    plot::write_figure(out, "trajectory", &fig)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::Row;

    /// The report's rows: the method first, then the pipeline it has to beat, the sampler
    /// trusting every observation, the SLAM-projection baselines, the sampler's ablations, and
    /// whatever else a graph names, each group in name order.
    #[test]
    fn the_gain_is_stated_for_the_sampler_method_against_the_baseline_node_method() {
        // `eval::GAIN` names them as strings (the scoring is below the node table): the same.
        assert_eq!(
            crate::eval::GAIN,
            (
                super::super::sampler::Method::Stablehand.name(),
                super::super::baseline::NO_LEARNING
            )
        );
    }

    #[test]
    fn the_report_puts_the_method_and_its_yardsticks_first() {
        let mut names = [
            "zeta",
            "oracle_q",
            "slam_projection_interp",
            "trust_all",
            "binary_q",
            "no_learning",
            "slam_projection",
            "stablehand",
        ];
        names.sort_by_key(|n| (Row::of(n), *n));
        assert_eq!(
            names,
            [
                "stablehand",
                "no_learning",
                "trust_all",
                "slam_projection",
                "slam_projection_interp",
                "binary_q",
                "oracle_q",
                "zeta"
            ]
        );
    }
}
