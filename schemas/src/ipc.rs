//! The wire format: Arrow IPC stream bytes (schema message, record-batch messages, end-of-stream
//! marker), 64-byte body alignment, no dictionaries and no compression, so that each batch
//! decodes on its own and zero-copy.
//!
//! [`encode_parts`] yields the stream as a list of buffers — small framing/metadata pieces and
//! the batches' own column buffers, uncopied — so a transport can size its message exactly and
//! write it into shared memory with one copy ([`write_parts`]).

use crate::SchemaError;
use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::StreamDecoder;
use arrow_ipc::writer::{IpcWriteOptions, StreamEncoder};
use std::mem::MaybeUninit;

/// Body alignment of every message on the wire.
pub const ALIGNMENT: usize = 64;

/// The stream for `batches` (all of one schema) as ordered buffers; the column buffers are the
/// batches' own (no copy). Concatenated, they are a complete IPC stream.
pub fn encode_parts(batches: &[RecordBatch]) -> Result<Vec<Buffer>, SchemaError> {
    let Some(first) = batches.first() else {
        return Err(SchemaError::Arrow("no batches to encode".into()));
    };
    let opts = IpcWriteOptions::try_new(ALIGNMENT, false, arrow_ipc::MetadataVersion::V5)?;
    let mut encoder = StreamEncoder::try_new_with_options(first.schema_ref(), opts)?;
    let mut parts = Vec::new();
    for b in batches {
        parts.extend(encoder.encode(b)?);
    }
    parts.extend(encoder.finish()?);
    Ok(parts)
}

/// Total bytes of `parts`.
pub fn parts_len(parts: &[Buffer]) -> usize {
    parts.iter().map(|p| p.len()).sum()
}

/// Copy `parts` into `dst` (exactly [`parts_len`] bytes), initialising all of it.
pub fn write_parts(parts: &[Buffer], dst: &mut [MaybeUninit<u8>]) -> Result<(), SchemaError> {
    if dst.len() != parts_len(parts) {
        return Err(SchemaError::Arrow(format!(
            "destination holds {} bytes, the message has {}",
            dst.len(),
            parts_len(parts)
        )));
    }
    let mut at = 0;
    for p in parts {
        let src = p.as_slice();
        // SAFETY: MaybeUninit<u8> has the layout of u8; every byte of dst is written exactly once.
        let src: &[MaybeUninit<u8>] =
            unsafe { std::slice::from_raw_parts(src.as_ptr().cast(), src.len()) };
        dst[at..at + src.len()].copy_from_slice(src);
        at += src.len();
    }
    Ok(())
}

/// Encode batches (all of one schema) as a complete IPC stream in one vector.
pub fn encode_stream(batches: &[RecordBatch]) -> Result<Vec<u8>, SchemaError> {
    let parts = encode_parts(batches)?;
    let mut out = Vec::with_capacity(parts_len(&parts));
    for p in &parts {
        out.extend_from_slice(p.as_slice());
    }
    Ok(out)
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
