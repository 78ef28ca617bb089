//! HOT3D-Clips shards (`clip-NNNNNN.tar`, `../shared/specs/datasets.md` §2.2), read into the
//! clip format every source produces.
//!
//! Per frame `<f>`: `<f>.cameras.json` (per stream `calibration` and `T_world_from_camera`
//! {`translation_xyz`, `quaternion_wxyz`}) and `<f>.hands.json` (`left` / `right`, each possibly
//! missing or null; `mano_pose` {`thetas` (15 PCA coefficients), `wrist_xform` (axis-angle 3 +
//! translation 3)} is missing where MANO registration failed; `visibilities_modeled` per
//! stream); per clip `__hand_shapes.json__` {`mano`: β shared by both hands}. Other members
//! (images, crops, objects) are ignored.
//!
//! The camera is the RGB stream [`RGB_STREAM`] (FISHEYE624 projection parameters
//! `[f, cx, cy, …]`, used as a pinhole of the same focal). A hand's GT is valid where its
//! `mano_pose` is present; `in_view` where its modelled visibility in the RGB stream exceeds
//! 0.1 (the threshold of HOT3D's hand crops). With a MANO model (`use_pca`, 15 components,
//! `flat_hand_mean=False`, left patch applied, as HOT3D does) the articulation is decoded from
//! the PCA coefficients and the wrist is J0(β) + translation; without one the articulation is
//! left at rest (θ = 0: the fingers' GT needs MANO) and the wrist is the translation. Raw
//! HOT3D-Clips have no estimator output: every frame is undetected until an estimator node
//! supplies proposals. World frame as stored; 30 fps.

use crate::tar::read_tar;
use crate::{ClipFile, DataError};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use stablehand_geometry::camera::{CameraPose, Intrinsics};
use stablehand_geometry::mano::{ManoHands, PoseSpace};
use stablehand_geometry::rotation::{axis_angle_to_matrix, quaternion_wxyz_to_matrix};
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::state::{HandState, join_hands};
use stablehand_geometry::{Mat3, Vec3};
use std::collections::BTreeMap;
use std::path::Path;

/// The Aria RGB stream.
pub const RGB_STREAM: &str = "214-1";
const FPS: f64 = 30.0;
const VISIBLE: f64 = 0.1;

/// `<f>.cameras.json`: the streams by id; only the RGB stream is read.
#[derive(Deserialize)]
struct Cameras {
    #[serde(rename = "214-1")]
    rgb: Option<Stream>,
}

#[derive(Deserialize)]
struct Stream {
    #[serde(rename = "T_world_from_camera")]
    pose: Option<Pose>,
    calibration: Option<Calibration>,
}

