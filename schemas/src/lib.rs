//! The stablehand data contract: one versioned Arrow schema per stream, typed rows with
//! builders and readers, validation that names the stream, field, clip and frame, and the wire
//! format (Arrow IPC stream bytes). No math, no I/O.
//!
//! Every schema carries metadata: `stablehand.stream` (its name), `stablehand.version`
//! ([`SCHEMA_VERSION`]), `stablehand.units` and `stablehand.frame` (coordinate conventions).
//! State columns use the layout of `stablehand-geometry::state` (per hand p 3, r 6D columns,
//! θ 45; left first); poses are metres and radians; errors are millimetres.
//!
//! Each stream's columns are declared once, in its row type's table (`rows.rs`, through
//! [`contract`]): the schema, the writer, the reader and `stablehand schema` come from it.

mod columns;
pub mod contract;
pub mod ipc;
pub mod rows;

use arrow_schema::{Field, Schema, SchemaRef};
use std::collections::HashMap;
use std::sync::Arc;

/// Version of every schema below; readers refuse other versions.
pub const SCHEMA_VERSION: &str = "1";

/// The streams of a pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stream {
    /// An upstream estimator's hand keypoints in the camera frame (an estimator node → fit).
    Landmarks,
    /// Per-frame estimator output in the camera frame (ingest or fit → world).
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

/// `contract::$f::<T>()` for the row type `T` of stream `$s`: the one map from stream to rows.
macro_rules! by_row_type {
    ($s:expr, $f:ident) => {
        match $s {
            Stream::Landmarks => contract::$f::<rows::LandmarkRow>(),
            Stream::Observations => contract::$f::<rows::Observation>(),
            Stream::WorldObservations => contract::$f::<rows::WorldObservation>(),
            Stream::Quality => contract::$f::<rows::QualityRow>(),
            Stream::Motion => contract::$f::<rows::MotionRow>(),
            Stream::Metrics => contract::$f::<rows::MetricsRow>(),
            Stream::Control => contract::$f::<rows::ControlRow>(),
            Stream::Dataset => contract::$f::<rows::HandFrame>(),
        }
    };
}

impl Stream {
    pub const ALL: [Stream; 8] = [
        Stream::Landmarks,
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
            Stream::Landmarks => "landmarks",
            Stream::Observations => "observations",
            Stream::WorldObservations => "world_observations",
            Stream::Quality => "quality",
            Stream::Motion => "motion",
            Stream::Metrics => "metrics",
            Stream::Control => "control",
            Stream::Dataset => "motion_dataset",
        }
    }

    /// Its units and coordinate conventions (the schema's `stablehand.units` and
    /// `stablehand.frame`).
    pub fn conventions(self) -> (&'static str, &'static str) {
        match self {
            Stream::Landmarks => (
                "m; score in [0,1]",
                "21 keypoints per hand in the camera frame (OpenCV axes), OpenPose/MediaPipe order; camera pose camera-to-world",
            ),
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

    /// Its columns, from its row type's table.
    pub fn fields(self) -> Vec<Field> {
        by_row_type!(self, fields)
    }

    /// Its columns described (name, type, nullability, units, check, doc).
    pub fn describe(self) -> Vec<contract::ColumnInfo> {
        by_row_type!(self, describe)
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
