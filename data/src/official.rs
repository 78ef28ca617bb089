//! The StableHand release's per-clip caches (`../shared/specs/datasets.md` §3): a GT clip NPZ
//! (`clips_gt/<clip>.npz`) and, optionally, the WiLoR proposals of the same clip, read into the
//! clip format every source produces.
//!
//! - GT: `{left,right}_rot_6d` [T,6] are **row** 6D (an all-zero row = absent), `_aa` [T,45],
//!   `_trans` [T,3] MANO `transl`, `_valid` [T]; `cam_rot_6d` [T,6] (R_wc, rows), `cam_trans`
//!   [T,3], `image_intrinsics` [4].
//! - Proposals: `{L,R}_present` [T] (detected iff > 0.5), `_t` [T,3] and `_q` [T,4] (w,x,y,z, used
//!   as stored: the matrix formula without renormalising), `_poses` [T,15,3] or [T,45], optional
//!   `_conf` [T] (else the presence mask). Camera frame.
//! - Without a MANO model the wrist is taken as the MANO `transl` (J0(β) unknown): exact for the
//!   open skeleton, a constant per-clip offset for MANO.
//! - Estimated camera (VGGT-Omega cache, §3.5): `camera_extrinsics` [T,3,4] or [T,4,4]
//!   world-to-camera, rebased on frame 0, inverted, rolled by 90° about z and anchored at the GT
//!   frame-0 pose, with no scale correction. Without the cache the estimated camera is the GT one.
//! - Learned features (§3.2, [`read_release_features`]): the scene cache (`scene_pooled` [N,S],
//!   zero-padded to T) and the visual cache (`L_visual`, `R_visual` [T,V]).
//! - The canonical gravity frame is not applied here (the world stays the dataset's). fps is 30.

use crate::npz::Npz;
use crate::{ClipFile, DataError};
use nalgebra::Matrix4;
use stablehand_geometry::camera::{CameraPose, Intrinsics};
use stablehand_geometry::rotation::{Rot6Convention, matrix_from_6d};
use stablehand_geometry::state::{HandState, STATE_DIM, join_hands};
use stablehand_geometry::{Mat3, Vec3};
use std::path::Path;

const FPS: f64 = 30.0;

/// `key` as [t, w], every value finite.
fn rows<'a>(z: &'a Npz, key: &str, t: usize, w: usize) -> Result<&'a [f64], DataError> {
    let v = z.numbers(key, &[t, w])?;
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(z.field_error(key, format!("non-finite value at frame {}", i / w))),
        None => Ok(v),
    }
}

/// Frames of a clip: the length of `left_valid`.
fn frames(z: &Npz) -> Result<usize, DataError> {
    let a = z.get("left_valid")?;
    Ok(a.len())
}

