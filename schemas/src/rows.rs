//! Typed rows of every stream, each with its column table (the one declaration of the stream's
//! columns, [`crate::contract`]): the Arrow schema, the writer and the validating reader are
//! derived from it. Reading validates the schema (name, version, field types), nulls, widths
//! and values, and names the field, clip and frame of the first problem.

use crate::contract::{self, Access, Check, Column, Contract, array};
use crate::{SchemaError, Stream};
use arrow_array::RecordBatch;
use stablehand_geometry::camera::CAMERA_DIM;
use stablehand_geometry::skeleton::{NUM_JOINTS, NUM_KEYPOINTS};
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};

/// 16 joints × xyz of one hand, and of both.
pub const HAND_JOINTS_DIM: usize = NUM_JOINTS * 3;
pub const JOINTS_DIM: usize = 2 * HAND_JOINTS_DIM;
/// [L_W, L_F, R_W, R_F].
pub const QUALITY_DIM: usize = 4;
/// A rigid transform as [R row-major (9), t (3)].
pub const TRANSFORM_DIM: usize = 12;

/// A stream's row type.
pub trait Rows: Sized {
    const STREAM: Stream;
    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError>;
    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, SchemaError>;
}

impl<R: Contract> Rows for R {
    const STREAM: Stream = <R as Contract>::STREAM;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        contract::write(rows)
    }

    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        contract::read(batch)
    }
}

/// 21 keypoints × xyz of one hand (OpenPose/MediaPipe order).
pub const KEYPOINTS_DIM: usize = NUM_KEYPOINTS * 3;

/// One frame of an upstream estimator's hand landmarks, in the camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkRow {
    pub clip_id: String,
    pub frame: u32,
    pub timestamp_ns: i64,
    /// Per hand (left, right): found, its score, and its 21 keypoints (zeros when not found).
    pub detected: [bool; 2],
    pub score: [f32; 2],
    pub keypoints: [[f32; KEYPOINTS_DIM]; 2],
    /// Camera-to-world g = [R_wc columns 0–1, centre].
    pub camera_pose: [f32; CAMERA_DIM],
}

impl Contract for LandmarkRow {
    const STREAM: Stream = Stream::Landmarks;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "timestamp_ns",
                "capture time of the frame",
                Access::I64(|r| r.timestamp_ns, |r, v| r.timestamp_ns = v),
            )
            .units("ns"),
            Self::column(
                "left_detected",
                "the estimator found the left hand",
                Access::Bool(|r| r.detected[0], |r, v| r.detected[0] = v),
            ),
            Self::column(
                "left_score",
                "the estimator's score for the left hand",
                Access::F32(|r| r.score[0], |r, v| r.score[0] = v),
            )
            .check(Check::Unit),
            Self::column(
                "left_keypoints",
                "21 keypoints × xyz, OpenPose/MediaPipe order, camera frame; finite if found",
                Access::Fixed(
                    KEYPOINTS_DIM,
                    |r| &r.keypoints[0],
                    |r, v| r.keypoints[0] = array(v),
                ),
            )
            .units("m"),
            Self::column(
                "right_detected",
                "the estimator found the right hand",
                Access::Bool(|r| r.detected[1], |r, v| r.detected[1] = v),
            ),
            Self::column(
                "right_score",
                "the estimator's score for the right hand",
                Access::F32(|r| r.score[1], |r, v| r.score[1] = v),
            )
            .check(Check::Unit),
            Self::column(
                "right_keypoints",
                "the right hand's 21 keypoints × xyz in the camera frame; finite if found",
                Access::Fixed(
                    KEYPOINTS_DIM,
                    |r| &r.keypoints[1],
                    |r, v| r.keypoints[1] = array(v),
                ),
            )
            .units("m"),
            Self::column(
                "camera_pose",
                "camera-to-world g = [R_wc columns 0–1, centre]",
                Access::Fixed(
                    CAMERA_DIM,
                    |r| &r.camera_pose,
                    |r, v| r.camera_pose = array(v),
                ),
            )
            .units("m")
            .check(Check::Finite),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            timestamp_ns: 0,
            detected: [false; 2],
            score: [0.0; 2],
            keypoints: [[0.0; KEYPOINTS_DIM]; 2],
            camera_pose: [0.0; CAMERA_DIM],
        }
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        for h in 0..2 {
            let k = &self.keypoints[h];
            if let Some(i) = k.iter().position(|v| self.detected[h] && !v.is_finite()) {
                let field = ["left_keypoints", "right_keypoints"][h];
                return Err((field, format!("non-finite value at index {i}")));
            }
        }
        Ok(())
    }
}

