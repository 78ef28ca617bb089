//! `parquet`: the motion dataset — one Parquet file per clip × method directory (or object, in an
//! object store: `--out s3://…`), one row per
//! frame × hand (world-space state, 16 joints, quality, method and run ids), each file written
//! atomically and synced; a clip already on disk is skipped, so a re-run adds no duplicates. A
//! clip goes to the node's ledger (`stablehand_graph::ledger`) only once every method's file of
//! it is on disk: a write that fails (after a few tries) is reported and left out of the
//! ledger, so the same command run again writes it. A method with no rows for a clip gets an
//! empty file, its stated outcome.
//! Inputs: `world` (clip order and detection flags), `q` (optional: quality columns), and
//! every other input one method's motion. A clip the world node canonicalised is written back in
//! the source's world (its `to_source`), so the dataset is in the frame the data came in.

use super::Skipped;
use anyhow::Result;
use stablehand_data::parquet_out::{Written, write_clip};
use stablehand_data::store::Store;
use stablehand_geometry::state::HAND_DIM;
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::{HandFrame, MotionRow, QualityRow, WorldObservation};
use std::collections::HashMap;
use std::process::ExitCode;

/// The motion-dataset writer: one Parquet file per clip and method, written atomically, a clip
/// recorded as done only once every method's file is durable.
#[derive(clap::Parser)]
pub struct Args {
    /// Dataset directory, or object-store prefix such as `s3://bucket/relabel/dataset`
    /// (`<out>/<method>/<clip>.parquet`; credentials from the environment, as `AWS_*`).
    #[arg(long, value_name = "DIR|URL", default_value = "out/demo/dataset")]
    out: String,
}

/// x_src = R·x + t of a [`WorldObservation::to_source`].
fn back(m: &[f32; 12], x: &[f32], point: bool) -> [f32; 3] {
    std::array::from_fn(|i| {
        let r = m[3 * i] * x[0] + m[3 * i + 1] * x[1] + m[3 * i + 2] * x[2];
        if point { r + m[9 + i] } else { r }
    })
}

/// One method's motion as dataset rows, in the source's world when the clip was canonicalised.
fn hand_frames(
    run_id: &str,
    motion: &[MotionRow],
    q: &HashMap<u32, [f32; 4]>,
    detected: &HashMap<u32, [bool; 2]>,
    to_source: Option<&[f32; 12]>,
) -> Vec<HandFrame> {
    motion
        .iter()
        .flat_map(|m| {
            (0..2).map(move |h| {
                let s = &m.state[h * HAND_DIM..(h + 1) * HAND_DIM];
                let qq = q.get(&m.frame).copied().unwrap_or([0.0; 4]);
                HandFrame {
                    clip_id: m.clip_id.clone(),
                    frame: m.frame,
                    hand: ["left", "right"][h].to_string(),
                    method: m.method.clone(),
                    run_id: run_id.to_string(),
                    detected: detected.get(&m.frame).is_some_and(|d| d[h]),
                    wrist_m: match to_source {
                        Some(t) => back(t, &s[..3], true),
                        None => std::array::from_fn(|i| s[i]),
                    },
                    rot6d: match to_source {
                        Some(t) => {
                            let (a, b) = (back(t, &s[3..6], false), back(t, &s[6..9], false));
                            [a[0], a[1], a[2], b[0], b[1], b[2]]
                        }
                        None => std::array::from_fn(|i| s[3 + i]),
                    },
                    theta: std::array::from_fn(|i| s[9 + i]),
                    joints_m: std::array::from_fn(|i| {
                        let j = &m.joints[h * 48 + 3 * (i / 3)..h * 48 + 3 * (i / 3) + 3];
                        match to_source {
                            Some(t) => back(t, j, true)[i % 3],
                            None => j[i % 3],
                        }
                    }),
                    quality_wrist: qq[2 * h],
                    quality_fingers: qq[2 * h + 1],
                }
            })
        })
        .collect()
}