/// The (w, x, y, z) quaternion → matrix formula, applied to the stored values as they are.
fn quaternion_as_stored(q: &[f64]) -> Mat3 {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    Mat3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

fn hand_gt(z: &Npz, side: &str, t: usize) -> Result<(Vec<HandState>, Vec<bool>), DataError> {
    let r6 = rows(z, &format!("{side}_rot_6d"), t, 6)?;
    let aa = rows(z, &format!("{side}_aa"), t, 45)?;
    let tr = rows(z, &format!("{side}_trans"), t, 3)?;
    let valid = z.numbers(&format!("{side}_valid"), &[t])?;
    let mut states = Vec::with_capacity(t);
    let mut ok = Vec::with_capacity(t);
    for f in 0..t {
        let v: [f64; 6] = std::array::from_fn(|i| r6[f * 6 + i]);
        let theta: [f64; 45] = std::array::from_fn(|i| aa[f * 45 + i]);
        let wrist = Vec3::new(tr[f * 3], tr[f * 3 + 1], tr[f * 3 + 2]);
        match (v.iter().any(|x| *x != 0.0), valid[f] > 0.5) {
            (true, valid) => {
                let r = matrix_from_6d(&v, Rot6Convention::Rows).map_err(|e| {
                    z.field_error(&format!("{side}_rot_6d"), format!("frame {f}: {e}"))
                })?;
                states.push(HandState::new(&wrist, &r, &theta));
                ok.push(valid);
            }
            (false, _) => {
                states.push(HandState::new(&wrist, &Mat3::identity(), &theta));
                ok.push(false);
            }
        }
    }
    Ok((states, ok))
}

/// One hand's proposals over a clip.
#[derive(Default)]
struct Proposals {
    states: Vec<HandState>,
    detected: Vec<bool>,
    confidence: Vec<f64>,
}

fn proposals(z: &Npz, side: &str, t: usize) -> Result<Proposals, DataError> {
    let present = z.numbers(&format!("{side}_present"), &[t])?;
    let tr = rows(z, &format!("{side}_t"), t, 3)?;
    let q = rows(z, &format!("{side}_q"), t, 4)?;
    let key = format!("{side}_poses");
    let poses = z
        .numbers(&key, &[t, 15, 3])
        .or_else(|_| z.numbers(&key, &[t, 45]))?;
    let conf = z.numbers(&format!("{side}_conf"), &[t]).ok();
    let mut out = Proposals::default();
    for f in 0..t {
        let det = present[f] > 0.5;
        let theta: [f64; 45] = std::array::from_fn(|i| poses[f * 45 + i]);
        let r = quaternion_as_stored(&q[f * 4..f * 4 + 4]);
        let p = Vec3::new(tr[f * 3], tr[f * 3 + 1], tr[f * 3 + 2]);
        out.states.push(HandState::new(&p, &r, &theta));
        out.detected.push(det);
        // The release zeroes the confidence where the hand is not detected.
        out.confidence.push(match (det, conf) {
            (false, _) => 0.0,
            (true, Some(c)) => c[f],
            (true, None) => 1.0,
        });
    }
    Ok(out)
}

/// The estimated camera track of §3.5 from a VGGT-Omega cache, anchored at `gt0` (the GT pose of
/// frame 0, in the same world as the GT).
fn estimated_cameras(z: &Npz, t: usize, gt0: &CameraPose) -> Result<Vec<CameraPose>, DataError> {
    let key = "camera_extrinsics";
    let (rows_per, e) = match z.numbers(key, &[t, 3, 4]) {
        Ok(e) => (3, e),
        Err(_) => (4, z.numbers(key, &[t, 4, 4])?),
    };
    if let Some(i) = e.iter().position(|x| !x.is_finite()) {
        let frame = i / (rows_per * 4);
        return Err(z.field_error(key, format!("non-finite value at frame {frame}")));
    }
    let w2c = |f: usize| {
        let mut m = Matrix4::<f64>::identity();
        for r in 0..3 {
            for c in 0..4 {
                m[(r, c)] = e[f * rows_per * 4 + r * 4 + c];
            }
        }
        m
    };
    // 1. Rebase on frame 0 unless it is already the identity (atol 1e-6).
    let first = w2c(0);
    let rebase = (first - Matrix4::identity()).amax() > 1e-6;
    let inv0 = rigid_inverse(&first);
    // 3. The 90° roll R̄ = [[0,−1,0],[1,0,0],[0,0,1]] between the two camera conventions.
    let roll = Mat3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    (0..t)
        .map(|f| {
            let w = if rebase { w2c(f) * inv0 } else { w2c(f) };
            // 2. Camera-to-world, then R̄ᵀ·C2W·R̄ on its rotation and translation.
            let c2w = rigid_inverse(&w);
            let r: Mat3 = roll.transpose() * c2w.fixed_view::<3, 3>(0, 0) * roll;
            let c: Vec3 = roll.transpose() * c2w.fixed_view::<3, 1>(0, 3);
            // 4. Anchored: T = [R_wc(0) | c(0)]_GT · C2W.
            let rotation = gt0.rotation * r;
            if rotation.determinant() < 0.5 {
                return Err(z.field_error(key, format!("frame {f}: not a rotation")));
            }
            Ok(CameraPose {
                rotation,
                centre: gt0.rotation * c + gt0.centre,
            })
        })
        .collect()
}

/// [R | t]⁻¹ = [Rᵀ | −Rᵀt] of a rigid 4×4 (the bottom row is taken to be 0 0 0 1).
fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// A release clip: `gt` (the `clips_gt` NPZ), optionally `wilor` (its proposals; without them
/// the clip has no observations, every frame undetected) and `camera` (its VGGT-Omega camera
/// cache, the estimated camera; without it the GT camera).
pub fn read_release_clip(
    gt: &Path,
    wilor: Option<&Path>,
    camera: Option<&Path>,
) -> Result<ClipFile, DataError> {
    let read = |p: Option<&Path>| p.map(Npz::read).transpose();
    decode_release_clip(
        &Npz::read(gt)?,
        read(wilor)?.as_ref(),
        read(camera)?.as_ref(),
    )
}

/// [`read_release_clip`] of archives already read (from a directory or an object store); the
/// clip id is the GT archive's file stem.
pub fn decode_release_clip(
    z: &Npz,
    wilor: Option<&Npz>,
    camera: Option<&Npz>,
) -> Result<ClipFile, DataError> {
    let t = frames(z)?;
    let (left, lv) = hand_gt(z, "left", t)?;
    let (right, rv) = hand_gt(z, "right", t)?;
    let cr = rows(z, "cam_rot_6d", t, 6)?;
    let ct = rows(z, "cam_trans", t, 3)?;
    let mut cams = Vec::with_capacity(t);
    for f in 0..t {
        let v: [f64; 6] = std::array::from_fn(|i| cr[f * 6 + i]);
        let rotation = matrix_from_6d(&v, Rot6Convention::Rows)
            .map_err(|e| z.field_error("cam_rot_6d", format!("frame {f}: {e}")))?;
        let pose = CameraPose {
            rotation,
            centre: Vec3::new(ct[f * 3], ct[f * 3 + 1], ct[f * 3 + 2]),
        };
        cams.push(pose);
    }
    let estimated = match (camera, cams.first()) {
        (Some(cam), Some(gt0)) => estimated_cameras(cam, t, gt0)?,
        // No frames: nothing to anchor, nothing to estimate.
        _ => cams.clone(),
    };
    let k = z.numbers("image_intrinsics", &[4])?;
    let (obs, detected, confidence) = match wilor {
        Some(w) => {
            let (l, r) = (proposals(w, "L", t)?, proposals(w, "R", t)?);
            (
                (0..t)
                    .map(|f| join_hands(&l.states[f], &r.states[f]))
                    .collect(),
                (0..t).map(|f| [l.detected[f], r.detected[f]]).collect(),
                (0..t).map(|f| [l.confidence[f], r.confidence[f]]).collect(),
            )
        }
        None => (
            vec![[0.0; STATE_DIM]; t],
            vec![[false; 2]; t],
            vec![[0.0; 2]; t],
        ),
    };
    // Shape, when the GT clip has it: both hands or neither.
    let betas = match (
        z.arrays.contains_key("left_betas"),
        z.arrays.contains_key("right_betas"),
    ) {
        (false, false) => None,
        _ => {
            let (l, r) = (
                z.numbers("left_betas", &[10])?,
                z.numbers("right_betas", &[10])?,
            );
            Some(std::array::from_fn(|i| {
                if i < 10 {
                    l[i] as f32
                } else {
                    r[i - 10] as f32
                }
            }))
        }
    };
    let clip_id = Path::new(&z.file)
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut c = ClipFile::ground_truth(
        clip_id,
        FPS,
        (0..t).map(|f| join_hands(&left[f], &right[f])).collect(),
        (0..t).map(|f| [lv[f], rv[f]]).collect(),
        cams.iter().map(CameraPose::to_features).collect(),
        Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            width: 2.0 * k[2],
            height: 2.0 * k[3],
        },
    );
    c.cam_est = estimated.iter().map(CameraPose::to_features).collect();
    c.obs_cam = obs;
    c.detected = detected;
    c.confidence = confidence;
    c.betas = betas;
    Ok(c)
}