/// One hand as the upstream estimator saw it, in the camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct HandObservation {
    pub detected: bool,
    pub confidence: f32,
    /// Wrist position, 6D rotation (columns) and θ45 in the camera frame; ignored (may be zero
    /// or NaN) when undetected.
    pub pose_cam: [f32; HAND_DIM],
    /// The estimator's visual feature (WiLoR: 1280-d), if it provides one.
    pub visual: Option<Vec<f32>>,
    /// Depth cues of the geometry model for this hand (the release's `depth_signal`, 3 values),
    /// if the source has them.
    pub depth: Option<Vec<f32>>,
}

impl HandObservation {
    pub fn undetected() -> Self {
        Self {
            detected: false,
            confidence: 0.0,
            pose_cam: [0.0; HAND_DIM],
            visual: None,
            depth: None,
        }
    }
}

/// One frame of the observation stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub clip_id: String,
    pub frame: u32,
    pub timestamp_ns: i64,
    pub hands: [HandObservation; 2],
    /// Camera-to-world g = [R_wc columns 0–1, centre].
    pub camera_pose: [f32; CAMERA_DIM],
    pub scene_token: Option<Vec<f32>>,
    pub gt_state: Option<[f32; STATE_DIM]>,
    pub gt_valid: Option<[bool; 2]>,
    /// MANO shape [left 10 ; right 10] (the same on every frame of a clip), if known.
    pub betas: Option<Vec<f32>>,
}

impl Contract for Observation {
    const STREAM: Stream = Stream::Observations;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "timestamp_ns",
                "capture time of the frame",
                Access::I64(|r| r.timestamp_ns, |r, v| r.timestamp_ns = v),
            )
            .units("ns"),
            Self::column(
                "left_detected",
                "the estimator found the left hand",
                Access::Bool(|r| r.hands[0].detected, |r, v| r.hands[0].detected = v),
            ),
            Self::column(
                "left_confidence",
                "the estimator's confidence for the left hand",
                Access::F32(|r| r.hands[0].confidence, |r, v| r.hands[0].confidence = v),
            )
            .check(Check::Unit),
            Self::column(
                "left_pose_cam",
                "left hand (p 3, r6 columns, θ 45) in the camera frame; finite when detected",
                Access::Fixed(
                    HAND_DIM,
                    |r| &r.hands[0].pose_cam,
                    |r, v| r.hands[0].pose_cam = array(v),
                ),
            )
            .units("m, rad"),
            Self::column(
                "left_visual",
                "the estimator's visual feature of the left hand (WiLoR: 1280-d)",
                Access::List(
                    |r| r.hands[0].visual.as_deref(),
                    |r, v| r.hands[0].visual = v,
                ),
            ),
            Self::column(
                "right_detected",
                "the estimator found the right hand",
                Access::Bool(|r| r.hands[1].detected, |r, v| r.hands[1].detected = v),
            ),
            Self::column(
                "right_confidence",
                "the estimator's confidence for the right hand",
                Access::F32(|r| r.hands[1].confidence, |r, v| r.hands[1].confidence = v),
            )
            .check(Check::Unit),
            Self::column(
                "right_pose_cam",
                "right hand (p 3, r6 columns, θ 45) in the camera frame; finite when detected",
                Access::Fixed(
                    HAND_DIM,
                    |r| &r.hands[1].pose_cam,
                    |r, v| r.hands[1].pose_cam = array(v),
                ),
            )
            .units("m, rad"),
            Self::column(
                "right_visual",
                "the estimator's visual feature of the right hand",
                Access::List(
                    |r| r.hands[1].visual.as_deref(),
                    |r, v| r.hands[1].visual = v,
                ),
            ),
            Self::column(
                "camera_pose",
                "camera-to-world g = [R_wc columns 0–1, centre]",
                Access::Fixed(
                    CAMERA_DIM,
                    |r| &r.camera_pose,
                    |r, v| r.camera_pose = array(v),
                ),
            )
            .units("m")
            .check(Check::Finite),
            Self::column(
                "scene_token",
                "a scene feature of the frame, if the source has one",
                Access::List(|r| r.scene_token.as_deref(), |r, v| r.scene_token = v),
            ),
            Self::column(
                "gt_state",
                "ground-truth two-hand state in the world frame, if known",
                Access::OptFixed(
                    STATE_DIM,
                    |r| r.gt_state.as_ref().map(|s| &s[..]),
                    |r, v| r.gt_state = v.map(array),
                ),
            )
            .units("m, rad")
            .check(Check::Finite),
            Self::column(
                "gt_left_valid",
                "the left hand's ground truth is valid in this frame",
                Access::OptBool(
                    |r| r.gt_valid.map(|v| v[0]),
                    |r, v| set_valid(&mut r.gt_valid, 0, v),
                ),
            ),
            Self::column(
                "gt_right_valid",
                "the right hand's ground truth is valid in this frame",
                Access::OptBool(
                    |r| r.gt_valid.map(|v| v[1]),
                    |r, v| set_valid(&mut r.gt_valid, 1, v),
                ),
            ),
            Self::column(
                "left_depth_signal",
                "the geometry model's depth cues, left hand (the release's depth_signal)",
                Access::List(|r| r.hands[0].depth.as_deref(), |r, v| r.hands[0].depth = v),
            ),
            Self::column(
                "right_depth_signal",
                "depth cues of the geometry model for the right hand",
                Access::List(|r| r.hands[1].depth.as_deref(), |r, v| r.hands[1].depth = v),
            ),
            Self::column(
                "betas",
                "MANO shape [left 10; right 10], the same on every frame, if known",
                Access::List(|r| r.betas.as_deref(), |r, v| r.betas = v),
            ),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            timestamp_ns: 0,
            hands: [HandObservation::undetected(), HandObservation::undetected()],
            camera_pose: [0.0; CAMERA_DIM],
            scene_token: None,
            gt_state: None,
            gt_valid: None,
            betas: None,
        }
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        for (h, field) in self.hands.iter().zip(["left_pose_cam", "right_pose_cam"]) {
            if let Some(k) = h.pose_cam.iter().position(|v| h.detected && !v.is_finite()) {
                return Err((field, format!("non-finite value at index {k}")));
            }
        }
        Ok(())
    }
}