/// Tries of a clip file's write before it is reported: a short outage (a file server's
/// failover, a directory briefly unwritable) is ridden out, a full disk is not.
const WRITE_TRIES: u32 = 4;

/// `write` until it succeeds, [`WRITE_TRIES`] times at most, waiting 0.25, 0.5, 1 s between.
fn retry<T>(mut write: impl FnMut() -> Result<T>) -> Result<T> {
    let mut wait = std::time::Duration::from_millis(250);
    for _ in 1..WRITE_TRIES {
        match write() {
            Ok(v) => return Ok(v),
            Err(_) => std::thread::sleep(wait),
        }
        wait *= 2;
    }
    write()
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut world = ctx.input("world")?;
    let mut q_in = ctx
        .input_names()
        .contains(&"q".to_string())
        .then(|| ctx.input("q"))
        .transpose()?;
    let names = ctx.input_names();
    let mut motions = names
        .iter()
        .map(|n| ctx.input(n))
        .collect::<Result<Vec<_>, _>>()?;
    let run_id = ctx.run_id().to_string();
    let mut skipped = Skipped::default();
    let (mut new, mut kept) = (0, 0);
    let ledger = stablehand_graph::ledger::Ledger::from_env();
    let out = Store::open(&a.out)?;
    out.check()?;
    let mut cleaned = std::collections::HashSet::new();
    while let Some((clip, rows)) = world.next_clip_rows::<WorldObservation>()? {
        let detected: HashMap<u32, [bool; 2]> =
            rows.iter().map(|r| (r.frame, r.detected)).collect();
        let to_source = rows.first().and_then(|r| r.to_source);
        let q: HashMap<u32, [f32; 4]> = match &mut q_in {
            Some(i) => i.take_clip_rows::<QualityRow>(&clip)?.unwrap_or_default(),
            None => vec![],
        }
        .into_iter()
        .map(|r| (r.frame, r.quality))
        .collect();
        // The clip is finished only when every method's file of it is on disk and synced.
        let mut finished = true;
        for (name, input) in names.iter().zip(&mut motions) {
            let Some(rows) = input.take_clip_rows::<MotionRow>(&clip)? else {
                // Its producer skipped the clip (and reported it): not finished, so a rerun
                // takes it again.
                eprintln!("{}: clip '{clip}': no motion from input '{name}'", ctx.id());
                finished = false;
                continue;
            };
            // A method with no rows for the clip (a sampler run with `--weights none`) gets an
            // empty file: a stated outcome, which resume and `dataset status` count as done.
            let method = rows.first().map_or(name.as_str(), |r| r.method.as_str());
            let dir = out.child(method);
            let frames = hand_frames(&run_id, &rows, &q, &detected, to_source.as_ref());
            let written = retry(|| {
                if let Some(d) = dir.local_dir()
                    && !cleaned.contains(method)
                {
                    std::fs::create_dir_all(d)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", d.display()))?;
                    // What a killed writer of an earlier start left half-written (an object
                    // store never shows a half-written object).
                    stablehand_data::remove_stale_temps(d);
                    cleaned.insert(method.to_string());
                }
                Ok(write_clip(&dir, &clip, &frames)?)
            });
            match written {
                Ok(Written::New(_)) => new += 1,
                Ok(Written::Skipped(_)) => kept += 1,
                Err(e) => {
                    cleaned.remove(method);
                    finished = false;
                    skipped.report(
                        ctx.id(),
                        format!(
                            "clip '{clip}': {e:#}; not recorded as done, so the same command \
                             run again writes it"
                        ),
                    );
                }
            }
        }
        if finished && let Some(l) = &ledger {
            l.commit(&clip, &())?;
        }
    }
    eprintln!(
        "{}: {new} clip file(s) written, {kept} already present, under {}",
        ctx.id(),
        out.location()
    );
    Ok(skipped.exit(ctx.id()))
}
