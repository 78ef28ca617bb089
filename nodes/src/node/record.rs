//! `record`: an MCAP recording of any set of streams (added by a graph's `record:` section, one
//! input per topic, named `node.output`). Every batch goes to an Arrow channel `node/output`
//! (see `stablehand_data::recording`); motion streams also get Foxglove-visible channels,
//! `node/output/wrists` and `node/output/joints` (`foxglove.PosesInFrame`, JSON), so a run can
//! be scrubbed through in Foxglove. Replayed by `stablehand node ingest --mcap FILE`.

use anyhow::{Context, Result};
use stablehand_data::recording::Recorder;
use stablehand_data::store::{Staging, Store};
use stablehand_geometry::rotation::{Rot6Convention, matrix_from_6d, matrix_to_quaternion_wxyz};
use stablehand_geometry::state::{HAND_DIM, P, R};
use stablehand_graph::node::{Message, NodeContext};
use stablehand_graph::shard::Shard;
use stablehand_schemas::Stream;
use stablehand_schemas::rows::{MotionRow, Rows};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// The MCAP recorder: every input topic's Arrow messages into one recording (added by a graph's
/// `record:` section).
#[derive(clap::Parser)]
pub struct Args {
    /// The recording to write (replaced atomically at the end), a file or an object
    /// (`s3://bucket/relabel/run.mcap`: recorded locally, uploaded at the end).
    #[arg(long, value_name = "FILE|URL", default_value = "out/demo/run.mcap")]
    out: PathBuf,
}

/// The JSON schema of `foxglove.PosesInFrame` (the fields this recorder writes).
const POSES_IN_FRAME: &str = r#"{"title":"foxglove.PosesInFrame","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},
"poses":{"type":"array","items":{"type":"object","properties":{
"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},
"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#;

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn pose(p: [f64; 3], q_wxyz: [f64; 4]) -> serde_json::Value {
    // 0.1 mm and 1e-5 of a unit quaternion: well below any error this pipeline measures.
    let mm = |v: f64| (v * 1e4).round() / 1e4;
    let unit = |v: f64| (v * 1e5).round() / 1e5;
    let [w, x, y, z] = q_wxyz;
    serde_json::json!({
        "position": {"x": mm(p[0]), "y": mm(p[1]), "z": mm(p[2])},
        "orientation": {"x": unit(x), "y": unit(y), "z": unit(z), "w": unit(w)},
    })
}

/// The two Foxglove pose messages of one motion frame: both wrists (position and orientation)
/// and all 32 joints (positions), in the world frame.
fn foxglove_poses(m: &MotionRow, stamp_ns: u64) -> [serde_json::Value; 2] {
    let timestamp =
        serde_json::json!({"sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000});
    let f = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
    let wrists: Vec<_> = (0..2)
        .map(|h| {
            let s = &m.state[h * HAND_DIM..(h + 1) * HAND_DIM];
            let p = f(&s[P]);
            let r6: [f64; 6] = f(&s[R]).try_into().expect("6 channels");
            // A degenerate 6D (an untrained network) is shown unrotated rather than dropped.
            let q = matrix_from_6d(&r6, Rot6Convention::Columns)
                .map_or([1.0, 0.0, 0.0, 0.0], |r| matrix_to_quaternion_wxyz(&r));
            pose([p[0], p[1], p[2]], q)
        })
        .collect();
    let joints: Vec<_> = m
        .joints
        .chunks(3)
        .map(|j| {
            pose(
                [j[0] as f64, j[1] as f64, j[2] as f64],
                [1.0, 0.0, 0.0, 0.0],
            )
        })
        .collect();
    [wrists, joints].map(
        |poses| serde_json::json!({"timestamp": timestamp, "frame_id": "world", "poses": poses}),
    )
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let id = ctx.id().to_string();
    let mut inputs = Vec::new();
    for name in ctx.input_names() {
        let topic = name.replacen('.', "/", 1);
        inputs.push((topic, ctx.input(&name)?));
    }
    let shard = Shard::from_env().map_err(|e| anyhow::anyhow!("record: {e}"))?;
    let target = shard.file(&a.out);
    let name = target
        .file_name()
        .ok_or_else(|| anyhow::anyhow!("record: --out {}: not a file name", a.out.display()))?
        .to_string_lossy()
        .into_owned();
    let parent = target.parent().filter(|p| !p.as_os_str().is_empty());
    let staging = Staging::new(Store::open_path(parent.unwrap_or(Path::new(".")))?)?;
    let mut rec = Recorder::create(&staging.dir().join(&name))?;
    let wait = Duration::from_millis(2);
    while inputs.iter().any(|(_, r)| !r.is_ended()) {
        for (topic, input) in inputs.iter_mut().filter(|(_, r)| !r.is_ended()) {
            let Some(Message::Data(batch)) = input.try_recv(wait)? else {
                continue;
            };
            let t = now_ns();
            rec.write_batch(topic, &batch, t, t)?;
            if Stream::Motion.check(batch.schema_ref()).is_ok() {
                let rows = MotionRow::from_batch(&batch)
                    .with_context(|| format!("{id}: motion on {topic}"))?;
                for suffix in ["wrists", "joints"] {
                    let sub = format!("{topic}/{suffix}");
                    rec.channel(
                        &sub,
                        (
                            "foxglove.PosesInFrame",
                            "jsonschema",
                            POSES_IN_FRAME.as_bytes(),
                        ),
                        "json",
                    )?;
                }
                for m in &rows {
                    let [wrists, joints] = foxglove_poses(m, t);
                    rec.write(
                        &format!("{topic}/wrists"),
                        wrists.to_string().as_bytes(),
                        t,
                        t,
                    )?;
                    rec.write(
                        &format!("{topic}/joints"),
                        joints.to_string().as_bytes(),
                        t,
                        t,
                    )?;
                }
            }
        }
    }
    let n = rec.messages;
    rec.finish()?;
    staging.publish()?;
    eprintln!("{id}: recorded {n} message(s) to {}", target.display());
    Ok(ExitCode::SUCCESS)
}
