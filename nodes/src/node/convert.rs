//! Between stream rows and the clip structures of the core crates. A clip's rows must be its
//! frames 0, 1, 2, … in order; anything else is an error naming the clip and frame.

use crate::eval::joints;
use stablehand_data::ClipFile;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};
use stablehand_geometry::state::{HandState, join_hands, split_hands};
use stablehand_nets::clip::{Features, WorldClip};
use stablehand_nets::release::clip::ClipInputs;
use stablehand_schemas::rows::{HandObservation, MotionRow, Observation, WorldObservation};

fn f32s<const N: usize>(v: &[f64]) -> [f32; N] {
    std::array::from_fn(|i| v[i] as f32)
}

fn f64s<const N: usize>(v: &[f32]) -> [f64; N] {
    std::array::from_fn(|i| f64::from(v[i]))
}

fn hands(x: &[f64; STATE_DIM]) -> [HandState; 2] {
    let (l, r) = split_hands(x);
    [l, r]
}

/// Frames must be 0..n in order, and there must be at least one.
pub fn check_frames(clip: &str, frames: impl Iterator<Item = u32>) -> Result<(), String> {
    let mut n = 0;
    for (i, f) in frames.enumerate() {
        if f as usize != i {
            return Err(format!(
                "clip '{clip}': frame {f} arrived at position {i} (frames must be 0, 1, 2, … in order)"
            ));
        }
        n += 1;
    }
    if n == 0 {
        return Err(format!("clip '{clip}' has no frames"));
    }
    Ok(())
}

/// A clip file as observation rows.
pub fn observations(c: &ClipFile) -> Vec<Observation> {
    (0..c.frames())
        .map(|t| Observation {
            clip_id: c.clip_id.clone(),
            frame: t as u32,
            timestamp_ns: (t as f64 / c.fps * 1e9).round() as i64,
            hands: std::array::from_fn(|h| HandObservation {
                detected: c.detected[t][h],
                confidence: c.confidence[t][h] as f32,
                pose_cam: f32s(&c.obs_cam[t][h * HAND_DIM..(h + 1) * HAND_DIM]),
                visual: c.visual.as_ref().map(|v| v[t][h].clone()),
                depth: c.depth.as_ref().map(|d| d[t][h].to_vec()),
            }),
            camera_pose: f32s(&c.cam_est[t]),
            scene_token: c.scene.as_ref().map(|v| v[t].clone()),
            gt_state: Some(f32s(&c.gt_state[t])),
            gt_valid: Some(c.gt_valid[t]),
            betas: c.betas.map(|b| b.to_vec()),
        })
        .collect()
}

fn camera(clip: &str, t: usize, g: &[f32; 9]) -> Result<CameraPose, String> {
    CameraPose::from_features(&f64s(g))
        .map_err(|e| format!("clip '{clip}': camera_pose at frame {t}: {e}"))
}

fn gt(state: Option<[f32; STATE_DIM]>, valid: Option<[bool; 2]>) -> ([HandState; 2], [bool; 2]) {
    match state {
        Some(s) => (hands(&f64s(&s)), valid.unwrap_or([true, true])),
        None => (hands(&[0.0; STATE_DIM]), [false, false]),
    }
}

/// Camera-frame observations → the world frame with the camera track (the world node).
pub fn world_clip_of_observations(clip: &str, rows: &[Observation]) -> Result<WorldClip, String> {
    check_frames(clip, rows.iter().map(|r| r.frame))?;
    let obs: Vec<[HandState; 2]> = rows
        .iter()
        .map(|r| {
            let mut x = [0.0; STATE_DIM];
            for h in 0..2 {
                for (k, v) in r.hands[h].pose_cam.iter().enumerate() {
                    x[h * HAND_DIM + k] = if r.hands[h].detected {
                        f64::from(*v)
                    } else {
                        0.0
                    };
                }
            }
            hands(&x)
        })
        .collect();
    let detected: Vec<[bool; 2]> = rows
        .iter()
        .map(|r| r.hands.each_ref().map(|h| h.detected))
        .collect();
    let cams = rows
        .iter()
        .enumerate()
        .map(|(t, r)| camera(clip, t, &r.camera_pose))
        .collect::<Result<Vec<_>, _>>()?;
    let (gts, valid): (Vec<_>, Vec<_>) = rows.iter().map(|r| gt(r.gt_state, r.gt_valid)).unzip();
    let mut w = WorldClip::from_camera_frame(clip, &obs, &detected, &cams, &gts, &valid);
    w.features = features(
        clip,
        rows.iter().map(|r| {
            (
                r.hands.each_ref().map(|h| h.visual.as_ref()),
                r.scene_token.as_ref(),
            )
        }),
    )?;
    Ok(w)
}

