//! Typed rows of every stream and their conversion to and from `RecordBatch`. Reading
//! validates the schema (name, version, field types), widths and finiteness, and names the
//! field, clip and frame of the first problem.

use crate::columns::{self, Reader};
use crate::{SchemaError, Stream};
use arrow_array::{ArrayRef, RecordBatch};

/// A stream's row type.
pub trait Rows: Sized {
    const STREAM: Stream;
    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError>;
    fn from_batch(batch: &RecordBatch) -> Result<Vec<Self>, SchemaError>;
}

fn batch(stream: Stream, columns: Vec<ArrayRef>) -> Result<RecordBatch, SchemaError> {
    Ok(RecordBatch::try_new(stream.schema(), columns)?)
}

/// One hand as the upstream estimator saw it, in the camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct HandObservation {
    pub detected: bool,
    pub confidence: f32,
    /// Wrist position, 6D rotation (columns) and θ45 in the camera frame; ignored (may be zero
    /// or NaN) when undetected.
    pub pose_cam: [f32; 54],
    /// The estimator's visual feature (WiLoR: 1280-d), if it provides one.
    pub visual: Option<Vec<f32>>,
    /// Depth cues of the geometry model for this hand (the release's `depth_signal`, 3 values),
    /// if the source has them.
    pub depth: Option<Vec<f32>>,
}

/// One frame of the observation stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub clip_id: String,
    pub frame: u32,
    pub timestamp_ns: i64,
    pub hands: [HandObservation; 2],
    /// Camera-to-world g = [R_wc columns 0–1, centre].
    pub camera_pose: [f32; 9],
    pub scene_token: Option<Vec<f32>>,
    pub gt_state: Option<[f32; 108]>,
    pub gt_valid: Option<[bool; 2]>,
    /// MANO shape [left 10 ; right 10] (the same on every frame of a clip), if known.
    pub betas: Option<Vec<f32>>,
}

impl Rows for Observation {
    const STREAM: Stream = Stream::Observations;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        let mut cols = vec![
            columns::strings(rows.iter().map(|r| &r.clip_id)),
            columns::u32s(rows.iter().map(|r| r.frame).collect()),
            columns::i64s(rows.iter().map(|r| r.timestamp_ns).collect()),
        ];
        for h in 0..2 {
            cols.push(columns::bools(
                rows.iter().map(|r| r.hands[h].detected).collect(),
            ));
            cols.push(columns::f32s(
                rows.iter().map(|r| r.hands[h].confidence).collect(),
            ));
            cols.push(columns::fixed_all(
                rows.iter().map(|r| r.hands[h].pose_cam),
            )?);
            cols.push(columns::var(
                &rows
                    .iter()
                    .map(|r| r.hands[h].visual.clone())
                    .collect::<Vec<_>>(),
            )?);
        }
        cols.push(columns::fixed_all(rows.iter().map(|r| r.camera_pose))?);
        cols.push(columns::var(
            &rows
                .iter()
                .map(|r| r.scene_token.clone())
                .collect::<Vec<_>>(),
        )?);
        cols.push(columns::fixed(
            &rows.iter().map(|r| r.gt_state).collect::<Vec<_>>(),
        )?);
        cols.push(columns::opt_bools(
            rows.iter().map(|r| r.gt_valid.map(|v| v[0])).collect(),
        ));
        cols.push(columns::opt_bools(
            rows.iter().map(|r| r.gt_valid.map(|v| v[1])).collect(),
        ));
        for h in 0..2 {
            cols.push(columns::var(
                &rows
                    .iter()
                    .map(|r| r.hands[h].depth.clone())
                    .collect::<Vec<_>>(),
            )?);
        }
        cols.push(columns::var(
            &rows.iter().map(|r| r.betas.clone()).collect::<Vec<_>>(),
        )?);
        batch(Self::STREAM, cols)
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let (clip, frame, ts) = (
            r.required_strings("clip_id")?,
            r.u32s("frame")?,
            r.i64s("timestamp_ns")?,
        );
        let hand = |h: &str| -> Result<Vec<HandObservation>, SchemaError> {
            let (det, conf) = (
                r.bools(&format!("{h}_detected"))?,
                r.f32s(&format!("{h}_confidence"))?,
            );
            let pose = r.fixed::<54>(&format!("{h}_pose_cam"))?;
            let vis = r.var(&format!("{h}_visual"))?;
            let depth = r.var(&format!("{h}_depth_signal"))?;
            (0..r.rows())
                .map(|i| {
                    let detected = det[i].unwrap_or(false);
                    let pose_cam = pose[i]
                        .ok_or_else(|| r.err(&format!("{h}_pose_cam"), Some(i), "null".into()))?;
                    if detected {
                        r.finite(&format!("{h}_pose_cam"), i, &pose_cam)?;
                    }
                    if !(0.0..=1.0).contains(&conf[i]) {
                        return Err(r.err(
                            &format!("{h}_confidence"),
                            Some(i),
                            format!("{} is outside [0, 1]", conf[i]),
                        ));
                    }
                    Ok(HandObservation {
                        detected,
                        confidence: conf[i],
                        pose_cam,
                        visual: vis[i].clone(),
                        depth: depth[i].clone(),
                    })
                })
                .collect()
        };
        let (left, right) = (hand("left")?, hand("right")?);
        let cam = r.required_finite::<9>("camera_pose")?;
        let scene = r.var("scene_token")?;
        let gt = r.fixed::<108>("gt_state")?;
        let (gl, gr) = (r.bools("gt_left_valid")?, r.bools("gt_right_valid")?);
        let betas = r.var("betas")?;
        (0..r.rows())
            .map(|i| {
                if let Some(g) = &gt[i] {
                    r.finite("gt_state", i, g)?;
                }
                Ok(Observation {
                    betas: betas[i].clone(),
                    clip_id: clip[i].clone(),
                    frame: frame[i],
                    timestamp_ns: ts[i],
                    hands: [left[i].clone(), right[i].clone()],
                    camera_pose: cam[i],
                    scene_token: scene[i].clone(),
                    gt_state: gt[i],
                    gt_valid: gl[i].zip(gr[i]).map(|(a, b)| [a, b]),
                })
            })
            .collect()
    }
}

