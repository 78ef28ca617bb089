//! Raw ARCTIC sequences (`raw_seqs/sXX/<seq>.*`, `../shared/specs/datasets.md` §1.1), read into
//! the clip format every source produces.
//!
//! - `<seq>.mano.npy`: a pickled dict (`np.save` of a dict, read by the safe pickle reader) with
//!   `right`, `left`, each `rot` [F,3] (axis-angle, world), `pose` [F,45] (axis-angle relative to
//!   MANO's hands_mean), `trans` [F,3] (metres), `shape` [10], `fitting_err` [F].
//! - `<seq>.egocam.dist.npy`: a pickled dict with `R_k_cam_np` [F,3,3] and `T_k_cam_np` [F,3,1]
//!   (world → egocentric camera, x_c = R x_w + T) and `intrinsics` [3,3].
//!
//! The first and last [`SKIP`] frames are dropped, as ARCTIC's split builder does ("images may
//! be entirely black"). With a MANO model (`flat_hand_mean=False`, both sides, no left patch,
//! as ARCTIC uses) the wrist is J0(β) + `trans` and the articulation `pose` + hands_mean;
//! without one the wrist is `trans` and the articulation `pose` as stored (said in the clip's
//! provenance by the caller). Raw ARCTIC has no hand estimator output: every frame is
//! undetected until an estimator node supplies proposals. GT is valid on every frame (motion
//! capture); `in_view` is whether the wrist projects inside the 2800×2000 egocentric image
//! (pinhole, distortion ignored). World frame as stored (Z-up); 30 fps.

use crate::npy::read_object_npy;
use crate::pickle::Value;
use crate::{ClipFile, DataError};
use stablehand_geometry::camera::{CameraPose, Intrinsics};
use stablehand_geometry::mano::{ManoHands, PoseSpace};
use stablehand_geometry::rotation::axis_angle_to_matrix;
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::state::{HandState, join_hands};
use stablehand_geometry::{Mat3, Vec3};
use std::path::Path;

/// Frames dropped at each end of a sequence.
pub const SKIP: usize = 10;
const FPS: f64 = 30.0;
/// The egocentric view's image size (view 0).
const EGO_SIZE: (f64, f64) = (2800.0, 2000.0);

/// The dict an ARCTIC `.npy` holds.
fn read_dict(path: &Path) -> Result<Value, DataError> {
    let bytes = crate::read_file(path)?;
    let name = path.display().to_string();
    let bad = |why: String| DataError::Format {
        file: name.clone(),
        why,
    };
    let items = read_object_npy(&bytes, &name)?
        .object_items()
        .map_err(bad)?;
    match items.into_iter().next() {
        Some(d @ Value::Dict(_)) => Ok(d),
        _ => Err(bad("the object array does not hold a dict".into())),
    }
}

/// `dict[key]` as numbers of `shape` (`None` in `shape`: any length, checked later), finite.
fn numbers(
    dict: &Value,
    key: &str,
    shape: &[Option<usize>],
    file: &Path,
) -> Result<(Vec<usize>, Vec<f64>), DataError> {
    let field = |why: String| DataError::Field {
        file: file.display().to_string(),
        key: key.to_string(),
        why,
    };
    let v = dict.get_path(key).ok_or_else(|| DataError::MissingKey {
        file: file.display().to_string(),
        key: key.to_string(),
    })?;
    let a = v.to_array().map_err(field)?;
    let ok = a.shape.len() == shape.len()
        && a.shape
            .iter()
            .zip(shape)
            .all(|(d, s)| s.is_none_or(|s| s == *d));
    if !ok {
        let want: Vec<String> = shape
            .iter()
            .map(|s| s.map_or("F".into(), |s| s.to_string()))
            .collect();
        return Err(field(format!(
            "shape {:?}, expected [{}]",
            a.shape,
            want.join(", ")
        )));
    }
    let data = a
        .as_f64()
        .ok_or_else(|| field("not numeric".into()))?
        .to_vec();
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        let per = data.len() / a.shape.first().copied().unwrap_or(1).max(1);
        return Err(field(format!(
            "non-finite value at frame {}",
            i / per.max(1)
        )));
    }
    Ok((a.shape, data))
}

/// One hand's GT states over frames `range`.
fn hand(
    mano: &Value,
    side: Side,
    range: std::ops::Range<usize>,
    frames: usize,
    model: Option<&ManoHands>,
    file: &Path,
) -> Result<Vec<HandState>, DataError> {
    let s = ["left", "right"][side.index()];
    let k = |name: &str| format!("{s}.{name}");
    let (_, rot) = numbers(mano, &k("rot"), &[Some(frames), Some(3)], file)?;
    let (_, pose) = numbers(mano, &k("pose"), &[Some(frames), Some(45)], file)?;
    let (_, trans) = numbers(mano, &k("trans"), &[Some(frames), Some(3)], file)?;
    let (_, shape) = numbers(mano, &k("shape"), &[Some(10)], file)?;
    let j0 = model.map_or_else(Vec3::zeros, |m| m.side(side).j0(&shape));
    range
        .map(|f| {
            let v3 = |a: &[f64]| Vec3::new(a[f * 3], a[f * 3 + 1], a[f * 3 + 2]);
            let p = &pose[f * 45..(f + 1) * 45];
            let theta: [f64; 45] = match model {
                Some(m) => m
                    .side(side)
                    .full_theta(p, PoseSpace::AxisAngle)
                    .map_err(|e| DataError::Field {
                        file: file.display().to_string(),
                        key: k("pose"),
                        why: e.to_string(),
                    })?,
                None => p.try_into().expect("45 values"),
            };
            Ok(HandState::new(
                &(j0 + v3(&trans)),
                &axis_angle_to_matrix(&v3(&rot)),
                &theta,
            ))
        })
        .collect()
}