/// A clip's per-frame learned features from rows that carry them, one width each (another width
/// is an error naming the clip and frame); frames without one get zeros, the release's
/// convention for a missing feature.
fn features<'a>(
    clip: &str,
    rows: impl Iterator<Item = ([Option<&'a Vec<f32>>; 2], Option<&'a Vec<f32>>)>,
) -> Result<Features, String> {
    let (visual, scene): (Vec<_>, Vec<_>) = rows.unzip();
    // Every frame at width `w`, zeros where one is missing.
    let fill = |v: Vec<Option<&Vec<f32>>>, w: usize, what: &str| -> Result<Vec<Vec<f32>>, String> {
        v.into_iter()
            .enumerate()
            .map(|(t, x)| match x {
                Some(x) if x.len() == w => Ok(x.clone()),
                Some(x) => Err(format!(
                    "clip '{clip}': {what} at frame {t} is {} wide, the clip's first is {w}",
                    x.len()
                )),
                None => Ok(vec![0.0; w]),
            })
            .collect()
    };
    let width = |v: &[Option<&Vec<f32>>]| v.iter().flatten().next().map(|x| x.len());
    let scene = match width(&scene) {
        Some(w) => Some(fill(scene, w, "scene_token")?),
        None => None,
    };
    let hand = |h: usize| visual.iter().map(|v| v[h]).collect::<Vec<_>>();
    let (left, right) = (hand(0), hand(1));
    let visual = match width(&left).or(width(&right)) {
        Some(w) => Some(
            fill(left, w, "left_visual")?
                .into_iter()
                .zip(fill(right, w, "right_visual")?)
                .map(|(a, b)| [a, b])
                .collect(),
        ),
        None => None,
    };
    Ok(Features {
        scene,
        visual,
        confidence: None,
    })
}

/// Input `name` when the graph gives the node one.
pub fn optional_input(
    ctx: &mut stablehand_graph::node::NodeContext,
    name: &str,
) -> Result<Option<stablehand_graph::node::Receiver>, stablehand_graph::node::NodeError> {
    if ctx.input_names().iter().any(|n| n == name) {
        ctx.input(name).map(Some)
    } else {
        Ok(None)
    }
}

/// The clip's observation rows from input `obs`, when the node has one (its confidence for the
/// quality network and the reports).
pub fn take_observations(
    obs: &mut Option<stablehand_graph::node::Receiver>,
    clip: &str,
) -> Result<Option<Vec<Observation>>, stablehand_graph::node::NodeError> {
    match obs {
        Some(o) => o.take_clip_rows::<Observation>(clip),
        None => Ok(None),
    }
}

/// The estimator's per-frame confidence (left, right) from the clip's observation rows, when
/// there are any, into `w`'s features (0 where a frame has no row or no detection).
pub fn add_confidence(w: &mut WorldClip, rows: Option<&[Observation]>) {
    let Some(rows) = rows else { return };
    let mut c = vec![[0.0; 2]; w.frames()];
    for r in rows {
        if let Some(f) = c.get_mut(r.frame as usize) {
            *f = r
                .hands
                .each_ref()
                .map(|h| if h.detected { h.confidence } else { 0.0 });
        }
    }
    w.features.confidence = Some(c);
}

