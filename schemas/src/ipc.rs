//! The wire format: Arrow IPC stream bytes (schema message, record-batch messages, end-of-stream
//! marker), 64-byte body alignment, no dictionaries and no compression, so that each batch
//! decodes on its own and zero-copy.

use crate::SchemaError;
use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::StreamDecoder;
use arrow_ipc::writer::{IpcWriteOptions, StreamWriter};

/// Encode batches (all of one schema) as a complete IPC stream.
pub fn encode_stream(batches: &[RecordBatch]) -> Result<Vec<u8>, SchemaError> {
    let Some(first) = batches.first() else {
        return Err(SchemaError::Arrow("no batches to encode".into()));
    };
    let opts = IpcWriteOptions::try_new(64, false, arrow_ipc::MetadataVersion::V5)?;
    let mut w = StreamWriter::try_new_with_options(Vec::new(), first.schema_ref(), opts)?;
    for b in batches {
        w.write(b)?;
    }
    w.finish()?;
    Ok(w.into_inner()?)
}

/// Decode an IPC stream held in `buffer`. The arrays slice `buffer` (no copy); misaligned
/// bodies are an error rather than a silent copy.
pub fn decode_stream(buffer: Buffer) -> Result<Vec<RecordBatch>, SchemaError> {
    let mut decoder = StreamDecoder::new().with_require_alignment(true);
    let mut buf = buffer;
    let mut out = Vec::new();
    while !buf.is_empty() {
        let before = buf.len();
        if let Some(b) = decoder.decode(&mut buf)? {
            out.push(b);
        }
        if buf.len() == before {
            return Err(SchemaError::Arrow(
                "IPC decoder made no progress (corrupt stream)".into(),
            ));
        }
    }
    decoder.finish()?;
    Ok(out)
}