/// The two validity columns read one at a time: both present make the pair, a null either.
fn set_valid(pair: &mut Option<[bool; 2]>, hand: usize, v: Option<bool>) {
    *pair = match (hand, *pair, v) {
        (0, _, Some(l)) => Some([l, false]),
        (1, Some([l, _]), Some(r)) => Some([l, r]),
        _ => None,
    };
}

/// One frame of ȳ, δ, g in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldObservation {
    pub clip_id: String,
    pub frame: u32,
    pub y_bar: [f32; STATE_DIM],
    pub detected: [bool; 2],
    pub camera_pose: [f32; CAMERA_DIM],
    pub gt_state: Option<[f32; STATE_DIM]>,
    pub gt_valid: Option<[bool; 2]>,
    /// The observation's visual feature per hand (left, right) and the scene token, passed
    /// through from the observation stream.
    pub visual: [Option<Vec<f32>>; 2],
    pub scene_token: Option<Vec<f32>>,
    /// When the world node moved the clip into its canonical frame: the way back to the
    /// source's world, x_src = R·x + t, as [R row-major (9), t (3)] (the same on every frame).
    pub to_source: Option<[f32; TRANSFORM_DIM]>,
}

impl Contract for WorldObservation {
    const STREAM: Stream = Stream::WorldObservations;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "y_bar",
                "ȳ: the observed two-hand state in the world frame",
                Access::Fixed(STATE_DIM, |r| &r.y_bar, |r, v| r.y_bar = array(v)),
            )
            .units("m, rad")
            .check(Check::Finite),
            Self::column(
                "left_detected",
                "δ: the estimator found the left hand",
                Access::Bool(|r| r.detected[0], |r, v| r.detected[0] = v),
            ),
            Self::column(
                "right_detected",
                "δ: the estimator found the right hand",
                Access::Bool(|r| r.detected[1], |r, v| r.detected[1] = v),
            ),
            Self::column(
                "camera_pose",
                "g: camera-to-world [R_wc columns 0–1, centre]",
                Access::Fixed(
                    CAMERA_DIM,
                    |r| &r.camera_pose,
                    |r, v| r.camera_pose = array(v),
                ),
            )
            .units("m")
            .check(Check::Finite),
            Self::column(
                "gt_state",
                "ground-truth two-hand state in the world frame, if known",
                Access::OptFixed(
                    STATE_DIM,
                    |r| r.gt_state.as_ref().map(|s| &s[..]),
                    |r, v| r.gt_state = v.map(array),
                ),
            )
            .units("m, rad"),
            Self::column(
                "gt_left_valid",
                "the left hand's ground truth is valid in this frame",
                Access::OptBool(
                    |r| r.gt_valid.map(|v| v[0]),
                    |r, v| set_valid(&mut r.gt_valid, 0, v),
                ),
            ),
            Self::column(
                "gt_right_valid",
                "the right hand's ground truth is valid in this frame",
                Access::OptBool(
                    |r| r.gt_valid.map(|v| v[1]),
                    |r, v| set_valid(&mut r.gt_valid, 1, v),
                ),
            ),
            Self::column(
                "left_visual",
                "the observation's visual feature of the left hand",
                Access::List(|r| r.visual[0].as_deref(), |r, v| r.visual[0] = v),
            ),
            Self::column(
                "right_visual",
                "the observation's visual feature of the right hand",
                Access::List(|r| r.visual[1].as_deref(), |r, v| r.visual[1] = v),
            ),
            Self::column(
                "scene_token",
                "the observation's scene feature",
                Access::List(|r| r.scene_token.as_deref(), |r, v| r.scene_token = v),
            ),
            Self::column(
                "to_source",
                "canonical frame → source world, x_src = R·x + t, as [R row-major, t]",
                Access::OptFixed(
                    TRANSFORM_DIM,
                    |r| r.to_source.as_ref().map(|s| &s[..]),
                    |r, v| r.to_source = v.map(array),
                ),
            )
            .units("m")
            .check(Check::Finite),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            y_bar: [0.0; STATE_DIM],
            detected: [false; 2],
            camera_pose: [0.0; CAMERA_DIM],
            gt_state: None,
            gt_valid: None,
            visual: [None, None],
            scene_token: None,
            to_source: None,
        }
    }
}

