//! `world`: camera-frame proposals → the world frame with the camera track (ȳ, δ, g), per clip;
//! with `--gravity`, first into the clip's canonical gravity-aligned frame (origin at the frame-0
//! camera, gravity along −y; `../shared/specs/datasets.md` §3.4): HOT3D `0,-1,0`, ARCTIC
//! `0,0,-1`. The frame is built from the frame-0 camera of the track the observations carry
//! (the release anchors its estimated camera to the GT one at frame 0, so the two agree).

use super::Skipped;
use super::convert::{world_clip_of_observations, world_rows};
use anyhow::Result;
use stablehand_geometry::state::{join_hands, split_hands};
use stablehand_geometry::{CameraPose, CanonicalFrame, Vec3};
use stablehand_graph::node::NodeContext;
use stablehand_schemas::rows::Observation;
use std::process::ExitCode;

/// Puts camera-frame observations into the world with their camera track (`obs` in, `world`
/// out), each clip first made gravity-aligned with `--gravity`.
#[derive(clap::Parser)]
pub struct Args {
    /// World gravity direction `x,y,z` (HOT3D `0,-1,0`, ARCTIC `0,0,-1`): canonicalise each clip.
    /// Without it (or with `none`) the world stays the source's.
    #[arg(long, value_parser = parse_gravity, allow_hyphen_values = true)]
    gravity: Option<Gravity>,
}

/// `--gravity`: `x,y,z`, or `none` (the source's world: a graph file can leave it to `--set`).
#[derive(Clone, Debug)]
struct Gravity(Option<Vec3>);

fn parse_gravity(s: &str) -> Result<Gravity, String> {
    if s == "none" {
        return Ok(Gravity(None));
    }
    parse_vec3(s).map(|g| Gravity(Some(g)))
}

fn parse_vec3(s: &str) -> Result<Vec3, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("'{s}': {e} (expected x,y,z)"))?;
    match v[..] {
        [x, y, z] => Ok(Vec3::new(x, y, z)),
        _ => Err(format!("'{s}': expected three numbers x,y,z")),
    }
}

fn f64s<const N: usize>(v: &[f32]) -> [f64; N] {
    std::array::from_fn(|i| v[i] as f64)
}

/// Move a clip's camera track and GT into its canonical frame (camera-frame proposals need no
/// change: they are lifted with the moved camera).
fn canonicalise(
    rows: &mut [Observation],
    gravity: &Vec3,
) -> Result<Option<CanonicalFrame>, String> {
    let Some(first) = rows.first() else {
        return Ok(None);
    };
    let clip = first.clip_id.clone();
    let err = |f: u32, e: &dyn std::fmt::Display| format!("clip {clip} frame {f}: {e}");
    let cam0 =
        CameraPose::from_features(&f64s(&first.camera_pose)).map_err(|e| err(first.frame, &e))?;
    let frame = CanonicalFrame::new(&cam0, gravity).map_err(|e| err(first.frame, &e))?;
    for r in rows {
        let cam = CameraPose::from_features(&f64s(&r.camera_pose)).map_err(|e| err(r.frame, &e))?;
        r.camera_pose = frame.camera(&cam).to_features().map(|x| x as f32);
        if let Some(gt) = &mut r.gt_state {
            let (l, rt) = split_hands(&f64s(gt));
            let valid = r.gt_valid.unwrap_or([true; 2]);
            // An absent GT hand (degenerate rotation) stays as it is: it is masked anyway.
            let map = |h, ok: bool| if ok { frame.hand(&h).unwrap_or(h) } else { h };
            *gt = join_hands(&map(l, valid[0]), &map(rt, valid[1])).map(|x| x as f32);
        }
    }
    Ok(Some(frame))
}

/// `WorldObservation::to_source` of a canonical frame: x_src = R_cfwᵀ x + c₀.
fn to_source(frame: &CanonicalFrame) -> [f32; 12] {
    let r = frame.r_cfw.transpose();
    std::array::from_fn(|k| {
        if k < 9 {
            r[(k / 3, k % 3)] as f32
        } else {
            frame.origin[k - 9] as f32
        }
    })
}

pub fn run(a: Args) -> Result<ExitCode> {
    let gravity = a.gravity.and_then(|g| g.0);
    let mut ctx = NodeContext::from_env()?;
    let mut input = ctx.input("obs")?;
    let mut out = ctx.output("world")?;
    let mut skipped = Skipped::default();
    while let Some((clip, mut rows)) = input.next_clip_rows::<Observation>()? {
        let canonical = match &gravity {
            Some(g) => canonicalise(&mut rows, g),
            None => Ok(None),
        };
        match canonical.and_then(|frame| Ok((frame, world_clip_of_observations(&clip, &rows)?))) {
            Ok((frame, w)) => {
                let mut rows = world_rows(&w);
                if let Some(f) = &frame {
                    let back = to_source(f);
                    for r in &mut rows {
                        r.to_source = Some(back);
                    }
                }
                out.send_rows(&rows)?;
                out.end_clip(&clip)?;
            }
            Err(e) => skipped.report(ctx.id(), e),
        }
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}
