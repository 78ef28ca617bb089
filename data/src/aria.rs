//! Project Aria Machine Perception Services (MPS) outputs of one recording, read into a take of
//! hand landmarks (the layout of [`crate::landmarks`]) with the camera track of the RGB camera.
//! Formats as Project Aria's documentation gives them (`projectaria_tools`, "MPS Output"):
//!
//! - `hand_tracking/hand_tracking_results.csv`: per SLAM-camera frame (`tracking_timestamp_us`,
//!   device time), each hand's `*_tracking_confidence` (−1: not tracked) and its 21 landmarks
//!   `t{x,y,z}_{left,right}_landmark_{i}_device` in metres in the device frame. The 155-column
//!   layout (with normals) and the older 143-column one read alike: columns are found by name.
//! - `hand_tracking/wrist_and_palm_poses.csv`, where that is all there is: the wrist and palm
//!   centre per hand (`t{x,y,z}_{left,right}_{wrist,palm}_device`). The fingers are then not
//!   observed: each hand's landmarks are the open skeleton's rest hand placed on the wrist and
//!   palm positions and the palm normal (`n{x,y,z}_{side}_palm_device`; without normals, the
//!   hand is turned about its wrist–palm axis to show the camera its back, as egocentric views
//!   mostly do), with half the confidence. The
//!   wrists are observations; the fingers carry the rest pose, which the quality network's
//!   finger channels and the prior are left to judge.
//! - `slam/closed_loop_trajectory.csv` (older folders: `trajectory/`): `T_world_device` at the
//!   IMU rate (`t{x,y,z}_world_device`, `q{x,y,z,w}_world_device`), in a gravity-aligned world
//!   with +z up (gravity `[0, 0, −9.81]`): run the graph with `--gravity 0,0,-1`.
//! - `slam/online_calibration.jsonl`: per record, each camera's `T_Device_Camera`
//!   (`Translation`, `UnitQuaternion` as `[w, [x, y, z]]`) and its `FisheyeRadTanThinPrism`
//!   parameters `[f, cx, cy, k0..k5, p0, p1, s0..s3]`, at the size `ImageSizes` gives (without
//!   it, 2880 × 2880 for `camera-rgb`). The record nearest each frame in time is used.
//!
//! The landmarks go into the RGB camera's frame (`T_Device_Camera⁻¹`), and the camera track is
//! `T_world_device(t) · T_Device_Camera` at each hand-tracking timestamp, the trajectory
//! interpolated (linear in position, spherical in rotation). Aria's landmark order (fingertips
//! 0–4, wrist 5, …, palm centre 20) is reordered to OpenPose's; Aria has no thumb CMC joint: it
//! is placed on the wrist–thumb-MCP segment where the open skeleton's rest hand has it. Missing
//! timestamps (a step longer than 1.5 frame periods) become frames with no hand. The pinhole given
//! for the in-view flags and the quality cues has the fisheye's field of view.

use crate::landmarks::{FrameHands, Hand, Landmarks};
use crate::{ClipFile, DataError};
use nalgebra::{Quaternion, UnitQuaternion};
use stablehand_geometry::skeleton::{NUM_KEYPOINTS, OPENPOSE_FROM_MANO, OpenSkeleton, Side};
use stablehand_geometry::{CameraPose, Intrinsics, Vec3};
use std::path::{Path, PathBuf};

/// A rigid transform `T_a_b` (`p_a = rotation · p_b + translation`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vec3,
}

impl Rigid {
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    pub fn then(&self, inner: &Rigid) -> Self {
        Self {
            rotation: self.rotation * inner.rotation,
            translation: self.apply(&inner.translation),
        }
    }
}

/// A CSV file with a header row, its columns found by name.
struct Csv {
    file: String,
    header: Vec<String>,
    rows: Vec<(usize, Vec<String>)>,
}

impl Csv {
    fn read(path: &Path) -> Result<Self, DataError> {
        Self::parse(&crate::read_text(path)?, &path.display().to_string())
    }

    /// The text of a CSV file (`file`: what errors name).
    fn parse(text: &str, file: &str) -> Result<Self, DataError> {
        let file = file.to_string();
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let header: Vec<String> = lines
            .next()
            .ok_or_else(|| DataError::Format {
                file: file.clone(),
                why: "empty file (no header row)".into(),
            })?
            .1
            .split(',')
            .map(|s| s.trim().to_string())
            .collect();
        let mut rows = Vec::new();
        for (i, l) in lines {
            let cells: Vec<String> = l.split(',').map(|s| s.trim().to_string()).collect();
            if cells.len() != header.len() {
                return Err(DataError::Format {
                    file,
                    why: format!(
                        "line {}: {} fields, the header has {}",
                        i + 1,
                        cells.len(),
                        header.len()
                    ),
                });
            }
            rows.push((i + 1, cells));
        }
        Ok(Self { file, header, rows })
    }