/// One frame of ȳ, δ, g in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldObservation {
    pub clip_id: String,
    pub frame: u32,
    pub y_bar: [f32; 108],
    pub detected: [bool; 2],
    pub camera_pose: [f32; 9],
    pub gt_state: Option<[f32; 108]>,
    pub gt_valid: Option<[bool; 2]>,
    /// The observation's visual feature per hand (left, right) and the scene token, passed
    /// through from the observation stream.
    pub visual: [Option<Vec<f32>>; 2],
    pub scene_token: Option<Vec<f32>>,
    /// When the world node moved the clip into its canonical frame: the way back to the
    /// source's world, x_src = R·x + t, as [R row-major (9), t (3)] (the same on every frame).
    pub to_source: Option<[f32; 12]>,
}

impl Rows for WorldObservation {
    const STREAM: Stream = Stream::WorldObservations;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        batch(
            Self::STREAM,
            vec![
                columns::strings(rows.iter().map(|r| &r.clip_id)),
                columns::u32s(rows.iter().map(|r| r.frame).collect()),
                columns::fixed_all(rows.iter().map(|r| r.y_bar))?,
                columns::bools(rows.iter().map(|r| r.detected[0]).collect()),
                columns::bools(rows.iter().map(|r| r.detected[1]).collect()),
                columns::fixed_all(rows.iter().map(|r| r.camera_pose))?,
                columns::fixed(&rows.iter().map(|r| r.gt_state).collect::<Vec<_>>())?,
                columns::opt_bools(rows.iter().map(|r| r.gt_valid.map(|v| v[0])).collect()),
                columns::opt_bools(rows.iter().map(|r| r.gt_valid.map(|v| v[1])).collect()),
                columns::var(&rows.iter().map(|r| r.visual[0].clone()).collect::<Vec<_>>())?,
                columns::var(&rows.iter().map(|r| r.visual[1].clone()).collect::<Vec<_>>())?,
                columns::var(
                    &rows
                        .iter()
                        .map(|r| r.scene_token.clone())
                        .collect::<Vec<_>>(),
                )?,
                columns::fixed(&rows.iter().map(|r| r.to_source).collect::<Vec<_>>())?,
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let (clip, frame) = (r.required_strings("clip_id")?, r.u32s("frame")?);
        let (vl, vr, scene) = (
            r.var("left_visual")?,
            r.var("right_visual")?,
            r.var("scene_token")?,
        );
        let (gl, gr) = (r.bools("gt_left_valid")?, r.bools("gt_right_valid")?);
        let (y, cam, gt) = (
            r.required_finite::<108>("y_bar")?,
            r.required_finite::<9>("camera_pose")?,
            r.fixed::<108>("gt_state")?,
        );
        let (dl, dr) = (r.bools("left_detected")?, r.bools("right_detected")?);
        let back = r.fixed::<12>("to_source")?;
        (0..r.rows())
            .map(|i| {
                if let Some(b) = &back[i] {
                    r.finite("to_source", i, b)?;
                }
                Ok(WorldObservation {
                    to_source: back[i],
                    clip_id: clip[i].clone(),
                    frame: frame[i],
                    y_bar: y[i],
                    detected: [dl[i].unwrap_or(false), dr[i].unwrap_or(false)],
                    camera_pose: cam[i],
                    gt_state: gt[i],
                    gt_valid: gl[i].zip(gr[i]).map(|(a, b)| [a, b]),
                    visual: [vl[i].clone(), vr[i].clone()],
                    scene_token: scene[i].clone(),
                })
            })
            .collect()
    }
}

/// ê (mm) and q̂ for one frame, [L_W, L_F, R_W, R_F].
#[derive(Clone, Debug, PartialEq)]
pub struct QualityRow {
    pub clip_id: String,
    pub frame: u32,
    pub error_mm: [f32; 4],
    pub quality: [f32; 4],
}

impl Rows for QualityRow {
    const STREAM: Stream = Stream::Quality;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        batch(
            Self::STREAM,
            vec![
                columns::strings(rows.iter().map(|r| &r.clip_id)),
                columns::u32s(rows.iter().map(|r| r.frame).collect()),
                columns::fixed_all(rows.iter().map(|r| r.error_mm))?,
                columns::fixed_all(rows.iter().map(|r| r.quality))?,
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let (clip, frame) = (r.required_strings("clip_id")?, r.u32s("frame")?);
        let (e, q) = (r.fixed::<4>("error_mm")?, r.fixed::<4>("quality")?);
        (0..r.rows())
            .map(|i| {
                let error_mm = e[i].ok_or_else(|| r.err("error_mm", Some(i), "null".into()))?;
                let quality = q[i].ok_or_else(|| r.err("quality", Some(i), "null".into()))?;
                if let Some(k) = error_mm.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(r.err(
                        "error_mm",
                        Some(i),
                        format!("entry {k} = {} is not a finite error ≥ 0", error_mm[k]),
                    ));
                }
                if let Some(k) = quality.iter().position(|v| !(0.0..=1.0).contains(v)) {
                    return Err(r.err(
                        "quality",
                        Some(i),
                        format!("entry {k} = {} is outside [0, 1]", quality[k]),
                    ));
                }
                Ok(QualityRow {
                    clip_id: clip[i].clone(),
                    frame: frame[i],
                    error_mm,
                    quality,
                })
            })
            .collect()
    }
}

/// The recovered world-space motion of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionRow {
    pub clip_id: String,
    pub frame: u32,
    pub method: String,
    pub state: [f32; 108],
    /// Left then right, 16 MANO joints each, xyz, metres.
    pub joints: [f32; 96],
}

