//! `fit`: an upstream estimator's hand landmarks (the `landmarks` stream, from a node in any
//! language) → the open skeleton fitted to each hand's track (`stablehand_data::landmarks`, as
//! `ingest --landmarks` does for files) → `observations`, with the scores as confidence and the
//! frames' own timestamps. A clip with a bad row (a score outside [0, 1], non-finite keypoints of
//! a found hand, frames out of order) or that the fit refuses is reported and skipped.

use super::Skipped;
use super::convert::{check_frames, observations};
use anyhow::Result;
use stablehand_data::landmarks::{FrameHands, Hand, Landmarks, fit_landmarks};
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::{LandmarkRow, Rows};
use std::process::ExitCode;

/// Fits the open hand skeleton to an upstream estimator's 21 landmarks per hand (`landmarks`
/// in) and publishes camera-frame observations (`obs` out), the scores as confidence.
#[derive(clap::Parser)]
pub struct Args {}

/// The frame rate of a clip's timestamps (median step); 30 for a single frame.
fn fps(rows: &[LandmarkRow]) -> f64 {
    let mut steps: Vec<i64> = rows
        .windows(2)
        .map(|w| w[1].timestamp_ns - w[0].timestamp_ns)
        .collect();
    steps.sort_unstable();
    match steps.get(steps.len() / 2) {
        Some(&dt) if dt > 0 => 1e9 / dt as f64,
        _ => 30.0,
    }
}

/// A clip's rows as the landmarks of one take.
fn take(rows: &[LandmarkRow]) -> Landmarks {
    let hand = |r: &LandmarkRow, h: usize| Hand {
        handedness: ["left", "right"][h].to_string(),
        score: f64::from(r.score[h]),
        keypoints: r.keypoints[h]
            .chunks(3)
            .map(|p| [p[0], p[1], p[2]].map(f64::from))
            .collect(),
        extra: Default::default(),
    };
    Landmarks {
        fps: fps(rows),
        camera: Some(rows.iter().map(|r| r.camera_pose.map(f64::from)).collect()),
        intrinsics: None,
        extra: Default::default(),
        frames: rows
            .iter()
            .map(|r| FrameHands {
                hands: (0..2)
                    .filter(|&h| r.detected[h])
                    .map(|h| hand(r, h))
                    .collect(),
                extra: Default::default(),
            })
            .collect(),
    }
}

pub fn run(_: Args) -> Result<ExitCode> {
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("landmarks")?;
    let mut out = ctx.output("obs")?;
    let mut skipped = Skipped::default();
    while let Some((clip, batches)) = input.next_clip()? {
        // Landmarks come from a node in any language: a bad row skips its clip, not the run.
        let rows = match batches
            .iter()
            .map(LandmarkRow::from_batch)
            .collect::<Result<Vec<_>, _>>()
        {
            Ok(rows) => rows.concat(),
            Err(e) => {
                skipped.report(ctx.id(), format!("clip {clip}: {e}"));
                continue;
            }
        };
        if let Err(e) = check_frames(&clip, rows.iter().map(|r| r.frame)) {
            skipped.report(ctx.id(), e);
            continue;
        }
        match fit_landmarks(&take(&rows), &clip, &format!("clip {clip}")) {
            Ok(fitted) => {
                let mut obs = observations(&fitted);
                for (o, r) in obs.iter_mut().zip(&rows) {
                    o.timestamp_ns = r.timestamp_ns;
                }
                out.send_rows(&obs)?;
                out.end_clip(&clip)?;
            }
            Err(e) => skipped.report(ctx.id(), e),
        }
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: u32, ns: i64, left: bool) -> LandmarkRow {
        LandmarkRow {
            clip_id: "c".into(),
            frame,
            timestamp_ns: ns,
            detected: [left, true],
            score: [0.5, 0.9],
            keypoints: [[0.25; 63], [0.5; 63]],
            camera_pose: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        }
    }

    #[test]
    fn a_take_has_the_rows_hands_and_the_median_frame_rate() {
        // 30 fps with one late frame: the median step gives 30.
        let rows = [
            row(0, 0, true),
            row(1, 33_333_333, false),
            row(2, 66_666_667, true),
            row(3, 150_000_000, true),
        ];
        let t = take(&rows);
        assert!((t.fps - 30.0).abs() < 1e-3, "{}", t.fps);
        assert_eq!(t.frames.len(), 4);
        assert_eq!(t.frames[1].hands.len(), 1);
        assert_eq!(t.frames[1].hands[0].handedness, "right");
        assert_eq!(t.frames[0].hands[0].keypoints.len(), 21);
        assert_eq!(t.frames[0].hands[0].keypoints[20], [0.25; 3]);
        assert_eq!(fps(&rows[..1]), 30.0);
    }
}