/// ê (mm) and q̂ for one frame, [L_W, L_F, R_W, R_F].
#[derive(Clone, Debug, PartialEq)]
pub struct QualityRow {
    pub clip_id: String,
    pub frame: u32,
    pub error_mm: [f32; QUALITY_DIM],
    pub quality: [f32; QUALITY_DIM],
}

impl Contract for QualityRow {
    const STREAM: Stream = Stream::Quality;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "error_mm",
                "ê: predicted error per component [L_W, L_F, R_W, R_F]",
                Access::Fixed(QUALITY_DIM, |r| &r.error_mm, |r, v| r.error_mm = array(v)),
            )
            .units("mm")
            .check(Check::NonNegative),
            Self::column(
                "quality",
                "q̂: quality per component [L_W, L_F, R_W, R_F]",
                Access::Fixed(QUALITY_DIM, |r| &r.quality, |r, v| r.quality = array(v)),
            )
            .check(Check::Unit),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            error_mm: [0.0; QUALITY_DIM],
            quality: [0.0; QUALITY_DIM],
        }
    }
}

/// The recovered world-space motion of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionRow {
    pub clip_id: String,
    pub frame: u32,
    pub method: String,
    pub state: [f32; STATE_DIM],
    /// Left then right, 16 MANO joints each, xyz, metres.
    pub joints: [f32; JOINTS_DIM],
}

impl Contract for MotionRow {
    const STREAM: Stream = Stream::Motion;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "method",
                "the method (the same name in metrics and the dataset's directories)",
                Access::Text(|r| &r.method, |r, v| r.method = v),
            ),
            Self::column(
                "state",
                "the two-hand state in the world frame",
                Access::Fixed(STATE_DIM, |r| &r.state, |r, v| r.state = array(v)),
            )
            .units("m, rad")
            .check(Check::Finite),
            Self::column(
                "joints",
                "left then right, 16 MANO joints each, xyz",
                Access::Fixed(JOINTS_DIM, |r| &r.joints, |r, v| r.joints = array(v)),
            )
            .units("m")
            .check(Check::Finite),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            method: String::new(),
            state: [0.0; STATE_DIM],
            joints: [0.0; JOINTS_DIM],
        }
    }
}