    fn has(&self, name: &str) -> bool {
        self.header.iter().any(|h| h == name)
    }

    fn col(&self, name: &str) -> Result<usize, DataError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| DataError::MissingKey {
                file: self.file.clone(),
                key: name.to_string(),
            })
    }

    fn num(&self, row: &(usize, Vec<String>), col: usize) -> Result<f64, DataError> {
        let cell = &row.1[col];
        cell.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| DataError::Field {
                file: self.file.clone(),
                key: self.header[col].clone(),
                why: format!("line {}: '{cell}' is not a finite number", row.0),
            })
    }

    fn vec3(&self, row: &(usize, Vec<String>), cols: [usize; 3]) -> Result<Vec3, DataError> {
        Ok(Vec3::new(
            self.num(row, cols[0])?,
            self.num(row, cols[1])?,
            self.num(row, cols[2])?,
        ))
    }

    fn cols3(&self, name: impl Fn(char) -> String) -> Result<[usize; 3], DataError> {
        Ok([
            self.col(&name('x'))?,
            self.col(&name('y'))?,
            self.col(&name('z'))?,
        ])
    }
}

/// `T_world_device` over time (µs, device time), sorted by time.
pub struct Trajectory {
    pub poses: Vec<(i64, Rigid)>,
}

/// How far past either end of the trajectory a pose is still taken from its end sample.
const TRAJECTORY_SLACK_US: i64 = 50_000;

impl Trajectory {
    /// `closed_loop_trajectory.csv` (or `open_loop_trajectory.csv`, whose pose is
    /// `T_odometry_device`).
    pub fn read(path: &Path) -> Result<Self, DataError> {
        Self::from_csv(Csv::read(path)?)
    }

    /// The text of a trajectory file (`file`: what errors name).
    pub fn parse(text: &str, file: &str) -> Result<Self, DataError> {
        Self::from_csv(Csv::parse(text, file)?)
    }

    fn from_csv(csv: Csv) -> Result<Self, DataError> {
        let frame = if csv.has("tx_world_device") {
            "world"
        } else {
            "odometry"
        };
        let t = csv.col("tracking_timestamp_us")?;
        let p = csv.cols3(|a| format!("t{a}_{frame}_device"))?;
        let q = [
            csv.col(&format!("qw_{frame}_device"))?,
            csv.col(&format!("qx_{frame}_device"))?,
            csv.col(&format!("qy_{frame}_device"))?,
            csv.col(&format!("qz_{frame}_device"))?,
        ];
        let mut poses = Vec::with_capacity(csv.rows.len());
        for row in &csv.rows {
            let quat = Quaternion::new(
                csv.num(row, q[0])?,
                csv.num(row, q[1])?,
                csv.num(row, q[2])?,
                csv.num(row, q[3])?,
            );
            if quat.norm() < 0.5 {
                return Err(DataError::Field {
                    file: csv.file.clone(),
                    key: csv.header[q[0]].clone(),
                    why: format!("line {}: not a rotation (|q| = {:.3})", row.0, quat.norm()),
                });
            }
            let pose = Rigid {
                rotation: UnitQuaternion::from_quaternion(quat),
                translation: csv.vec3(row, p)?,
            };
            poses.push((csv.num(row, t)? as i64, pose));
        }
        if poses.is_empty() {
            return Err(DataError::Format {
                file: csv.file,
                why: "no poses".into(),
            });
        }
        poses.sort_by_key(|(t, _)| *t);
        Ok(Self { poses })
    }