#[derive(Deserialize)]
struct Pose {
    translation_xyz: Option<Vec<f64>>,
    quaternion_wxyz: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct Calibration {
    projection_params: Option<Vec<f64>>,
    image_width: Option<f64>,
    image_height: Option<f64>,
}

/// `<f>.hands.json`: either hand missing or null.
#[derive(Deserialize)]
struct Hands {
    left: Option<Hand>,
    right: Option<Hand>,
}

#[derive(Deserialize)]
struct Hand {
    /// Missing or null where MANO registration failed.
    mano_pose: Option<ManoPose>,
    visibilities_modeled: Option<Visibilities>,
}

#[derive(Deserialize)]
struct ManoPose {
    thetas: Option<Vec<f64>>,
    wrist_xform: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct Visibilities {
    #[serde(rename = "214-1")]
    rgb: Option<f64>,
}

/// `__hand_shapes.json__`.
#[derive(Deserialize)]
struct Shapes {
    mano: Option<Vec<f64>>,
}

#[derive(Default)]
struct Frame {
    cameras: Option<Cameras>,
    hands: Option<Hands>,
}

/// `v` when it has `n` values, all finite.
fn finite(v: Option<&Vec<f64>>, n: usize) -> Option<&[f64]> {
    v.filter(|a| a.len() == n && a.iter().all(|x| x.is_finite()))
        .map(Vec::as_slice)
}

/// One clip tar; `model` decodes the MANO PCA articulation (see the module notes without one).
pub fn read_hot3d_clip(tar: &Path, model: Option<&ManoHands>) -> Result<ClipFile, DataError> {
    let name = tar.display().to_string();
    let bytes = crate::read_file(tar)?;
    let field = |key: String, why: String| DataError::Field {
        file: name.clone(),
        key,
        why,
    };
    fn json<T: DeserializeOwned>(member: &str, data: &[u8], file: &str) -> Result<T, DataError> {
        serde_json::from_slice(data).map_err(|e| DataError::Field {
            file: file.to_string(),
            key: member.to_string(),
            why: format!("not JSON of the HOT3D-Clips layout: {e}"),
        })
    }
    let mut frames: BTreeMap<u64, Frame> = BTreeMap::new();
    let mut betas = None;
    for (member, data) in read_tar(&bytes, &name)? {
        let base = member.rsplit('/').next().unwrap_or(&member);
        if base == "__hand_shapes.json__" {
            let v: Shapes = json(base, &data, &name)?;
            betas = Some(
                finite(v.mano.as_ref(), 10)
                    .ok_or_else(|| {
                        field(format!("{base}: mano"), "expected 10 finite betas".into())
                    })?
                    .to_vec(),
            );
            continue;
        }
        let Some((stem, kind)) = base.split_once('.') else {
            continue;
        };
        let Ok(f) = stem.parse::<u64>() else {
            continue;
        };
        let slot = frames.entry(f).or_default();
        match kind {
            "cameras.json" => slot.cameras = Some(json(base, &data, &name)?),
            "hands.json" => slot.hands = Some(json(base, &data, &name)?),
            _ => {}
        }
    }
    let betas = betas.ok_or_else(|| DataError::MissingKey {
        file: name.clone(),
        key: "__hand_shapes.json__".into(),
    })?;
    if frames.is_empty() {
        return Err(field(
            "<f>.cameras.json".into(),
            "no frames in the archive".into(),
        ));
    }
    let t = frames.len();
    let mut cams = Vec::with_capacity(t);
    let mut intrinsics = None;
    let mut states = [Vec::with_capacity(t), Vec::with_capacity(t)];
    let mut valid = Vec::with_capacity(t);
    let mut in_view = Vec::with_capacity(t);
    for (f, frame) in &frames {
        let cam_key = format!("{f:06}.cameras.json");
        let cam = frame
            .cameras
            .as_ref()
            .and_then(|c| c.rgb.as_ref())
            .ok_or_else(|| field(cam_key.clone(), format!("no stream {RGB_STREAM}")))?;
        let pose = cam.pose.as_ref();
        let (tr, q) = (
            finite(pose.and_then(|p| p.translation_xyz.as_ref()), 3),
            finite(pose.and_then(|p| p.quaternion_wxyz.as_ref()), 4),
        );
        let (Some(tr), Some(q)) = (tr, q) else {
            return Err(field(
                format!("{cam_key}: {RGB_STREAM}.T_world_from_camera"),
                "expected translation_xyz [3] and quaternion_wxyz [4]".into(),
            ));
        };
        let rotation = quaternion_wxyz_to_matrix(&[q[0], q[1], q[2], q[3]])
            .map_err(|e| field(format!("{cam_key}: quaternion_wxyz"), e.to_string()))?;
        cams.push(CameraPose {
            rotation,
            centre: Vec3::new(tr[0], tr[1], tr[2]),
        });
        if intrinsics.is_none() {
            let calib = cam.calibration.as_ref();
            let p = calib
                .and_then(|c| c.projection_params.as_ref())
                .filter(|p| p.len() >= 3 && p[..3].iter().all(|x| x.is_finite()))
                .ok_or_else(|| {
                    field(
                        format!("{cam_key}: {RGB_STREAM}.calibration.projection_params"),
                        "expected [f, cx, cy, …]".into(),
                    )
                })?;
            intrinsics = Some(Intrinsics {
                fx: p[0],
                fy: p[0],
                cx: p[1],
                cy: p[2],
                width: calib.and_then(|c| c.image_width).unwrap_or(2.0 * p[1]),
                height: calib.and_then(|c| c.image_height).unwrap_or(2.0 * p[2]),
            });
        }
        let hands_key = format!("{f:06}.hands.json");
        let mut ok = [false; 2];
        let mut seen = [false; 2];
        for side in Side::BOTH {
            let h = frame.hands.as_ref().and_then(|v| match side {
                Side::Left => v.left.as_ref(),
                Side::Right => v.right.as_ref(),
            });
            let mano = h.and_then(|h| h.mano_pose.as_ref());
            let key = format!("{hands_key}: {}.mano_pose", side.name());
            let state = match mano {
                Some(m) => {
                    let thetas = finite(m.thetas.as_ref(), 15)
                        .ok_or_else(|| field(key.clone(), "expected 15 finite thetas".into()))?;
                    let xf = finite(m.wrist_xform.as_ref(), 6).ok_or_else(|| {
                        field(
                            key.clone(),
                            "expected wrist_xform [6] (axis-angle, translation)".into(),
                        )
                    })?;
                    ok[side.index()] = true;
                    let (theta, j0) = match model {
                        Some(mm) => (
                            mm.side(side)
                                .full_theta(thetas, PoseSpace::Pca(15))
                                .map_err(|e| field(key.clone(), e.to_string()))?,
                            mm.side(side).j0(&betas),
                        ),
                        None => ([0.0; 45], Vec3::zeros()),
                    };
                    let r = axis_angle_to_matrix(&Vec3::new(xf[0], xf[1], xf[2]));
                    HandState::new(&(j0 + Vec3::new(xf[3], xf[4], xf[5])), &r, &theta)
                }
                None => HandState::new(&Vec3::zeros(), &Mat3::identity(), &[0.0; 45]),
            };
            seen[side.index()] = h
                .and_then(|h| h.visibilities_modeled.as_ref())
                .and_then(|v| v.rgb)
                .is_some_and(|v| v > VISIBLE);
            states[side.index()].push(state);
        }
        valid.push(ok);
        in_view.push(seen);
    }
    let features: Vec<_> = cams.iter().map(CameraPose::to_features).collect();
    let clip_id = tar
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut clip = ClipFile::ground_truth(
        clip_id,
        FPS,
        (0..t)
            .map(|f| join_hands(&states[0][f], &states[1][f]))
            .collect(),
        valid,
        features,
        intrinsics.expect("set on the first frame"),
    );
    clip.in_view = in_view;
    Ok(clip)
}
