//! The stablehand data contract: one versioned Arrow schema per stream, typed rows with
//! builders and readers, validation that names the stream, field, clip and frame, and the wire
//! format (Arrow IPC stream bytes). No math, no I/O.
//!
//! Every schema carries metadata: `stablehand.stream` (its name), `stablehand.version`
//! ([`SCHEMA_VERSION`]), `stablehand.units` and `stablehand.frame` (coordinate conventions).
//! State columns use the layout of `stablehand-geometry::state` (per hand p 3, r 6D columns,
//! θ 45; left first); poses are metres and radians; errors are millimetres.

mod columns;
pub mod ipc;
pub mod rows;

use arrow_schema::{DataType, Field, Schema, SchemaRef};
use std::collections::HashMap;
use std::sync::Arc;

/// Version of every schema below; readers refuse other versions.
pub const SCHEMA_VERSION: &str = "1";

/// Channels of one hand's pose, of the two-hand state, of a camera pose, and of q / ê.
pub const HAND_DIM: i32 = 54;
pub const STATE_DIM: i32 = 108;
pub const CAMERA_DIM: i32 = 9;
pub const QUALITY_DIM: i32 = 4;
/// 2 hands × 16 joints × xyz.
pub const JOINTS_DIM: i32 = 96;

/// The streams of a pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stream {
    /// Per-frame estimator output in the camera frame (ingest → world).
    Observations,
    /// ȳ, δ, g in the world frame (world → quality, sampler).
    WorldObservations,
    /// ê and q̂ (quality → sampler).
    Quality,
    /// The recovered motion: state and joints (sampler → metrics, writers).
    Motion,
    /// One row per clip × hand × protocol × method (metrics → sinks).
    Metrics,
    /// End of clip / end of stream.
    Control,
    /// The motion dataset written to Parquet: one row per clip × frame × hand.
    Dataset,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SchemaError {
    #[error("{stream}: schema mismatch: {why}")]
    Schema { stream: &'static str, why: String },
    #[error("{stream}: field '{field}'{}: {why}", at(.clip, .frame))]
    Field {
        stream: &'static str,
        field: String,
        clip: Option<String>,
        frame: Option<u32>,
        why: String,
    },
    #[error("arrow: {0}")]
    Arrow(String),
}

fn at(clip: &Option<String>, frame: &Option<u32>) -> String {
    match (clip, frame) {
        (Some(c), Some(f)) => format!(" (clip {c}, frame {f})"),
        (Some(c), None) => format!(" (clip {c})"),
        _ => String::new(),
    }
}

impl From<arrow_schema::ArrowError> for SchemaError {
    fn from(e: arrow_schema::ArrowError) -> Self {
        SchemaError::Arrow(e.to_string())
    }
}

pub(crate) fn f32_list(name: &str, width: i32, nullable: bool) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(
            Arc::new(Field::new_list_field(DataType::Float32, false)),
            width,
        ),
        nullable,
    )
}

fn var_f32_list(name: &str) -> Field {
    Field::new(
        name,
        DataType::List(Arc::new(Field::new_list_field(DataType::Float32, false))),
        true,
    )
}