    /// The pose at `t_us`, interpolated between the samples around it; `None` outside the
    /// trajectory (by more than 50 ms).
    pub fn at(&self, t_us: i64) -> Option<Rigid> {
        let (first, last) = (self.poses.first()?, self.poses.last()?);
        if t_us < first.0 - TRAJECTORY_SLACK_US || t_us > last.0 + TRAJECTORY_SLACK_US {
            return None;
        }
        let i = self.poses.partition_point(|(t, _)| *t <= t_us);
        if i == 0 {
            return Some(first.1);
        }
        if i == self.poses.len() {
            return Some(last.1);
        }
        let ((t0, a), (t1, b)) = (self.poses[i - 1], self.poses[i]);
        let s = if t1 > t0 {
            (t_us - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        Some(Rigid {
            rotation: a.rotation.slerp(&b.rotation, s),
            translation: a.translation.lerp(&b.translation, s),
        })
    }
}

/// One camera's calibration at one time.
#[derive(Clone, Debug)]
pub struct CameraCalibration {
    pub t_us: i64,
    pub device_camera: Rigid,
    /// `FisheyeRadTanThinPrism`'s `f, cx, cy` (pixels, at `size`).
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
    pub size: (f64, f64),
}

impl CameraCalibration {
    /// A pinhole with the fisheye's field of view: the image's half-width seen at the angle
    /// `θ = r / f` of the fisheye's leading term, capped at 80° off the axis.
    pub fn pinhole(&self) -> Intrinsics {
        let half = self.size.0.min(self.size.1) / 2.0;
        let theta = (half / self.f).min(80f64.to_radians());
        let f = half / theta.tan();
        Intrinsics {
            fx: f,
            fy: f,
            cx: self.cx,
            cy: self.cy,
            width: self.size.0,
            height: self.size.1,
        }
    }
}

/// Every record of `label` (e.g. `camera-rgb`) in `online_calibration.jsonl`, by time.
pub fn read_online_calibration(
    path: &Path,
    label: &str,
) -> Result<Vec<CameraCalibration>, DataError> {
    parse_online_calibration(&crate::read_text(path)?, &path.display().to_string(), label)
}

/// The text of an `online_calibration.jsonl` (`file`: what errors name).
pub fn parse_online_calibration(
    text: &str,
    file: &str,
    label: &str,
) -> Result<Vec<CameraCalibration>, DataError> {
    let file = file.to_string();
    let mut out = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = |why: String| DataError::Format {
            file: file.clone(),
            why: format!("line {}: {why}", i + 1),
        };
        let doc: serde_json::Value =
            serde_json::from_str(line).map_err(|e| bad(format!("not JSON: {e}")))?;
        // Before June 2023 the calibrations were Python-repr strings and the time a string.
        let field = |key: &str| -> Result<serde_json::Value, DataError> {
            match &doc[key] {
                serde_json::Value::String(s) => serde_json::from_str(
                    &s.replace('\'', "\"")
                        .replace("True", "true")
                        .replace("False", "false"),
                )
                .map_err(|e| bad(format!("'{key}': {e}"))),
                serde_json::Value::Null => Err(bad(format!("no '{key}'"))),
                v => Ok(v.clone()),
            }
        };
        let t_us = match field("tracking_timestamp_us")? {
            serde_json::Value::Number(n) => n.as_f64().unwrap_or(f64::NAN),
            v => v.as_str().and_then(|s| s.parse().ok()).unwrap_or(f64::NAN),
        };
        if !t_us.is_finite() {
            return Err(bad("'tracking_timestamp_us' is not a number".into()));
        }
        let cams = field("CameraCalibrations")?;
        let cams = cams
            .as_array()
            .ok_or_else(|| bad("'CameraCalibrations' is not a list".into()))?;
        let Some(k) = cams.iter().position(|c| c["Label"] == label) else {
            let have: Vec<String> = cams.iter().map(|c| c["Label"].to_string()).collect();
            return Err(bad(format!(
                "no camera '{label}' (cameras: {})",
                have.join(", ")
            )));
        };
        let cam = &cams[k];
        let nums = |v: &serde_json::Value, what: &str| -> Result<Vec<f64>, DataError> {
            v.as_array()
                .and_then(|a| a.iter().map(|x| x.as_f64()).collect::<Option<Vec<f64>>>())
                .ok_or_else(|| bad(format!("{label}: '{what}' is not a list of numbers")))
        };
        let params = nums(&cam["Projection"]["Params"], "Projection.Params")?;
        if params.len() < 3 || params[0] <= 0.0 {
            return Err(bad(format!(
                "{label}: 'Projection.Params' has no focal length"
            )));
        }
        let tr = nums(&cam["T_Device_Camera"]["Translation"], "Translation")?;
        let q = &cam["T_Device_Camera"]["UnitQuaternion"];
        let w = q[0].as_f64();
        let xyz = nums(&q[1], "UnitQuaternion[1]")?;
        let (Some(w), [x, y, z], [tx, ty, tz]) = (w, xyz.as_slice(), tr.as_slice()) else {
            return Err(bad(format!(
                "{label}: 'T_Device_Camera' is not {{Translation: [x, y, z], UnitQuaternion: [w, [x, y, z]]}}"
            )));
        };
        let default = if label == "camera-rgb" {
            (2880.0, 2880.0)
        } else {
            (640.0, 480.0)
        };
        let size = doc["ImageSizes"][k]
            .as_array()
            .and_then(|s| Some((s.first()?.as_f64()?, s.get(1)?.as_f64()?)))
            .unwrap_or(default);
        out.push(CameraCalibration {
            t_us: t_us as i64,
            device_camera: Rigid {
                rotation: UnitQuaternion::from_quaternion(Quaternion::new(w, *x, *y, *z)),
                translation: Vec3::new(*tx, *ty, *tz),
            },
            f: params[0],
            cx: params[1],
            cy: params[2],
            size,
        });
    }
    if out.is_empty() {
        return Err(DataError::Format {
            file,
            why: "no calibration records".into(),
        });
    }
    out.sort_by_key(|c| c.t_us);
    Ok(out)
}

/// One hand in one frame of MPS hand tracking: its confidence and 21 landmarks (Aria's order,
/// metres, device frame).
#[derive(Clone, Debug, PartialEq)]
pub struct TrackedHand {
    pub confidence: f64,
    pub landmarks: [Vec3; NUM_KEYPOINTS],
}

/// A frame of hand tracking: its device time and each hand, left then right.
pub type HandFrame = (i64, [Option<TrackedHand>; 2]);

/// OpenPose position i holds Aria landmark `OPENPOSE_FROM_ARIA[i]`; the thumb CMC (OpenPose 1),
/// which Aria does not track, is `None`.
pub const OPENPOSE_FROM_ARIA: [Option<usize>; NUM_KEYPOINTS] = [
    Some(5),
    None,
    Some(6),
    Some(7),
    Some(0),
    Some(8),
    Some(9),
    Some(10),
    Some(1),
    Some(11),
    Some(12),
    Some(13),
    Some(2),
    Some(14),
    Some(15),
    Some(16),
    Some(3),
    Some(17),
    Some(18),
    Some(19),
    Some(4),
];

/// Aria's wrist, thumb intermediate (its first thumb joint past the wrist) and palm-centre
/// landmarks.
const ARIA_WRIST: usize = 5;
const ARIA_THUMB_INTERMEDIATE: usize = 6;
const ARIA_PALM: usize = 20;

/// The longest tracking dropout filled with empty frames (10 minutes); a longer one is an error
/// (a recording to split, or a broken timestamp).
const MAX_GAP_US: i64 = 600_000_000;

/// `hand_tracking_results.csv`: every frame, with each hand whose confidence is positive.
pub fn read_hand_tracking(path: &Path) -> Result<Vec<HandFrame>, DataError> {
    hand_tracking(Csv::read(path)?)
}

/// The text of a `hand_tracking_results.csv` (`file`: what errors name).
pub fn parse_hand_tracking(text: &str, file: &str) -> Result<Vec<HandFrame>, DataError> {
    hand_tracking(Csv::parse(text, file)?)
}

fn hand_tracking(csv: Csv) -> Result<Vec<HandFrame>, DataError> {
    let t = csv.col("tracking_timestamp_us")?;
    let mut sides = Vec::new();
    for side in ["left", "right"] {
        let conf = csv.col(&format!("{side}_tracking_confidence"))?;
        let marks: Vec<[usize; 3]> = (0..NUM_KEYPOINTS)
            .map(|i| csv.cols3(|a| format!("t{a}_{side}_landmark_{i}_device")))
            .collect::<Result<_, _>>()?;
        sides.push((conf, marks));
    }
    let mut frames = Vec::with_capacity(csv.rows.len());
    for row in &csv.rows {
        let mut hands: [Option<TrackedHand>; 2] = [None, None];
        for (h, (conf, marks)) in sides.iter().enumerate() {
            let confidence = csv.num(row, *conf)?;
            if confidence <= 0.0 {
                continue;
            }
            let mut landmarks = [Vec3::zeros(); NUM_KEYPOINTS];
            for (l, cols) in landmarks.iter_mut().zip(marks) {
                *l = csv.vec3(row, *cols)?;
            }
            hands[h] = Some(TrackedHand {
                confidence: confidence.min(1.0),
                landmarks,
            });
        }
        frames.push((csv.num(row, t)? as i64, hands));
    }
    Ok(frames)
}

/// `wrist_and_palm_poses.csv`: each hand's wrist and palm centre (and palm normal, where the
/// file has normals), as the rest hand placed on them (the module's doc says how).
///
/// `camera_centre(t)`: the camera's centre in the device frame at `t`.
pub fn read_wrist_and_palm(
    path: &Path,
    camera_centre: &dyn Fn(i64) -> Vec3,
) -> Result<Vec<HandFrame>, DataError> {
    let csv = Csv::read(path)?;
    let t = csv.col("tracking_timestamp_us")?;
    let mut frames = Vec::with_capacity(csv.rows.len());
    let mut sides = Vec::new();
    for side in ["left", "right"] {
        let conf = csv.col(&format!("{side}_tracking_confidence"))?;
        let wrist = csv.cols3(|a| format!("t{a}_{side}_wrist_device"))?;
        let palm = csv.cols3(|a| format!("t{a}_{side}_palm_device"))?;
        let normal = csv.cols3(|a| format!("n{a}_{side}_palm_device")).ok();
        sides.push((conf, wrist, palm, normal));
    }
    for row in &csv.rows {
        let time = csv.num(row, t)? as i64;
        let mut hands: [Option<TrackedHand>; 2] = [None, None];
        for (h, (side, (conf, wrist, palm, normal))) in
            Side::BOTH.into_iter().zip(&sides).enumerate()
        {
            let confidence = csv.num(row, *conf)?;
            if confidence <= 0.0 {
                continue;
            }
            let (w, p) = (csv.vec3(row, *wrist)?, csv.vec3(row, *palm)?);
            let n = match normal {
                Some(cols) => csv.vec3(row, *cols)?,
                None => Vec3::zeros(),
            };
            let Some(landmarks) = rest_hand_on(side, &w, &p, &n, &camera_centre(time)) else {
                continue;
            };
            hands[h] = Some(TrackedHand {
                confidence: 0.5 * confidence.min(1.0),
                landmarks,
            });
        }
        frames.push((time, hands));
    }
    Ok(frames)
}

/// The open skeleton's rest hand (Aria's landmark order) with its wrist on `wrist`, its palm
/// centre on the line to `palm` and its palm facing along `normal` — or, with no usable normal,
/// its back toward `camera`. `None` for coincident wrist and palm.
fn rest_hand_on(
    side: Side,
    wrist: &Vec3,
    palm: &Vec3,
    normal: &Vec3,
    camera: &Vec3,
) -> Option<[Vec3; NUM_KEYPOINTS]> {
    let rest = OpenSkeleton::rest_keypoints(side);
    // The rest hand's own axes: wrist → palm centre (the middle MCP and index/ring MCPs' mean
    // stands for Aria's palm centre), and the palm normal.
    let mano = |openpose: usize| rest[OPENPOSE_FROM_MANO[openpose]];
    let rest_palm = (mano(5) + mano(9) + mano(13) + mano(17)) / 4.0;
    let rest_frame = hand_frame(
        &(rest_palm - mano(0)),
        &palm_normal(side, &(mano(5) - mano(0)), &(mano(17) - mano(0))),
    )?;
    let n = if normal.norm() > 1e-6 {
        *normal
    } else {
        wrist - camera
    };
    let frame = hand_frame(&(palm - wrist), &n)?;
    let rotation = frame * rest_frame.transpose();
    let scale = (palm - wrist).norm() / (rest_palm - mano(0)).norm();
    let at = |p: Vec3| wrist + scale * (rotation * (p - mano(0)));
    let mut out = [Vec3::zeros(); NUM_KEYPOINTS];
    for (i, a) in OPENPOSE_FROM_ARIA.iter().enumerate() {
        if let Some(a) = a {
            out[*a] = at(mano(i));
        }
    }
    out[ARIA_PALM] = *palm;
    out[ARIA_WRIST] = *wrist;
    Some(out)
}

/// The palm's normal (out of the palm) from the wrist → index-MCP and wrist → pinky-MCP vectors.
fn palm_normal(side: Side, index: &Vec3, pinky: &Vec3) -> Vec3 {
    match side {
        Side::Right => index.cross(pinky),
        Side::Left => pinky.cross(index),
    }
}

/// The rotation whose columns are `along` (normalised), `normal` made orthogonal to it, and
/// their cross product; `None` when they are parallel or zero.
fn hand_frame(along: &Vec3, normal: &Vec3) -> Option<stablehand_geometry::Mat3> {
    let a = along.try_normalize(1e-9)?;
    let n = (normal - a * a.dot(normal)).try_normalize(1e-9)?;
    Some(stablehand_geometry::Mat3::from_columns(&[
        a,
        n,
        a.cross(&n),
    ]))
}

/// The files of one MPS recording folder.
#[derive(Clone, Debug)]
pub struct MpsFolder {
    pub hands: PathBuf,
    /// Only wrists and palms (`wrist_and_palm_poses.csv`), no landmarks.
    pub wrists_only: bool,
    pub trajectory: PathBuf,
    pub calibration: PathBuf,
}

impl MpsFolder {
    /// The files of the folder `dir`, or an error that names what is missing.
    pub fn find(dir: &Path) -> Result<Self, DataError> {
        let first = |names: &[&str]| names.iter().map(|n| dir.join(n)).find(|p| p.is_file());
        let missing = |what: &str| DataError::Format {
            file: dir.display().to_string(),
            why: format!("an MPS folder without {what}"),
        };
        let (hands, wrists_only) = match (
            first(&["hand_tracking/hand_tracking_results.csv"]),
            first(&["hand_tracking/wrist_and_palm_poses.csv"]),
        ) {
            (Some(h), _) => (h, false),
            (None, Some(w)) => (w, true),
            (None, None) => {
                return Err(missing(
                    "hand_tracking/hand_tracking_results.csv (or hand_tracking/wrist_and_palm_poses.csv)",
                ));
            }
        };
        let trajectory = first(&[
            "slam/closed_loop_trajectory.csv",
            "trajectory/closed_loop_trajectory.csv",
        ])
        .ok_or_else(|| missing("slam/closed_loop_trajectory.csv"))?;
        let calibration = first(&[
            "slam/online_calibration.jsonl",
            "trajectory/online_calibration.jsonl",
        ])
        .ok_or_else(|| missing("slam/online_calibration.jsonl"))?;
        Ok(Self {
            hands,
            wrists_only,
            trajectory,
            calibration,
        })
    }
}

/// Whether `dir` looks like one MPS recording folder (it has a `hand_tracking` folder).
pub fn is_mps_folder(dir: &Path) -> bool {
    dir.join("hand_tracking").is_dir()
}

/// The recordings under `dir`: `dir` itself when it is an MPS folder, else its subfolders that
/// are, sorted; an error when there are none.
pub fn recordings(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    if is_mps_folder(dir) {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| is_mps_folder(p))
        .collect();
    found.sort();
    if found.is_empty() {
        return Err(DataError::Format {
            file: dir.display().to_string(),
            why: "no MPS recording folder (one with hand_tracking/) here or in its subfolders"
                .into(),
        });
    }
    Ok(found)
}

/// The RGB camera's track of a recording: the trajectory and the camera's calibrations.
pub struct CameraTrack {
    pub trajectory: Trajectory,
    pub calibration: Vec<CameraCalibration>,
    file: String,
}

impl CameraTrack {
    /// `closed_loop_trajectory.csv` and the `camera-rgb` records of `online_calibration.jsonl`.
    pub fn read(trajectory: &Path, calibration: &Path) -> Result<Self, DataError> {
        Ok(Self {
            trajectory: Trajectory::read(trajectory)?,
            calibration: read_online_calibration(calibration, "camera-rgb")?,
            file: trajectory.display().to_string(),
        })
    }

