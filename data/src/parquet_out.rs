//! The motion dataset: one Parquet file per clip (`<dir>/<clip_id>.parquet`, snappy), on disk or
//! as objects (`store`), rows as `stablehand_schemas::rows::HandFrame`, schema metadata
//! preserved. Each file appears whole or not at all, and a clip whose file exists is skipped,
//! so a re-run never duplicates rows and an interrupted run loses nothing already written.

use crate::DataError;
use crate::store::Store;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use stablehand_schemas::rows::{HandFrame, Rows};
use std::path::{Path, PathBuf};

/// What [`write_clip`] did, with where the clip's file (or object) is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Written {
    New(String),
    /// The clip's file already existed; nothing was written.
    Skipped(String),
}

/// The file name of a clip's rows (clip ids are sanitised to a file name).
pub fn clip_file_name(clip_id: &str) -> String {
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
    format!("{safe}.parquet")
}

/// Where a clip's rows live under `dir`.
pub fn clip_path(dir: &Path, clip_id: &str) -> PathBuf {
    dir.join(clip_file_name(clip_id))
}

/// Write a clip's rows into `store` (a method's directory or prefix), unless it holds them
/// already: whole or not at all ([`Store::put`]).
pub fn write_clip(store: &Store, clip_id: &str, rows: &[HandFrame]) -> Result<Written, DataError> {
    let name = clip_file_name(clip_id);
    let at = store.describe(&name);
    if store.exists(&name)? {
        return Ok(Written::Skipped(at));
    }
    let buf = encode(rows).map_err(|why| DataError::Format {
        file: at.clone(),
        why,
    })?;
    store.put(&name, &buf)?;
    Ok(Written::New(at))
}

/// A clip file's bytes.
fn encode(rows: &[HandFrame]) -> Result<Vec<u8>, String> {
    let batch = HandFrame::to_batch(rows).map_err(|e| e.to_string())?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let mut buf = Vec::new();
    let mut w =
        ArrowWriter::try_new(&mut buf, batch.schema(), Some(props)).map_err(|e| e.to_string())?;
    w.write(&batch).map_err(|e| e.to_string())?;
    w.close().map_err(|e| e.to_string())?;
    Ok(buf)
}

/// The size of a clip file with no rows (its schema alone, the same for every clip but for the
/// few bytes of its statistics): a file more than twice this size holds rows, so that
/// `dataset status` reads only the small ones to tell "no rows" apart.
pub fn empty_file_bytes() -> u64 {
    encode(&[]).map_or(0, |b| b.len() as u64)
}

/// The number of rows of a clip file, read from its footer alone (0: the method's stated
/// outcome for the clip is "no rows").
pub fn clip_rows(path: &Path) -> Result<i64, DataError> {
    let f = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    footer_rows(f, &path.display().to_string())
}

/// [`clip_rows`] of the clip file `name` in `store`.
pub fn stored_clip_rows(store: &Store, name: &str) -> Result<i64, DataError> {
    match store.local_dir() {
        Some(d) => clip_rows(&d.join(name)),
        None => footer_rows(bytes::Bytes::from(store.get(name)?), &store.describe(name)),
    }
}

fn footer_rows<R: parquet::file::reader::ChunkReader + 'static>(
    r: R,
    file: &str,
) -> Result<i64, DataError> {
    let reader = SerializedFileReader::new(r).map_err(|e| DataError::Format {
        file: file.to_string(),
        why: e.to_string(),
    })?;
    Ok(reader.metadata().file_metadata().num_rows())
}

/// Read a clip file back (validating the schema and values).
pub fn read_clip(path: &Path) -> Result<Vec<HandFrame>, DataError> {
    decode(
        bytes::Bytes::from(crate::read_file(path)?),
        &path.display().to_string(),
    )
}

/// [`read_clip`] of the clip file `name` in `store`.
pub fn read_stored_clip(store: &Store, name: &str) -> Result<Vec<HandFrame>, DataError> {
    decode(bytes::Bytes::from(store.get(name)?), &store.describe(name))
}

fn decode(bytes: bytes::Bytes, file: &str) -> Result<Vec<HandFrame>, DataError> {
    let file_err = |why: String| DataError::Format {
        file: file.to_string(),
        why,
    };
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(bytes).map_err(|e| file_err(e.to_string()))?;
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