/// A world clip as world-observation rows.
pub fn world_rows(w: &WorldClip) -> Vec<WorldObservation> {
    (0..w.frames())
        .map(|t| WorldObservation {
            clip_id: w.id.clone(),
            frame: t as u32,
            y_bar: f32s(&join_hands(&w.obs[t][0], &w.obs[t][1])),
            detected: w.detected[t],
            camera_pose: f32s(&w.camera[t].to_features()),
            gt_state: w.gt_valid[t]
                .iter()
                .any(|v| *v)
                .then(|| f32s(&join_hands(&w.gt[t][0], &w.gt[t][1]))),
            gt_valid: Some(w.gt_valid[t]),
            visual: std::array::from_fn(|h| w.features.visual.as_ref().map(|v| v[t][h].clone())),
            scene_token: w.features.scene.as_ref().map(|v| v[t].clone()),
            to_source: None,
        })
        .collect()
}

/// World-observation rows back into a world clip.
pub fn world_clip_of_world_rows(
    clip: &str,
    rows: &[WorldObservation],
) -> Result<WorldClip, String> {
    check_frames(clip, rows.iter().map(|r| r.frame))?;
    let camera = rows
        .iter()
        .enumerate()
        .map(|(t, r)| camera(clip, t, &r.camera_pose))
        .collect::<Result<Vec<_>, _>>()?;
    let (gts, gt_valid): (Vec<_>, Vec<_>) = rows.iter().map(|r| gt(r.gt_state, r.gt_valid)).unzip();
    Ok(WorldClip {
        id: clip.to_string(),
        obs: rows.iter().map(|r| hands(&f64s(&r.y_bar))).collect(),
        detected: rows.iter().map(|r| r.detected).collect(),
        camera,
        gt: gts,
        gt_valid,
        features: features(
            clip,
            rows.iter().map(|r| {
                (
                    r.visual.each_ref().map(Option::as_ref),
                    r.scene_token.as_ref(),
                )
            }),
        )?,
        first_frame: 0,
        true_camera: None,
    })
}

/// A method's states as motion rows (joints from the open skeleton).
pub fn motion_rows(clip: &str, method: &str, states: &[[Option<HandState>; 2]]) -> Vec<MotionRow> {
    states
        .iter()
        .enumerate()
        .filter(|(_, s)| s[0].is_some() && s[1].is_some())
        .map(|(t, s)| {
            let (l, r) = (s[0].expect("filtered"), s[1].expect("filtered"));
            let mut j = [0.0f32; 96];
            for (h, (side, st)) in [(Side::Left, &l), (Side::Right, &r)]
                .into_iter()
                .enumerate()
            {
                if let Some(k) = joints(side, st) {
                    for (i, p) in k.iter().enumerate() {
                        for a in 0..3 {
                            j[h * 48 + i * 3 + a] = p[a] as f32;
                        }
                    }
                }
            }
            MotionRow {
                clip_id: clip.to_string(),
                frame: t as u32,
                method: method.to_string(),
                state: f32s(&join_hands(&l, &r)),
                joints: j,
            }
        })
        .collect()
}

/// Motion rows as a per-frame prediction over `frames` frames (frames without a row: `None`).
pub fn prediction(rows: &[MotionRow], frames: usize) -> crate::eval::Prediction {
    let mut out = vec![[None, None]; frames];
    for r in rows {
        if let Some(slot) = out.get_mut(r.frame as usize) {
            let h = hands(&f64s(&r.state));
            *slot = [Some(h[0]), Some(h[1])];
        }
    }
    out
}

