//! The on-disk clip format: one `.npz` per clip, written by `stablehand synth` and read by the
//! pipeline. Layout (T frames; `[_, 2]` is left, right; state layout in `stablehand-geometry`):
//!
//! | key | dtype, shape | meaning |
//! |---|---|---|
//! | `format` | str | `"stablehand-clip"` |
//! | `version` | int64 [] | [`CLIP_FORMAT_VERSION`] |
//! | `clip_id` | str | clip id |
//! | `fps` | float64 [] | frames per second |
//! | `gt_state` | float64 [T, 108] | GT world state (wrist, 6D columns, θ45 per hand) |
//! | `gt_valid` | bool [T, 2] | GT validity (the metric mask) |
//! | `obs_cam` | float64 [T, 108] | estimator output in the camera frame; 0 where undetected |
//! | `detected` | bool [T, 2] | detection flag δ |
//! | `confidence` | float32 [T, 2] | estimator confidence, 0 where undetected |
//! | `cam_gt`, `cam_est` | float64 [T, 9] | camera-to-world pose g = [R_wc cols 0–1, centre] |
//! | `intrinsics` | float64 [6] | fx, fy, cx, cy, width, height (pixels) |
//! | `in_view`, `occluded`, `locked` | bool [T, 2] | what the simulator did (synthetic only) |
//! | `flipped` | bool [T] | handedness swapped this frame (synthetic only) |

use crate::DataError;
use crate::array::{Array, Dtype};
use crate::npz::Npz;
use stablehand_geometry::camera::{CAMERA_DIM, CameraPose, Intrinsics};
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};
use stablehand_synth::Clip;
use std::path::Path;

pub const CLIP_FORMAT: &str = "stablehand-clip";
/// The highest frame rate a clip may state.
pub const MAX_FPS: f64 = 1000.0;
/// How far a hand may be from its camera, in metres (a farther one is a file in another unit).
pub const MAX_REACH_M: f64 = 20.0;
pub const CLIP_FORMAT_VERSION: i64 = 1;

/// A clip as stored: plain arrays, validated on read.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipFile {
    pub clip_id: String,
    pub fps: f64,
    pub gt_state: Vec<[f64; STATE_DIM]>,
    pub gt_valid: Vec<[bool; 2]>,
    pub obs_cam: Vec<[f64; STATE_DIM]>,
    pub detected: Vec<[bool; 2]>,
    pub confidence: Vec<[f64; 2]>,
    pub cam_gt: Vec<[f64; CAMERA_DIM]>,
    pub cam_est: Vec<[f64; CAMERA_DIM]>,
    pub intrinsics: Intrinsics,
    pub in_view: Vec<[bool; 2]>,
    pub occluded: Vec<[bool; 2]>,
    pub locked: Vec<[bool; 2]>,
    pub flipped: Vec<bool>,
    /// The geometry model's scene token s_t per frame ([T][S]), when the source has one.
    pub scene: Option<Vec<Vec<f32>>>,
    /// The estimator's visual feature f per frame and hand ([T][2][V], left first), when the
    /// source has one.
    pub visual: Option<Vec<[Vec<f32>; 2]>>,
    /// MANO shape [left 10 ; right 10], when the source has it (release GT clips).
    pub betas: Option<[f32; 20]>,
    /// The release's per-hand depth cues ([T][2][3], left first: `depth_signal`).
    pub depth: Option<Vec<[[f32; 3]; 2]>>,
}

impl ClipFile {
    pub fn frames(&self) -> usize {
        self.gt_state.len()
    }

    /// A clip of ground truth only, seen by `cameras` (camera-to-world features; the estimated
    /// track is the true one): no hand detected, every hand in view, no event flags, no
    /// features. Sources then fill in what they have.
    pub fn ground_truth(
        clip_id: String,
        fps: f64,
        gt_state: Vec<[f64; STATE_DIM]>,
        gt_valid: Vec<[bool; 2]>,
        cameras: Vec<[f64; CAMERA_DIM]>,
        intrinsics: Intrinsics,
    ) -> Self {
        let t = gt_state.len();
        Self {
            clip_id,
            fps,
            gt_state,
            gt_valid,
            obs_cam: vec![[0.0; STATE_DIM]; t],
            detected: vec![[false; 2]; t],
            confidence: vec![[0.0; 2]; t],
            cam_gt: cameras.clone(),
            cam_est: cameras,
            intrinsics,
            in_view: vec![[true; 2]; t],
            occluded: vec![[false; 2]; t],
            locked: vec![[false; 2]; t],
            flipped: vec![false; t],
            scene: None,
            visual: None,
            betas: None,
            depth: None,
        }
    }