    /// The track of the MPS folder `dir` (`slam/`, or the older `trajectory/`).
    pub fn of_folder(dir: &Path) -> Result<Self, DataError> {
        let files = MpsFolder::find(dir)?;
        Self::read(&files.trajectory, &files.calibration)
    }

    /// The calibration record nearest `t_us`.
    pub fn calibration_at(&self, t_us: i64) -> &CameraCalibration {
        let c = &self.calibration;
        let i = c.partition_point(|c| c.t_us <= t_us);
        let near = |k: usize| c[k].t_us.abs_diff(t_us);
        match i {
            0 => &c[0],
            i if i == c.len() => &c[i - 1],
            i if near(i) < near(i - 1) => &c[i],
            i => &c[i - 1],
        }
    }

    /// `T_world_camera` at `t_us`: the device's pose then the camera's place on the device.
    pub fn world_camera(&self, t_us: i64) -> Result<Rigid, DataError> {
        let poses = &self.trajectory.poses;
        let device = self.trajectory.at(t_us).ok_or_else(|| DataError::Format {
            file: self.file.clone(),
            why: format!(
                "timestamp {t_us} µs is outside the trajectory ({} to {} µs)",
                poses[0].0,
                poses[poses.len() - 1].0
            ),
        })?;
        Ok(device.then(&self.calibration_at(t_us).device_camera))
    }