/// A clip for the release models: the camera-frame proposals, confidences and caches of the
/// observation stream, the canonical camera of the world stream (`cam_feats`).
pub fn release_clip(
    clip: &str,
    obs: &[Observation],
    world: &[WorldObservation],
) -> Result<ClipInputs, String> {
    check_frames(clip, obs.iter().map(|r| r.frame))?;
    check_frames(clip, world.iter().map(|r| r.frame))?;
    if obs.len() != world.len() {
        return Err(format!(
            "clip '{clip}': {} observation frames but {} world frames",
            obs.len(),
            world.len()
        ));
    }
    let all = |what: &str, n: usize| {
        format!(
            "clip '{clip}': {what} on {n} of {} frames (all or none)",
            obs.len()
        )
    };
    let depth: Vec<Option<[[f32; 3]; 2]>> = obs
        .iter()
        .map(|r| {
            let d = r
                .hands
                .each_ref()
                .map(|h| h.depth.as_ref().filter(|d| d.len() == 3));
            match d {
                [Some(l), Some(r)] => Some([[l[0], l[1], l[2]], [r[0], r[1], r[2]]]),
                _ => None,
            }
        })
        .collect();
    let have = depth.iter().filter(|d| d.is_some()).count();
    if have != 0 && have != obs.len() {
        return Err(all("a 3-value depth signal for both hands", have));
    }
    let betas = match obs.first().and_then(|r| r.betas.as_ref()) {
        Some(b) if b.len() == 20 => std::array::from_fn(|i| b[i]),
        Some(b) => {
            return Err(format!(
                "clip '{clip}': betas has {} values, expected 20",
                b.len()
            ));
        }
        None => {
            return Err(format!(
                "clip '{clip}': no betas: the release models take the GT shape (a release GT clip has left_betas/right_betas)"
            ));
        }
    };
    let features = features(
        clip,
        world.iter().map(|r| {
            (
                r.visual.each_ref().map(Option::as_ref),
                r.scene_token.as_ref(),
            )
        }),
    )?;
    Ok(ClipInputs {
        pose_cam: obs
            .iter()
            .map(|r| r.hands.each_ref().map(|h| h.pose_cam))
            .collect(),
        detected: obs
            .iter()
            .map(|r| r.hands.each_ref().map(|h| h.detected))
            .collect(),
        confidence: obs
            .iter()
            .map(|r| r.hands.each_ref().map(|h| h.confidence))
            .collect(),
        cam_feats: world.iter().map(|r| r.camera_pose).collect(),
        depth: (have > 0).then(|| depth.into_iter().flatten().collect()),
        visual: features.visual,
        scene: features.scene,
        betas,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_synth::{SynthConfig, generate_clip};

    /// A clip file's features ride the observation rows into the world clip, out as world rows
    /// and back, frame by frame and hand by hand.
    #[test]
    fn features_pass_from_the_clip_file_through_both_streams() {
        let cfg = SynthConfig {
            frames: 8,
            ..SynthConfig::default()
        };
        let mut c = ClipFile::from_synth(&generate_clip(&cfg, 0));
        c.scene = Some((0..8).map(|t| vec![t as f32, -1.0, 0.5]).collect());
        c.visual = Some(
            (0..8)
                .map(|t| [vec![t as f32; 2], vec![-(t as f32); 2]])
                .collect(),
        );
        let want = Features {
            scene: c.scene.clone(),
            visual: c.visual.clone(),
            confidence: None,
        };
        let w = world_clip_of_observations(&c.clip_id, &observations(&c)).unwrap();
        assert_eq!(w.features, want);
        let back = world_clip_of_world_rows(&c.clip_id, &world_rows(&w)).unwrap();
        assert_eq!(back.features, want);
        // Without features, none appear; a frame of another width is named.
        let mut plain = c.clone();
        plain.scene = None;
        plain.visual = None;
        let w = world_clip_of_observations(&c.clip_id, &observations(&plain)).unwrap();
        assert_eq!(w.features, Features::default());
        let mut rows = observations(&c);
        rows[3].scene_token = Some(vec![0.0; 5]);
        let err = world_clip_of_observations(&c.clip_id, &rows).unwrap_err();
        assert!(err.contains("scene_token at frame 3"), "{err}");
        // A hand without visual features on some frames gets zeros there.
        let mut rows = observations(&c);
        rows[2].hands[1].visual = None;
        let w = world_clip_of_observations(&c.clip_id, &rows).unwrap();
        assert_eq!(w.features.visual.unwrap()[2][1], vec![0.0; 2]);
    }
}