/// The clip id of the sequence whose MANO file is `mano_npy`: `<subject>_<seq>` for
/// `<subject>/<seq>.mano.npy` (e.g. `s05_box_grab_01`); `None` for a file not so named.
pub fn clip_id(mano_npy: &Path) -> Option<String> {
    let seq = mano_npy.file_name()?.to_str()?.strip_suffix(".mano.npy")?;
    Some(match mano_npy.parent().and_then(|d| d.file_name()) {
        Some(subject) => format!("{}_{seq}", subject.to_string_lossy()),
        None => seq.to_string(),
    })
}

/// The sequence whose MANO file is `mano_npy` (`<dir>/<seq>.mano.npy`; the camera is
/// `<dir>/<seq>.egocam.dist.npy`). The clip id is `<subject>_<seq>` (e.g. `s05_box_grab_01`).
pub fn read_arctic_sequence(
    mano_npy: &Path,
    model: Option<&ManoHands>,
) -> Result<ClipFile, DataError> {
    let name = mano_npy
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(|n| n.strip_suffix(".mano.npy"))
        .ok_or_else(|| DataError::Format {
            file: mano_npy.display().to_string(),
            why: "not a <seq>.mano.npy file".into(),
        })?;
    let egocam_path = mano_npy.with_file_name(format!("{name}.egocam.dist.npy"));
    let mano = read_dict(mano_npy)?;
    let egocam = read_dict(&egocam_path)?;
    let (shape, _) = numbers(&mano, "right.rot", &[None, Some(3)], mano_npy)?;
    let frames = shape[0];
    if frames <= 2 * SKIP {
        return Err(DataError::Format {
            file: mano_npy.display().to_string(),
            why: format!("{frames} frames: none left after dropping {SKIP} at each end"),
        });
    }
    let range = SKIP..frames - SKIP;
    let t = range.len();
    let left = hand(&mano, Side::Left, range.clone(), frames, model, mano_npy)?;
    let right = hand(&mano, Side::Right, range.clone(), frames, model, mano_npy)?;
    let (_, r) = numbers(
        &egocam,
        "R_k_cam_np",
        &[Some(frames), Some(3), Some(3)],
        &egocam_path,
    )?;
    let (_, tr) = numbers(
        &egocam,
        "T_k_cam_np",
        &[Some(frames), Some(3), Some(1)],
        &egocam_path,
    )?;
    let (_, k) = numbers(&egocam, "intrinsics", &[Some(3), Some(3)], &egocam_path)?;
    let intrinsics = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        width: EGO_SIZE.0,
        height: EGO_SIZE.1,
    };
    let cams: Vec<CameraPose> = range
        .clone()
        .map(|f| {
            // x_c = R x_w + T  ⇒  R_wc = Rᵀ, centre = −Rᵀ T.
            let r_cw = Mat3::from_row_slice(&r[f * 9..(f + 1) * 9]);
            let t_cw = Vec3::new(tr[f * 3], tr[f * 3 + 1], tr[f * 3 + 2]);
            CameraPose {
                rotation: r_cw.transpose(),
                centre: -(r_cw.transpose() * t_cw),
            }
        })
        .collect();
    let in_view = (0..t)
        .map(|f| {
            [&left[f], &right[f]].map(|h| {
                intrinsics
                    .project(&cams[f].world_to_camera(&h.wrist()))
                    .is_some_and(|uv| intrinsics.contains(uv))
            })
        })
        .collect();
    let features: Vec<_> = cams.iter().map(CameraPose::to_features).collect();
    let mut clip = ClipFile::ground_truth(
        clip_id(mano_npy).unwrap_or_else(|| name.to_string()),
        FPS,
        (0..t).map(|f| join_hands(&left[f], &right[f])).collect(),
        vec![[true; 2]; t],
        features,
        intrinsics,
    );
    clip.in_view = in_view;
    Ok(clip)
}

/// The `*.mano.npy` files under `dir` (a `raw_seqs` directory or one subject's), sorted.
pub fn sequences(dir: &Path) -> Result<Vec<std::path::PathBuf>, DataError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).map_err(|e| DataError::io(&d, e))? {
            let p = e.map_err(|e| DataError::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().ends_with(".mano.npy") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}