/// One clip × hand × protocol × method; undefined metrics are null.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsRow {
    pub clip_id: String,
    pub hand: String,
    pub protocol: String,
    pub method: String,
    pub pa_mpjpe_mm: Option<f64>,
    pub w_mpjpe_mm: Option<f64>,
    pub wa_mpjpe_mm: Option<f64>,
    pub accel_err_m_s2: Option<f64>,
    pub rte_pct: Option<f64>,
    pub n_frames: u32,
}

impl Contract for MetricsRow {
    const STREAM: Stream = Stream::Metrics;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "hand",
                "left or right",
                Access::Text(|r| &r.hand, |r, v| r.hand = v),
            ),
            Self::column(
                "protocol",
                "paper, release or hawor (shared/specs/metrics.md)",
                Access::Text(|r| &r.protocol, |r, v| r.protocol = v),
            ),
            Self::column(
                "method",
                "the method scored",
                Access::Text(|r| &r.method, |r, v| r.method = v),
            ),
            Self::column(
                "pa_mpjpe_mm",
                "PA-MPJPE, null where undefined",
                Access::OptF64(|r| r.pa_mpjpe_mm, |r, v| r.pa_mpjpe_mm = v),
            )
            .units("mm"),
            Self::column(
                "w_mpjpe_mm",
                "W-MPJPE, null where undefined",
                Access::OptF64(|r| r.w_mpjpe_mm, |r, v| r.w_mpjpe_mm = v),
            )
            .units("mm"),
            Self::column(
                "wa_mpjpe_mm",
                "WA-MPJPE, null where undefined",
                Access::OptF64(|r| r.wa_mpjpe_mm, |r, v| r.wa_mpjpe_mm = v),
            )
            .units("mm"),
            Self::column(
                "accel_err_m_s2",
                "acceleration error, null where undefined",
                Access::OptF64(|r| r.accel_err_m_s2, |r, v| r.accel_err_m_s2 = v),
            )
            .units("m/s^2"),
            Self::column(
                "rte_pct",
                "root trajectory error, null where undefined",
                Access::OptF64(|r| r.rte_pct, |r, v| r.rte_pct = v),
            )
            .units("%"),
            Self::column(
                "n_frames",
                "frames scored",
                Access::U32(|r| r.n_frames, |r, v| r.n_frames = v),
            ),
        ]
    }

    fn blank() -> Self {
        Self::default()
    }
}

/// Control messages: a clip is complete, or the stream has ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    EndOfClip { clip_id: String },
    EndOfStream,
}

/// The control stream's columns; [`Control`] is read and written through it.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct ControlRow {
    kind: String,
    clip_id: Option<String>,
    detail: Option<String>,
}

impl Contract for ControlRow {
    const STREAM: Stream = Stream::Control;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "kind",
                "end_of_clip or end_of_stream",
                Access::Text(|r| &r.kind, |r, v| r.kind = v),
            ),
            Self::column(
                "clip_id",
                "the clip that is complete (end_of_clip)",
                Access::OptText(|r| r.clip_id.as_deref(), |r, v| r.clip_id = v),
            ),
            Self::column(
                "detail",
                "free text, for logs",
                Access::OptText(|r| r.detail.as_deref(), |r, v| r.detail = v),
            ),
        ]
    }

    fn blank() -> Self {
        Self::default()
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        match (self.kind.as_str(), &self.clip_id) {
            ("end_of_clip", Some(_)) | ("end_of_stream", _) => Ok(()),
            (k, _) => Err((
                "kind",
                format!("unknown control '{k}' (or end_of_clip without clip_id)"),
            )),
        }
    }
}