    pub fn from_synth(c: &Clip) -> Self {
        let o = &c.observations;
        let ev = |f: fn(&stablehand_synth::observe::Events) -> bool| -> Vec<[bool; 2]> {
            o.events.iter().map(|e| [f(&e[0]), f(&e[1])]).collect()
        };
        let join = |p: &[stablehand_geometry::HandState; 2]| {
            stablehand_geometry::state::join_hands(&p[0], &p[1])
        };
        Self {
            clip_id: c.id.clone(),
            fps: c.fps,
            gt_state: c.gt.iter().map(join).collect(),
            gt_valid: c.gt_valid.clone(),
            obs_cam: o.obs_cam.iter().map(join).collect(),
            detected: o.detected.clone(),
            confidence: o.confidence.clone(),
            cam_gt: c.cam_gt.iter().map(CameraPose::to_features).collect(),
            cam_est: o.cam_est.iter().map(CameraPose::to_features).collect(),
            intrinsics: c.intrinsics,
            in_view: ev(|e| e.in_view),
            occluded: ev(|e| e.occluded),
            locked: ev(|e| e.locked),
            flipped: o.flipped.clone(),
            scene: None,
            visual: None,
            betas: None,
            depth: None,
        }
    }

    pub fn to_npz(&self) -> Npz {
        let t = self.frames();
        let mut z = Npz::new(format!("{}.npz", self.clip_id));
        let rows = |v: &[[f64; STATE_DIM]]| v.iter().flatten().copied().collect::<Vec<_>>();
        let cams = |v: &[[f64; CAMERA_DIM]]| v.iter().flatten().copied().collect::<Vec<_>>();
        let pairs = |v: &[[bool; 2]]| {
            Array::bools(&[t, 2], &v.iter().flatten().copied().collect::<Vec<_>>())
        };
        let k = &self.intrinsics;
        z.insert("format", Array::string(CLIP_FORMAT));
        z.insert(
            "version",
            Array::num(&[], Dtype::I64, vec![CLIP_FORMAT_VERSION as f64]),
        );
        z.insert("clip_id", Array::string(&self.clip_id));
        z.insert("fps", Array::f64(&[], vec![self.fps]));
        z.insert(
            "gt_state",
            Array::f64(&[t, STATE_DIM], rows(&self.gt_state)),
        );
        z.insert("gt_valid", pairs(&self.gt_valid));
        z.insert("obs_cam", Array::f64(&[t, STATE_DIM], rows(&self.obs_cam)));
        z.insert("detected", pairs(&self.detected));
        z.insert(
            "confidence",
            Array::num(
                &[t, 2],
                Dtype::F32,
                self.confidence.iter().flatten().copied().collect(),
            ),
        );
        z.insert("cam_gt", Array::f64(&[t, CAMERA_DIM], cams(&self.cam_gt)));
        z.insert("cam_est", Array::f64(&[t, CAMERA_DIM], cams(&self.cam_est)));
        z.insert(
            "intrinsics",
            Array::f64(&[6], vec![k.fx, k.fy, k.cx, k.cy, k.width, k.height]),
        );
        z.insert("in_view", pairs(&self.in_view));
        z.insert("occluded", pairs(&self.occluded));
        z.insert("locked", pairs(&self.locked));
        z.insert("flipped", Array::bools(&[t], &self.flipped));
        if let Some(sc) = &self.scene {
            let w = sc.first().map_or(0, Vec::len);
            let v = sc.iter().flatten().map(|&x| f64::from(x)).collect();
            z.insert("scene", Array::num(&[t, w], Dtype::F32, v));
        }
        if let Some(vi) = &self.visual {
            let w = vi.first().map_or(0, |f| f[0].len());
            let v = vi
                .iter()
                .flatten()
                .flatten()
                .map(|&x| f64::from(x))
                .collect();
            z.insert("visual", Array::num(&[t, 2, w], Dtype::F32, v));
        }
        if let Some(b) = &self.betas {
            z.insert(
                "betas",
                Array::num(&[20], Dtype::F32, b.iter().map(|&x| f64::from(x)).collect()),
            );
        }
        if let Some(d) = &self.depth {
            let v = d
                .iter()
                .flatten()
                .flatten()
                .map(|&x| f64::from(x))
                .collect();
            z.insert("depth_signal", Array::num(&[t, 2, 3], Dtype::F32, v));
        }
        z
    }