impl Rows for MotionRow {
    const STREAM: Stream = Stream::Motion;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        batch(
            Self::STREAM,
            vec![
                columns::strings(rows.iter().map(|r| &r.clip_id)),
                columns::u32s(rows.iter().map(|r| r.frame).collect()),
                columns::strings(rows.iter().map(|r| &r.method)),
                columns::fixed_all(rows.iter().map(|r| r.state))?,
                columns::fixed_all(rows.iter().map(|r| r.joints))?,
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let (clip, frame, method) = (
            r.required_strings("clip_id")?,
            r.u32s("frame")?,
            r.required_strings("method")?,
        );
        let (s, j) = (
            r.required_finite::<108>("state")?,
            r.required_finite::<96>("joints")?,
        );
        (0..r.rows())
            .map(|i| {
                Ok(MotionRow {
                    clip_id: clip[i].clone(),
                    frame: frame[i],
                    method: method[i].clone(),
                    state: s[i],
                    joints: j[i],
                })
            })
            .collect()
    }
}

/// One clip × hand × protocol × method; undefined metrics are null.
#[derive(Clone, Debug, PartialEq)]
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

impl Rows for MetricsRow {
    const STREAM: Stream = Stream::Metrics;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        let opt =
            |f: fn(&MetricsRow) -> Option<f64>| columns::opt_f64s(rows.iter().map(f).collect());
        batch(
            Self::STREAM,
            vec![
                columns::strings(rows.iter().map(|r| &r.clip_id)),
                columns::strings(rows.iter().map(|r| &r.hand)),
                columns::strings(rows.iter().map(|r| &r.protocol)),
                columns::strings(rows.iter().map(|r| &r.method)),
                opt(|r| r.pa_mpjpe_mm),
                opt(|r| r.w_mpjpe_mm),
                opt(|r| r.wa_mpjpe_mm),
                opt(|r| r.accel_err_m_s2),
                opt(|r| r.rte_pct),
                columns::u32s(rows.iter().map(|r| r.n_frames).collect()),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let s = |k| r.required_strings(k);
        let (clip, hand, protocol, method) =
            (s("clip_id")?, s("hand")?, s("protocol")?, s("method")?);
        let m = |k| r.opt_f64s(k);
        let (pa, w, wa, acc, rte) = (
            m("pa_mpjpe_mm")?,
            m("w_mpjpe_mm")?,
            m("wa_mpjpe_mm")?,
            m("accel_err_m_s2")?,
            m("rte_pct")?,
        );
        let n = r.u32s("n_frames")?;
        Ok((0..r.rows())
            .map(|i| MetricsRow {
                clip_id: clip[i].clone(),
                hand: hand[i].clone(),
                protocol: protocol[i].clone(),
                method: method[i].clone(),
                pa_mpjpe_mm: pa[i],
                w_mpjpe_mm: w[i],
                wa_mpjpe_mm: wa[i],
                accel_err_m_s2: acc[i],
                rte_pct: rte[i],
                n_frames: n[i],
            })
            .collect())
    }
}

/// Control messages: a clip is complete, or the stream has ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    EndOfClip { clip_id: String },
    EndOfStream,
}

impl Rows for Control {
    const STREAM: Stream = Stream::Control;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        let kind = |c: &Control| match c {
            Control::EndOfClip { .. } => "end_of_clip",
            Control::EndOfStream => "end_of_stream",
        };
        let clip = |c: &Control| match c {
            Control::EndOfClip { clip_id } => Some(clip_id.clone()),
            Control::EndOfStream => None,
        };
        batch(
            Self::STREAM,
            vec![
                columns::strings(rows.iter().map(kind)),
                columns::opt_strings(rows.iter().map(clip).collect()),
                columns::opt_strings(vec![None; rows.len()]),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let (kind, clip) = (r.required_strings("kind")?, r.strings("clip_id")?);
        (0..r.rows())
            .map(|i| match (kind[i].as_str(), &clip[i]) {
                ("end_of_clip", Some(c)) => Ok(Control::EndOfClip { clip_id: c.clone() }),
                ("end_of_stream", _) => Ok(Control::EndOfStream),
                (k, _) => Err(r.err(
                    "kind",
                    Some(i),
                    format!("unknown control '{k}' (or end_of_clip without clip_id)"),
                )),
            })
            .collect()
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
    pub joints_m: [f32; 48],
    pub quality_wrist: f32,
    pub quality_fingers: f32,
}

impl Rows for HandFrame {
    const STREAM: Stream = Stream::Dataset;

    fn to_batch(rows: &[Self]) -> Result<RecordBatch, SchemaError> {
        let s = |f: fn(&HandFrame) -> &String| columns::strings(rows.iter().map(f));
        batch(
            Self::STREAM,
            vec![
                s(|r| &r.clip_id),
                columns::u32s(rows.iter().map(|r| r.frame).collect()),
                s(|r| &r.hand),
                s(|r| &r.method),
                s(|r| &r.run_id),
                columns::bools(rows.iter().map(|r| r.detected).collect()),
                columns::fixed_all(rows.iter().map(|r| r.wrist_m))?,
                columns::fixed_all(rows.iter().map(|r| r.rot6d))?,
                columns::fixed_all(rows.iter().map(|r| r.theta))?,
                columns::fixed_all(rows.iter().map(|r| r.joints_m))?,
                columns::f32s(rows.iter().map(|r| r.quality_wrist).collect()),
                columns::f32s(rows.iter().map(|r| r.quality_fingers).collect()),
            ],
        )
    }

    fn from_batch(b: &RecordBatch) -> Result<Vec<Self>, SchemaError> {
        let r = Reader::new(b, Self::STREAM)?;
        let s = |k| r.required_strings(k);
        let (clip, hand, method, run) = (s("clip_id")?, s("hand")?, s("method")?, s("run_id")?);
        let (frame, det) = (r.u32s("frame")?, r.bools("detected")?);
        let (w, rot, th, j) = (
            r.required_finite::<3>("wrist_m")?,
            r.required_finite::<6>("rot6d")?,
            r.required_finite::<45>("theta")?,
            r.required_finite::<48>("joints_m")?,
        );
        let (qw, qf) = (r.f32s("quality_wrist")?, r.f32s("quality_fingers")?);
        (0..r.rows())
            .map(|i| {
                if hand[i] != "left" && hand[i] != "right" {
                    return Err(r.err(
                        "hand",
                        Some(i),
                        format!("'{}' is neither left nor right", hand[i]),
                    ));
                }
                Ok(HandFrame {
                    clip_id: clip[i].clone(),
                    frame: frame[i],
                    hand: hand[i].clone(),
                    method: method[i].clone(),
                    run_id: run[i].clone(),
                    detected: det[i].unwrap_or(false),
                    wrist_m: w[i],
                    rot6d: rot[i],
                    theta: th[i],
                    joints_m: j[i],
                    quality_wrist: qw[i],
                    quality_fingers: qf[i],
                })
            })
            .collect()
    }
}