    /// The camera pose at `t_us` as a camera feature (camera-to-world; the landmarks layout).
    pub fn feature_at(
        &self,
        t_us: i64,
    ) -> Result<[f64; stablehand_geometry::camera::CAMERA_DIM], DataError> {
        let pose = self.world_camera(t_us)?;
        Ok(CameraPose {
            rotation: pose.rotation.to_rotation_matrix().into_inner(),
            centre: pose.translation,
        }
        .to_features())
    }
}

/// The recording in the MPS folder `dir` as a take of landmarks in the RGB camera's frame, with
/// its camera track (the module's doc says how).
pub fn read_mps_landmarks(dir: &Path) -> Result<Landmarks, DataError> {
    let files = MpsFolder::find(dir)?;
    let track = CameraTrack::read(&files.trajectory, &files.calibration)?;
    let calib_at = |t: i64| track.calibration_at(t);
    let file = files.hands.display().to_string();
    let bad = |why: String| DataError::Format {
        file: file.clone(),
        why,
    };
    let frames = if files.wrists_only {
        let centre = |t: i64| calib_at(t).device_camera.translation;
        read_wrist_and_palm(&files.hands, &centre)?
    } else {
        read_hand_tracking(&files.hands)?
    };
    if frames.is_empty() {
        return Err(bad("no frames".into()));
    }
    let mut steps: Vec<i64> = frames.windows(2).map(|w| w[1].0 - w[0].0).collect();
    if steps.iter().any(|&s| s <= 0) {
        return Err(bad("timestamps are not increasing".into()));
    }
    steps.sort_unstable();
    let period = steps.get(steps.len() / 2).copied().unwrap_or(33_333).max(1);
    let fps = 1e6 / period as f64;
    // The thumb CMC on the wrist–thumb-MCP segment, where the rest hand has it.
    let cmc_at = |side: Side| {
        let rest = OpenSkeleton::rest_keypoints(side);
        let (w, cmc, mcp) = (
            rest[OPENPOSE_FROM_MANO[0]],
            rest[OPENPOSE_FROM_MANO[1]],
            rest[OPENPOSE_FROM_MANO[2]],
        );
        (cmc - w).dot(&(mcp - w)) / (mcp - w).norm_squared()
    };
    let cmc = [cmc_at(Side::Left), cmc_at(Side::Right)];
    let mut out = Vec::new();
    let mut times = Vec::new();
    for (k, (t, hands)) in frames.iter().enumerate() {
        // A step longer than 1.5 periods: frames with no hand at the missing times.
        if k > 0 {
            if t - frames[k - 1].0 > MAX_GAP_US {
                return Err(bad(format!(
                    "no frame for {:.0} s after {} µs (more than {} s): split the recording",
                    (t - frames[k - 1].0) as f64 / 1e6,
                    frames[k - 1].0,
                    MAX_GAP_US / 1_000_000
                )));
            }
            let gap = ((t - frames[k - 1].0) as f64 / period as f64).round() as i64;
            for g in 1..gap {
                times.push(frames[k - 1].0 + g * period);
                out.push(FrameHands {
                    hands: Vec::new(),
                    extra: Default::default(),
                });
            }
        }
        times.push(*t);
        let device_to_camera = calib_at(*t).device_camera.inverse();
        let mut found = Vec::new();
        for (h, hand) in hands.iter().enumerate() {
            let Some(hand) = hand else { continue };
            let cam = hand.landmarks.map(|p| device_to_camera.apply(&p));
            let mut keypoints = [[0.0; 3]; NUM_KEYPOINTS];
            for (i, a) in OPENPOSE_FROM_ARIA.iter().enumerate() {
                let p = match a {
                    Some(a) => cam[*a],
                    None => {
                        let (w, mcp) = (cam[ARIA_WRIST], cam[ARIA_THUMB_INTERMEDIATE]);
                        w + cmc[h] * (mcp - w)
                    }
                };
                keypoints[i] = [p.x, p.y, p.z];
            }
            found.push(Hand {
                handedness: ["left", "right"][h].to_string(),
                score: hand.confidence,
                keypoints: keypoints.to_vec(),
                extra: Default::default(),
            });
        }
        out.push(FrameHands {
            hands: found,
            extra: Default::default(),
        });
    }
    let camera = times
        .iter()
        .map(|&t| track.feature_at(t))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Landmarks {
        fps,
        camera: Some(camera),
        intrinsics: Some(calib_at(frames[0].0).pinhole()),
        frames: out,
        extra: Default::default(),
    })
}