    pub fn write(&self, path: &Path) -> Result<(), DataError> {
        self.to_npz().write(path)
    }

    pub fn read(path: &Path) -> Result<Self, DataError> {
        Self::from_npz(&Npz::read(path)?)
    }

    /// Validate and decode. Errors name the file and the key.
    pub fn from_npz(z: &Npz) -> Result<Self, DataError> {
        let format = z.get("format")?.as_str().unwrap_or_default().to_string();
        if format != CLIP_FORMAT {
            return Err(z.field_error(
                "format",
                format!("expected '{CLIP_FORMAT}', got '{format}'"),
            ));
        }
        let version = z.numbers("version", &[])?[0] as i64;
        if version != CLIP_FORMAT_VERSION {
            return Err(z.field_error(
                "version",
                format!("unsupported clip format version {version} (this build reads {CLIP_FORMAT_VERSION})"),
            ));
        }
        let clip_id = z
            .get("clip_id")?
            .as_str()
            .ok_or_else(|| z.field_error("clip_id", "expected a string".into()))?
            .to_string();
        let gt = z.numbers("gt_state", &[usize::MAX, STATE_DIM])?;
        let t = gt.len() / STATE_DIM;
        let finite = |key: &str, v: &[f64]| -> Result<(), DataError> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(z.field_error(key, format!("non-finite value at flat index {i}"))),
                None => Ok(()),
            }
        };
        let rows = |key: &str| -> Result<Vec<[f64; STATE_DIM]>, DataError> {
            let v = z.numbers(key, &[t, STATE_DIM])?;
            finite(key, v)?;
            Ok(v.chunks(STATE_DIM)
                .map(|c| c.try_into().expect("chunk of STATE_DIM"))
                .collect())
        };
        let cams = |key: &str| -> Result<Vec<[f64; CAMERA_DIM]>, DataError> {
            let v = z.numbers(key, &[t, CAMERA_DIM])?;
            finite(key, v)?;
            Ok(v.chunks(CAMERA_DIM)
                .map(|c| c.try_into().expect("chunk of CAMERA_DIM"))
                .collect())
        };
        // Flags are 0 or 1: anything else is a field written wrong, not a truth value.
        let flags = |key: &str, shape: &[usize]| -> Result<Vec<bool>, DataError> {
            let v = z.numbers(key, shape)?;
            match v.iter().position(|&x| x != 0.0 && x != 1.0) {
                Some(i) => Err(z.field_error(
                    key,
                    format!("a flag of {} at flat index {i} (flags are 0 or 1)", v[i]),
                )),
                None => Ok(v.iter().map(|&x| x == 1.0).collect()),
            }
        };
        let pairs = |key: &str| -> Result<Vec<[bool; 2]>, DataError> {
            Ok(flags(key, &[t, 2])?
                .chunks(2)
                .map(|c| [c[0], c[1]])
                .collect())
        };
        let fps = z.numbers("fps", &[])?[0];
        if !(fps > 0.0 && fps <= MAX_FPS) {
            return Err(z.field_error("fps", format!("must be in (0, {MAX_FPS}], got {fps}")));
        }
        let conf = z.numbers("confidence", &[t, 2])?;
        finite("confidence", conf)?;
        let k = z.numbers("intrinsics", &[6])?;
        finite("intrinsics", k)?;
        if [k[0], k[1], k[4], k[5]].iter().any(|&v| v <= 0.0) {
            return Err(z.field_error(
                "intrinsics",
                format!("fx, fy, width and height must be positive, got {k:?}"),
            ));
        }
        // Optional learned features: [T, W] (scene) or [T, 2, W] (visual).
        let features =
            |key: &str, shape: &[usize]| -> Result<Option<(Vec<f32>, usize)>, DataError> {
                if z.arrays.contains_key(key) {
                    z.features(key, shape).map(Some)
                } else {
                    Ok(None)
                }
            };
        let scene = features("scene", &[t, usize::MAX])?
            .map(|(v, w)| v.chunks(w).map(<[f32]>::to_vec).collect());
        let visual = features("visual", &[t, 2, usize::MAX])?.map(|(v, w)| {
            v.chunks(2 * w)
                .map(|f| [f[..w].to_vec(), f[w..].to_vec()])
                .collect()
        });
        let betas = features("betas", &[20])?.map(|(v, _)| std::array::from_fn(|i| v[i]));
        let depth = features("depth_signal", &[t, 2, 3])?.map(|(v, _)| {
            v.chunks(6)
                .map(|f| std::array::from_fn(|h| std::array::from_fn(|k| f[3 * h + k])))
                .collect()
        });
        let cam_gt = cams("cam_gt")?;
        let cam_est = cams("cam_est")?;
        for (key, track) in [("cam_gt", &cam_gt), ("cam_est", &cam_est)] {
            if let Some((f, why)) = track.iter().enumerate().find_map(|(f, c)| {
                stablehand_geometry::rotation::check_columns(&c[0..3], &c[3..6])
                    .err()
                    .map(|e| (f, e))
            }) {
                return Err(z.field_error(key, format!("frame {f}: {why}")));
            }
        }
        let gt_state = rows("gt_state")?;
        let gt_valid = pairs("gt_valid")?;
        let obs_cam = rows("obs_cam")?;
        let detected = pairs("detected")?;
        // Metres: a hand more than MAX_REACH_M from its camera is a file in another unit.
        let far = |key: &str, f: usize, h: usize, d: f64| {
            z.field_error(
                key,
                format!(
                    "frame {f}: hand {h} is {d:.0} m from the camera (more than {MAX_REACH_M} m: \
                     are the positions in metres?)"
                ),
            )
        };
        for (f, (x, v)) in gt_state.iter().zip(&gt_valid).enumerate() {
            for h in (0..2).filter(|&h| v[h]) {
                let p = &x[h * HAND_DIM..h * HAND_DIM + 3];
                let c = &cam_gt[f][6..9];
                let d =
                    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
                if d > MAX_REACH_M {
                    return Err(far("gt_state", f, h, d));
                }
            }
        }
        for (f, (x, v)) in obs_cam.iter().zip(&detected).enumerate() {
            for h in (0..2).filter(|&h| v[h]) {
                let p = &x[h * HAND_DIM..h * HAND_DIM + 3];
                let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                if d > MAX_REACH_M {
                    return Err(far("obs_cam", f, h, d));
                }
            }
        }
        Ok(Self {
            betas,
            depth,
            clip_id,
            fps,
            gt_state,
            gt_valid,
            obs_cam,
            detected,
            confidence: conf.chunks(2).map(|c| [c[0], c[1]]).collect(),
            cam_gt,
            cam_est,
            intrinsics: Intrinsics {
                fx: k[0],
                fy: k[1],
                cx: k[2],
                cy: k[3],
                width: k[4],
                height: k[5],
            },
            in_view: pairs("in_view")?,
            occluded: pairs("occluded")?,
            locked: pairs("locked")?,
            flipped: flags("flipped", &[t])?,
            scene,
            visual,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_synth::{SynthConfig, generate_clip};

    fn sample() -> ClipFile {
        let cfg = SynthConfig {
            seed: 3,
            frames: 40,
            ..SynthConfig::default()
        };
        ClipFile::from_synth(&generate_clip(&cfg, 0))
    }

    #[test]
    fn round_trip_through_bytes() {
        let c = sample();
        let z = Npz::from_bytes(&c.to_npz().to_bytes().unwrap(), "c.npz").unwrap();
        let back = ClipFile::from_npz(&z).unwrap();
        // confidence is stored as float32.
        for (a, b) in back.confidence.iter().zip(&c.confidence) {
            assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
        }
        assert_eq!(
            ClipFile {
                confidence: c.confidence.clone(),
                ..back
            },
            c
        );
    }

    #[test]
    fn features_round_trip_and_bad_ones_name_the_key() {
        let mut c = sample();
        let t = c.frames();
        // Values exact in f32, distinct per frame, hand and index.
        c.scene = Some((0..t).map(|f| vec![f as f32, 0.5, -2.0]).collect());
        c.visual = Some(
            (0..t)
                .map(|f| [vec![f as f32, 1.0], vec![-(f as f32), 2.0]])
                .collect(),
        );
        let z = Npz::from_bytes(&c.to_npz().to_bytes().unwrap(), "c.npz").unwrap();
        let back = ClipFile::from_npz(&z).unwrap();
        assert_eq!(back.scene, c.scene);
        assert_eq!(back.visual, c.visual);
        for (key, a) in [
            ("scene", Array::f64(&[t - 1, 3], vec![0.0; (t - 1) * 3])),
            ("visual", Array::f64(&[t, 3, 2], vec![0.0; t * 6])),
            ("scene", Array::f64(&[t, 0], vec![])),
        ] {
            let mut z = z.clone();
            z.insert(key, a);
            let err = ClipFile::from_npz(&z).unwrap_err().to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
    }

    #[test]
    fn malformed_clips_name_the_field() {
        let base = sample().to_npz();
        type Mutation = Box<dyn Fn(&mut Npz)>;
        let cases: Vec<(&str, Mutation)> = vec![
            (
                "gt_state",
                Box::new(|z: &mut Npz| {
                    z.arrays.remove("gt_state");
                }),
            ),
            (
                "obs_cam",
                Box::new(|z: &mut Npz| {
                    z.insert("obs_cam", Array::f64(&[40, 107], vec![0.0; 40 * 107]))
                }),
            ),
            (
                "cam_est",
                Box::new(|z: &mut Npz| {
                    let mut v = vec![0.0; 40 * 9];
                    v[5] = f64::NAN;
                    z.insert("cam_est", Array::f64(&[40, 9], v));
                }),
            ),
            (
                "version",
                Box::new(|z: &mut Npz| {
                    z.insert("version", Array::num(&[], Dtype::I64, vec![99.0]))
                }),
            ),
            (
                "format",
                Box::new(|z: &mut Npz| z.insert("format", Array::string("other"))),
            ),
            (
                "fps",
                Box::new(|z: &mut Npz| z.insert("fps", Array::f64(&[], vec![0.0]))),
            ),
            // Issue 32: values a reader used to take.
            (
                "fps",
                Box::new(|z: &mut Npz| z.insert("fps", Array::f64(&[], vec![1e6]))),
            ),
            (
                "intrinsics",
                Box::new(|z: &mut Npz| z.insert("intrinsics", Array::f64(&[6], vec![0.0; 6]))),
            ),
            (
                "detected",
                Box::new(|z: &mut Npz| z.insert("detected", Array::f64(&[40, 2], vec![2.0; 80]))),
            ),
            (
                "cam_gt",
                Box::new(|z: &mut Npz| {
                    let mut v = z.get("cam_gt").unwrap().as_f64().unwrap().to_vec();
                    v.iter_mut().take(6).for_each(|x| *x *= 3.0); // a scaled rotation
                    z.insert("cam_gt", Array::f64(&[40, 9], v));
                }),
            ),
            (
                "gt_state",
                Box::new(|z: &mut Npz| {
                    // Millimetres where metres belong.
                    let v: Vec<f64> = z
                        .get("gt_state")
                        .unwrap()
                        .as_f64()
                        .unwrap()
                        .iter()
                        .map(|x| x * 1000.0)
                        .collect();
                    z.insert("gt_state", Array::f64(&[40, STATE_DIM], v));
                }),
            ),
        ];
        for (key, mutate) in cases {
            let mut z = base.clone();
            mutate(&mut z);
            let err = ClipFile::from_npz(&z).unwrap_err().to_string();
            assert!(
                err.contains(key) && err.contains("synth-3-00000"),
                "{key}: {err}"
            );
        }
    }
}