impl Stream {
    pub const ALL: [Stream; 7] = [
        Stream::Observations,
        Stream::WorldObservations,
        Stream::Quality,
        Stream::Motion,
        Stream::Metrics,
        Stream::Control,
        Stream::Dataset,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stream::Observations => "observations",
            Stream::WorldObservations => "world_observations",
            Stream::Quality => "quality",
            Stream::Motion => "motion",
            Stream::Metrics => "metrics",
            Stream::Control => "control",
            Stream::Dataset => "motion_dataset",
        }
    }

    fn conventions(self) -> (&'static str, &'static str) {
        match self {
            Stream::Observations => (
                "m, rad; confidence in [0,1]",
                "hand poses in the camera frame (OpenCV axes); camera pose camera-to-world",
            ),
            Stream::WorldObservations | Stream::Motion => {
                ("m, rad", "world frame; camera pose camera-to-world")
            }
            Stream::Quality => (
                "error mm; quality in [0,1]",
                "order [left wrist, left fingers, right wrist, right fingers]",
            ),
            Stream::Metrics => (
                "mm, m/s^2, %",
                "protocols paper | release | hawor (shared/specs/metrics.md)",
            ),
            Stream::Control => ("", ""),
            Stream::Dataset => (
                "m, rad; error mm; quality in [0,1]",
                "world frame; one row per clip x frame x hand; joints are the 16 MANO joints",
            ),
        }
    }

    fn fields(self) -> Vec<Field> {
        let key = || {
            vec![
                Field::new("clip_id", DataType::Utf8, false),
                Field::new("frame", DataType::UInt32, false),
            ]
        };
        let mut f = match self {
            Stream::Control | Stream::Dataset => vec![],
            _ => key(),
        };
        match self {
            Stream::Observations => {
                f.push(Field::new("timestamp_ns", DataType::Int64, false));
                for h in ["left", "right"] {
                    f.push(Field::new(
                        format!("{h}_detected"),
                        DataType::Boolean,
                        false,
                    ));
                    f.push(Field::new(
                        format!("{h}_confidence"),
                        DataType::Float32,
                        false,
                    ));
                    f.push(f32_list(&format!("{h}_pose_cam"), HAND_DIM, false));
                    f.push(var_f32_list(&format!("{h}_visual")));
                }
                f.push(f32_list("camera_pose", CAMERA_DIM, false));
                f.push(var_f32_list("scene_token"));
                f.push(f32_list("gt_state", STATE_DIM, true));
                f.push(Field::new("gt_left_valid", DataType::Boolean, true));
                f.push(Field::new("gt_right_valid", DataType::Boolean, true));
                f.push(var_f32_list("left_depth_signal"));
                f.push(var_f32_list("right_depth_signal"));
                f.push(var_f32_list("betas"));
            }
            Stream::WorldObservations => {
                f.push(f32_list("y_bar", STATE_DIM, false));
                f.push(Field::new("left_detected", DataType::Boolean, false));
                f.push(Field::new("right_detected", DataType::Boolean, false));
                f.push(f32_list("camera_pose", CAMERA_DIM, false));
                f.push(f32_list("gt_state", STATE_DIM, true));
                f.push(Field::new("gt_left_valid", DataType::Boolean, true));
                f.push(Field::new("gt_right_valid", DataType::Boolean, true));
                f.push(var_f32_list("left_visual"));
                f.push(var_f32_list("right_visual"));
                f.push(var_f32_list("scene_token"));
                f.push(f32_list("to_source", 12, true));
            }
            Stream::Quality => {
                f.push(f32_list("error_mm", QUALITY_DIM, false));
                f.push(f32_list("quality", QUALITY_DIM, false));
            }
            Stream::Motion => {
                f.push(Field::new("method", DataType::Utf8, false));
                f.push(f32_list("state", STATE_DIM, false));
                f.push(f32_list("joints", JOINTS_DIM, false));
            }
            Stream::Metrics => {
                f = vec![
                    Field::new("clip_id", DataType::Utf8, false),
                    Field::new("hand", DataType::Utf8, false),
                    Field::new("protocol", DataType::Utf8, false),
                    Field::new("method", DataType::Utf8, false),
                ];
                for m in [
                    "pa_mpjpe_mm",
                    "w_mpjpe_mm",
                    "wa_mpjpe_mm",
                    "accel_err_m_s2",
                    "rte_pct",
                ] {
                    f.push(Field::new(m, DataType::Float64, true));
                }
                f.push(Field::new("n_frames", DataType::UInt32, false));
            }
            Stream::Dataset => {
                f = vec![
                    Field::new("clip_id", DataType::Utf8, false),
                    Field::new("frame", DataType::UInt32, false),
                    Field::new("hand", DataType::Utf8, false),
                    Field::new("method", DataType::Utf8, false),
                    Field::new("run_id", DataType::Utf8, false),
                    Field::new("detected", DataType::Boolean, false),
                    f32_list("wrist_m", 3, false),
                    f32_list("rot6d", 6, false),
                    f32_list("theta", 45, false),
                    f32_list("joints_m", 48, false),
                    Field::new("quality_wrist", DataType::Float32, false),
                    Field::new("quality_fingers", DataType::Float32, false),
                ];
            }
            Stream::Control => {
                f.push(Field::new("kind", DataType::Utf8, false));
                f.push(Field::new("clip_id", DataType::Utf8, true));
                f.push(Field::new("detail", DataType::Utf8, true));
            }
        }
        f
    }

    /// The Arrow schema of this stream, with its metadata.
    pub fn schema(self) -> SchemaRef {
        let (units, frame) = self.conventions();
        let meta = HashMap::from([
            ("stablehand.stream".to_string(), self.name().to_string()),
            ("stablehand.version".to_string(), SCHEMA_VERSION.to_string()),
            ("stablehand.units".to_string(), units.to_string()),
            ("stablehand.frame".to_string(), frame.to_string()),
        ]);
        Arc::new(Schema::new_with_metadata(self.fields(), meta))
    }

    /// Check that `schema` is this stream's, at this version, with the same fields.
    pub fn check(self, schema: &Schema) -> Result<(), SchemaError> {
        let err = |why: String| SchemaError::Schema {
            stream: self.name(),
            why,
        };
        let meta = schema.metadata();
        match meta.get("stablehand.stream") {
            Some(s) if s == self.name() => {}
            other => {
                return Err(err(format!(
                    "expected stream '{}', got {:?}",
                    self.name(),
                    other
                )));
            }
        }
        match meta.get("stablehand.version") {
            Some(v) if v == SCHEMA_VERSION => {}
            other => {
                return Err(err(format!(
                    "unsupported schema version {other:?} (this build reads {SCHEMA_VERSION})"
                )));
            }
        }
        let expected = self.schema();
        for f in expected.fields() {
            match schema.field_with_name(f.name()) {
                Ok(g) if g.data_type() == f.data_type() => {}
                Ok(g) => {
                    return Err(err(format!(
                        "field '{}': expected {}, got {}",
                        f.name(),
                        f.data_type(),
                        g.data_type()
                    )));
                }
                Err(_) => return Err(err(format!("missing field '{}'", f.name()))),
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_checks_against_itself_and_no_other() {
        for s in Stream::ALL {
            s.check(&s.schema()).unwrap();
            for o in Stream::ALL.iter().filter(|o| **o != s) {
                assert!(o.check(&s.schema()).is_err(), "{o:?} accepted {s:?}");
            }
        }
    }

    #[test]
    fn version_mismatch_is_refused_with_the_stream_named() {
        let s = Stream::Quality.schema();
        let mut meta = s.metadata().clone();
        meta.insert("stablehand.version".to_string(), "0".to_string());
        let old = Schema::new_with_metadata(s.fields().clone(), meta);
        let e = Stream::Quality.check(&old).unwrap_err().to_string();
        assert!(e.contains("quality") && e.contains("version"), "{e}");
    }
}
