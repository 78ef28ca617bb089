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

/// The end-of-stream marker: continuation token then a zero length.
const EOS: [u8; 8] = [0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0];

/// The encapsulated IPC Schema message alone (what an MCAP `arrow` channel's schema record
/// holds): a stream of no batches without its end-of-stream marker.
pub fn encode_schema_message(schema: &arrow_schema::Schema) -> Result<Vec<u8>, SchemaError> {
    let opts = IpcWriteOptions::try_new(ALIGNMENT, false, arrow_ipc::MetadataVersion::V5)?;
    let encoder = StreamEncoder::try_new_with_options(schema, opts)?;
    let mut out: Vec<u8> = encoder
        .finish()?
        .iter()
        .flat_map(|p| p.as_slice().iter().copied())
        .collect();
    strip_eos(&mut out)?;
    Ok(out)
}

/// One encapsulated IPC RecordBatch message (what an MCAP `arrow` channel's message holds);
/// after its schema message it forms a stream.
pub fn encode_batch_message(batch: &RecordBatch) -> Result<Vec<u8>, SchemaError> {
    let schema_len = encode_schema_message(batch.schema_ref())?.len();
    let mut out = encode_stream(std::slice::from_ref(batch))?;
    strip_eos(&mut out)?;
    out.drain(..schema_len);
    Ok(out)
}

/// Decode one batch message against its schema message (the inverse of the two above).
pub fn decode_batch_message(
    schema: &[u8],
    message: &[u8],
) -> Result<Vec<RecordBatch>, SchemaError> {
    let mut bytes = arrow_buffer::MutableBuffer::with_capacity(schema.len() + message.len() + 8);
    bytes.extend_from_slice(schema);
    bytes.extend_from_slice(message);
    bytes.extend_from_slice(&EOS);
    decode_stream(bytes.into())
}

fn strip_eos(stream: &mut Vec<u8>) -> Result<(), SchemaError> {
    if !stream.ends_with(&EOS) {
        return Err(SchemaError::Arrow(
            "IPC stream without its end-of-stream marker".into(),
        ));
    }
    stream.truncate(stream.len() - EOS.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{Float32Array, Int64Array};
    use arrow_schema::{DataType, Field, Schema};
    use std::sync::Arc;

    fn batch(offset: i64) -> RecordBatch {
        let schema = Schema::new(vec![
            Field::new("frame", DataType::Int64, false),
            Field::new("x", DataType::Float32, true),
        ])
        .with_metadata(std::collections::HashMap::from([(
            "version".to_string(),
            "1".to_string(),
        )]));
        RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from_iter_values(offset..offset + 5)),
                Arc::new(Float32Array::from(vec![
                    Some(0.5),
                    None,
                    Some(2.0),
                    None,
                    Some(-1.0),
                ])),
            ],
        )
        .unwrap()
    }

    #[test]
    fn schema_and_batch_messages_are_the_stream_cut_at_its_message_boundaries() {
        let b = batch(3);
        let mut joined = encode_schema_message(b.schema_ref()).unwrap();
        joined.extend(encode_batch_message(&b).unwrap());
        joined.extend(EOS);
        assert_eq!(joined, encode_stream(std::slice::from_ref(&b)).unwrap());
    }

    #[test]
    fn each_batch_message_decodes_on_its_own_against_the_schema_message() {
        let schema = encode_schema_message(batch(0).schema_ref()).unwrap();
        for offset in [0, 100] {
            let message = encode_batch_message(&batch(offset)).unwrap();
            let back = decode_batch_message(&schema, &message).unwrap();
            assert_eq!(back, vec![batch(offset)]);
            assert_eq!(back[0].schema().metadata()["version"], "1");
        }
        let truncated = encode_batch_message(&batch(0)).unwrap();
        assert!(decode_batch_message(&schema, &truncated[..truncated.len() / 2]).is_err());
    }
}