/// The MPS recording in `dir` fitted into a clip of observations (no GT), its id the folder's
/// name.
pub fn read_mps(dir: &Path) -> Result<ClipFile, DataError> {
    let take = read_mps_landmarks(dir)?;
    let clip_id = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "aria".into());
    crate::landmarks::fit_landmarks(&take, &clip_id, &dir.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trajectory_interpolates_between_its_samples() {
        let turn = |deg: f64| UnitQuaternion::from_axis_angle(&Vec3::z_axis(), deg.to_radians());
        let traj = Trajectory {
            poses: vec![
                (
                    1_000,
                    Rigid {
                        rotation: turn(0.0),
                        translation: Vec3::new(0.0, 0.0, 1.0),
                    },
                ),
                (
                    2_000,
                    Rigid {
                        rotation: turn(90.0),
                        translation: Vec3::new(1.0, 0.0, 1.0),
                    },
                ),
            ],
        };
        let mid = traj.at(1_250).unwrap();
        assert!((mid.translation - Vec3::new(0.25, 0.0, 1.0)).norm() < 1e-12);
        assert!((mid.rotation.angle() - 22.5f64.to_radians()).abs() < 1e-12);
        // Past the ends: the end pose within 50 ms, nothing beyond.
        assert_eq!(traj.at(40_000).unwrap(), traj.poses[1].1);
        assert!(traj.at(60_000).is_none() && traj.at(-60_000).is_none());
    }

    #[test]
    fn a_rigid_transform_and_its_inverse_undo_each_other() {
        let a = Rigid {
            rotation: UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
            translation: Vec3::new(0.1, -2.0, 0.5),
        };
        let p = Vec3::new(0.4, 0.5, -0.6);
        assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-12);
        let b = a.then(&a.inverse());
        assert!(b.translation.norm() < 1e-12 && b.rotation.angle() < 1e-12);
    }

    #[test]
    fn every_aria_landmark_but_the_palm_centre_has_one_openpose_place() {
        let mut seen: Vec<usize> = OPENPOSE_FROM_ARIA.iter().flatten().copied().collect();
        seen.sort_unstable();
        assert_eq!(seen, (0..20).collect::<Vec<_>>());
        // The chains of Aria's skeleton (wrist 5 → 8 → 9 → 10 → fingertip 1 for the index)
        // land on OpenPose's (wrist 0 → 5 → 6 → 7 → 8).
        let place = |a: usize| OPENPOSE_FROM_ARIA.iter().position(|&x| x == Some(a));
        let index: Vec<_> = [5, 8, 9, 10, 1]
            .iter()
            .map(|&a| place(a).unwrap())
            .collect();
        assert_eq!(index, [0, 5, 6, 7, 8]);
        let thumb: Vec<_> = [5, 6, 7, 0].iter().map(|&a| place(a).unwrap()).collect();
        assert_eq!(thumb, [0, 2, 3, 4]);
    }

    #[test]
    fn a_rest_hand_sits_on_the_wrist_and_palm_and_faces_the_normal() {
        let (wrist, palm) = (Vec3::new(0.1, -0.2, 0.4), Vec3::new(0.15, -0.25, 0.42));
        for side in Side::BOTH {
            for normal in [Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.3, 1.0, 0.0)] {
                let marks = rest_hand_on(side, &wrist, &palm, &normal, &Vec3::zeros()).unwrap();
                assert!((marks[ARIA_WRIST] - wrist).norm() < 1e-12);
                assert!((marks[ARIA_PALM] - palm).norm() < 1e-12);
                // The palm normal of the placed hand (index and pinky proximal joints).
                let n = palm_normal(side, &(marks[8] - wrist), &(marks[17] - wrist));
                let along = (palm - wrist).normalize();
                let want = (normal - along * along.dot(&normal)).normalize();
                assert!(n.normalize().dot(&want) > 0.99, "{side:?}: {n} vs {want}");
            }
        }
        assert!(rest_hand_on(Side::Left, &wrist, &wrist, &Vec3::z(), &Vec3::zeros()).is_none());
    }
}