impl Rows for Control {
    const STREAM: Stream = Stream::Control;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        let rows: Vec<ControlRow> = rows
            .iter()
            .map(|c| match c {
                Control::EndOfClip { clip_id } => ControlRow {
                    kind: "end_of_clip".into(),
                    clip_id: Some(clip_id.clone()),
                    detail: None,
                },
                Control::EndOfStream => ControlRow {
                    kind: "end_of_stream".into(),
                    ..ControlRow::default()
                },
            })
            .collect();
        contract::write(&rows)
    }

    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        Ok(contract::read::<ControlRow>(batch)?
            .into_iter()
            .map(|r| match r.clip_id {
                Some(clip_id) if r.kind == "end_of_clip" => Control::EndOfClip { clip_id },
                _ => Control::EndOfStream,
            })
            .collect())
    }
}

/// One row of the motion dataset: one hand of one frame of one clip, world space.
#[derive(Clone, Debug, PartialEq)]
pub struct HandFrame {
    pub clip_id: String,
    pub frame: u32,
    /// `left` or `right`.
    pub hand: String,
    pub method: String,
    pub run_id: String,
    /// Whether the upstream estimator saw this hand in this frame.
    pub detected: bool,
    pub wrist_m: [f32; 3],
    pub rot6d: [f32; 6],
    pub theta: [f32; 45],
    /// 16 MANO joints × xyz, metres.
    pub joints_m: [f32; HAND_JOINTS_DIM],
    pub quality_wrist: f32,
    pub quality_fingers: f32,
}

impl Contract for HandFrame {
    const STREAM: Stream = Stream::Dataset;

    fn columns() -> Vec<Column<Self>> {
        vec![
            Self::column(
                "clip_id",
                "the clip this frame belongs to",
                Access::Text(|r| &r.clip_id, |r, v| r.clip_id = v),
            ),
            Self::column(
                "frame",
                "frame index within the clip, from 0",
                Access::U32(|r| r.frame, |r, v| r.frame = v),
            ),
            Self::column(
                "hand",
                "left or right",
                Access::Text(|r| &r.hand, |r, v| r.hand = v),
            ),
            Self::column(
                "method",
                "the method that recovered it",
                Access::Text(|r| &r.method, |r, v| r.method = v),
            ),
            Self::column(
                "run_id",
                "the run that wrote it",
                Access::Text(|r| &r.run_id, |r, v| r.run_id = v),
            ),
            Self::column(
                "detected",
                "the upstream estimator saw this hand in this frame",
                Access::Bool(|r| r.detected, |r, v| r.detected = v),
            ),
            Self::column(
                "wrist_m",
                "wrist (root joint) position in the world frame",
                Access::Fixed(3, |r| &r.wrist_m, |r, v| r.wrist_m = array(v)),
            )
            .units("m")
            .check(Check::Finite),
            Self::column(
                "rot6d",
                "global wrist rotation, first two columns of R",
                Access::Fixed(6, |r| &r.rot6d, |r, v| r.rot6d = array(v)),
            )
            .check(Check::Finite),
            Self::column(
                "theta",
                "15 finger joints × axis-angle, MANO order",
                Access::Fixed(45, |r| &r.theta, |r, v| r.theta = array(v)),
            )
            .units("rad")
            .check(Check::Finite),
            Self::column(
                "joints_m",
                "16 MANO joints × xyz in the world frame",
                Access::Fixed(
                    HAND_JOINTS_DIM,
                    |r| &r.joints_m,
                    |r, v| r.joints_m = array(v),
                ),
            )
            .units("m")
            .check(Check::Finite),
            Self::column(
                "quality_wrist",
                "the quality of this hand's wrist component",
                Access::F32(|r| r.quality_wrist, |r, v| r.quality_wrist = v),
            ),
            Self::column(
                "quality_fingers",
                "the quality of this hand's finger component",
                Access::F32(|r| r.quality_fingers, |r, v| r.quality_fingers = v),
            ),
        ]
    }

    fn blank() -> Self {
        Self {
            clip_id: String::new(),
            frame: 0,
            hand: String::new(),
            method: String::new(),
            run_id: String::new(),
            detected: false,
            wrist_m: [0.0; 3],
            rot6d: [0.0; 6],
            theta: [0.0; 45],
            joints_m: [0.0; HAND_JOINTS_DIM],
            quality_wrist: 0.0,
            quality_fingers: 0.0,
        }
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        match self.hand.as_str() {
            "left" | "right" => Ok(()),
            h => Err(("hand", format!("'{h}' is neither left nor right"))),
        }
    }
}