/// The key of the scene-feature cache in the released models (`scene_feat_key`).
pub const SCENE_KEY: &str = "scene_pooled";

/// Add a release clip's learned features (datasets.md §3.2): the scene cache `scene` (`key`,
/// [N,S] with N ≤ T, zero-padded to T), the visual cache `visual` (`L_visual`, `R_visual`
/// [T,V] each, stacked per frame as [left, right]) and the depth-signal cache `depth`
/// (`depth_signal` [≥T,2,3]).
pub fn read_release_features(
    c: &mut ClipFile,
    scene: Option<(&Path, &str)>,
    visual: Option<&Path>,
    depth: Option<&Path>,
) -> Result<(), DataError> {
    let read = |p: Option<&Path>| p.map(Npz::read).transpose();
    let scene = match scene {
        Some((p, key)) => Some((Npz::read(p)?, key)),
        None => None,
    };
    decode_release_features(
        c,
        scene.as_ref().map(|(z, key)| (z, *key)),
        read(visual)?.as_ref(),
        read(depth)?.as_ref(),
    )
}

/// [`read_release_features`] of archives already read.
pub fn decode_release_features(
    c: &mut ClipFile,
    scene: Option<(&Npz, &str)>,
    visual: Option<&Npz>,
    depth: Option<&Npz>,
) -> Result<(), DataError> {
    let t = c.frames();
    if let Some(z) = depth {
        // `depth_signal` [≥T, 2, 3], finite; frames past the clip are ignored.
        let v = z.numbers("depth_signal", &[usize::MAX, 2, 3])?;
        let n = v.len() / 6;
        if n < t {
            return Err(z.field_error("depth_signal", format!("{n} frames, but the clip has {t}")));
        }
        if let Some(i) = v[..6 * t].iter().position(|x| !x.is_finite()) {
            return Err(z.field_error(
                "depth_signal",
                format!("non-finite value at frame {}", i / 6),
            ));
        }
        c.depth = Some(
            (0..t)
                .map(|f| {
                    std::array::from_fn(|h| std::array::from_fn(|k| v[f * 6 + h * 3 + k] as f32))
                })
                .collect(),
        );
    }
    if let Some((z, key)) = scene {
        let (v, w) = z.features(key, &[usize::MAX, usize::MAX])?;
        let n = v.len() / w;
        if n > t {
            return Err(z.field_error(key, format!("{n} frames, but the clip has {t}")));
        }
        let mut rows: Vec<Vec<f32>> = v.chunks(w).map(<[f32]>::to_vec).collect();
        rows.resize(t, vec![0.0; w]);
        c.scene = Some(rows);
    }
    if let Some(z) = visual {
        let (l, wl) = z.features("L_visual", &[t, usize::MAX])?;
        let (r, wr) = z.features("R_visual", &[t, usize::MAX])?;
        if wl != wr {
            return Err(z.field_error("R_visual", format!("width {wr}, but L_visual has {wl}")));
        }
        c.visual = Some(
            l.chunks(wl)
                .zip(r.chunks(wr))
                .map(|(a, b)| [a.to_vec(), b.to_vec()])
                .collect(),
        );
    }
    Ok(())
}
