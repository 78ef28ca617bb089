//! The motion dataset on disk: one Parquet file per clip (`<dir>/<clip_id>.parquet`, snappy),
//! rows as `stablehand_schemas::rows::HandFrame`, schema metadata preserved. Each file is
//! written to a temporary name and renamed into place, and a clip whose file exists is skipped,
//! so a re-run never duplicates rows and an interrupted run loses nothing already written.

use crate::DataError;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use stablehand_schemas::rows::{HandFrame, Rows};
use std::path::{Path, PathBuf};

/// What [`write_clip`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Written {
    New(PathBuf),
    /// The clip's file already existed; nothing was written.
    Skipped(PathBuf),
}

/// Where a clip's rows live under `dir` (clip ids are sanitised to a file name).
pub fn clip_path(dir: &Path, clip_id: &str) -> PathBuf {
    let safe: String = clip_id
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("{safe}.parquet"))
}

pub fn write_clip(dir: &Path, clip_id: &str, rows: &[HandFrame]) -> Result<Written, DataError> {
    let path = clip_path(dir, clip_id);
    if path.exists() {
        return Ok(Written::Skipped(path));
    }
    let file_err = |why: String| DataError::Format {
        file: path.display().to_string(),
        why,
    };
    let batch = HandFrame::to_batch(rows).map_err(|e| file_err(e.to_string()))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut buf = Vec::new();
    let mut w = ArrowWriter::try_new(&mut buf, batch.schema(), Some(props))
        .map_err(|e| file_err(e.to_string()))?;
    w.write(&batch).map_err(|e| file_err(e.to_string()))?;
    w.close().map_err(|e| file_err(e.to_string()))?;
    crate::write_atomic(&path, &buf)?;
    Ok(Written::New(path))
}

/// The number of rows of a clip file, read from its footer alone (0: the method's stated
/// outcome for the clip is "no rows").
pub fn clip_rows(path: &Path) -> Result<i64, DataError> {
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let reader = SerializedFileReader::new(f).map_err(|e| DataError::Format {
        file: path.display().to_string(),
        why: e.to_string(),
    })?;
    Ok(reader.metadata().file_metadata().num_rows())
}

/// Read a clip file back (validating the schema and values).
pub fn read_clip(path: &Path) -> Result<Vec<HandFrame>, DataError> {
    let file_err = |why: String| DataError::Format {
        file: path.display().to_string(),
        why,
    };
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| file_err(e.to_string()))?;
    // Batches come back without the schema's metadata; reattach it so the reader can check the
    // stream name and version.
    let schema = builder.schema().clone();
    let reader = builder.build().map_err(|e| file_err(e.to_string()))?;
    let mut out = Vec::new();
    for b in reader {
        let b = b
            .and_then(|b| b.with_schema(schema.clone()))
            .map_err(|e| file_err(e.to_string()))?;
        out.extend(HandFrame::from_batch(&b).map_err(|e| file_err(e.to_string()))?);
    }
    Ok(out)
}
