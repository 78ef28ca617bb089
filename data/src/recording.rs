//! MCAP recordings of a run (the `record` node writes them, ingest's `--mcap` source replays
//! them).
//!
//! Each recorded stream `node/output` is one channel with message encoding `arrow`, in the
//! layout proposed for MCAP (foxglove/mcap #1748): the schema record holds the encapsulated IPC
//! Schema message (schema encoding `arrow`), every message one encapsulated IPC RecordBatch; the
//! two concatenated are an IPC stream any Arrow reader opens. No compression (chunks are plain),
//! so any MCAP reader can read the file. Other channels (Foxglove-visible JSON) go through
//! [`Recorder::channel`] / [`Recorder::write`]. `log_time` is the receive time, `publish_time` the
//! source time, both in nanoseconds; sequence numbers count per channel. The file is written
//! under a temporary name and renamed into place by [`Recorder::finish`].

use crate::DataError;
use arrow_array::RecordBatch;
use stablehand_schemas::ipc::{decode_batch_message, encode_batch_message, encode_schema_message};
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Message (and schema) encoding of the Arrow channels.
pub const ARROW_ENCODING: &str = "arrow";

pub struct Recorder {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    /// Topic → channel id and the next sequence number.
    channels: HashMap<String, (u16, u32)>,
    path: PathBuf,
    tmp: PathBuf,
    pub messages: u64,
}

impl Recorder {
    pub fn create(path: &Path) -> Result<Self, DataError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
        }
        if let Some(dir) = path.parent() {
            crate::remove_stale_temps(dir);
        }
        let tmp = crate::temp_path(path);
        // Locked while recording: this writer runs (`remove_stale_temps`).
        let file = crate::create_locked(&tmp).map_err(|e| DataError::io(&tmp, e))?;
        let writer = mcap::WriteOptions::new()
            .profile("stablehand")
            .library(concat!("stablehand ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|e| fmt(path, e))?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            path: path.to_path_buf(),
            tmp,
            messages: 0,
        })
    }

    /// The channel of `topic`, registered with its schema the first time.
    pub fn channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        message_encoding: &str,
    ) -> Result<u16, DataError> {
        if let Some((id, _)) = self.channels.get(topic) {
            return Ok(*id);
        }
        let (name, encoding, data) = schema;
        let schema_id = self
            .writer
            .add_schema(name, encoding, data)
            .map_err(|e| fmt(&self.path, e))?;
        let id = self
            .writer
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| fmt(&self.path, e))?;
        self.channels.insert(topic.to_string(), (id, 0));
        Ok(id)
    }

    /// One message on `topic` (registered before with [`Recorder::channel`]).
    pub fn write(
        &mut self,
        topic: &str,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), DataError> {
        let Some((channel_id, seq)) = self.channels.get_mut(topic) else {
            return Err(fmt(&self.path, format!("topic '{topic}' has no channel")));
        };
        let header = mcap::records::MessageHeader {
            channel_id: *channel_id,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        *seq += 1;
        self.messages += 1;
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| fmt(&self.path, e))
    }

    /// One Arrow batch on `topic`'s `arrow` channel (named after the batch's stream schema).
    pub fn write_batch(
        &mut self,
        topic: &str,
        batch: &RecordBatch,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), DataError> {
        let path = self.path.clone();
        let arrow = |e: stablehand_schemas::SchemaError| fmt(&path, format!("{topic}: {e}"));
        if !self.channels.contains_key(topic) {
            let schema = encode_schema_message(batch.schema_ref()).map_err(arrow)?;
            let name = batch
                .schema_ref()
                .metadata()
                .get("stablehand.stream")
                .cloned()
                .unwrap_or_else(|| topic.to_string());
            self.channel(topic, (&name, ARROW_ENCODING, &schema), ARROW_ENCODING)?;
        }
        let message = encode_batch_message(batch).map_err(arrow)?;
        self.write(topic, &message, log_time_ns, publish_time_ns)
    }

    /// Write the summary and index, and move the file into place.
    pub fn finish(mut self) -> Result<PathBuf, DataError> {
        self.writer.finish().map_err(|e| fmt(&self.path, e))?;
        drop(self.writer);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| DataError::io(&self.path, e))?;
        Ok(self.path)
    }
}

fn fmt(path: &Path, why: impl std::fmt::Display) -> DataError {
    DataError::Format {
        file: path.display().to_string(),
        why: why.to_string(),
    }
}

/// A recording read back: its channels' topics and encodings, and its Arrow batches by topic
/// in log-time order.
pub struct Recording {
    pub channels: Vec<(String, String)>,
    pub batches: BTreeMap<String, Vec<RecordBatch>>,
}

pub fn read(path: &Path) -> Result<Recording, DataError> {
    let bytes = crate::read_file(path)?;
    read_bytes(&bytes, path)
}

/// [`read`] on the bytes of a recording; `path` names it in errors.
pub fn read_bytes(bytes: &[u8], path: &Path) -> Result<Recording, DataError> {
    check_lengths(bytes).map_err(|e| fmt(path, e))?;
    let mut channels = BTreeMap::new();
    let mut messages: Vec<(u64, String, Vec<RecordBatch>)> = Vec::new();
    for m in mcap::MessageStream::new(bytes).map_err(|e| fmt(path, e))? {
        let m = m.map_err(|e| fmt(path, e))?;
        let topic = m.channel.topic.clone();
        channels.insert(topic.clone(), m.channel.message_encoding.clone());
        if m.channel.message_encoding != ARROW_ENCODING {
            continue;
        }
        let Some(schema) = &m.channel.schema else {
            return Err(fmt(path, format!("arrow channel '{topic}' has no schema")));
        };
        let batches = decode_batch_message(&schema.data, &m.data).map_err(|e| {
            fmt(
                path,
                format!("channel '{topic}', message {}: {e}", m.sequence),
            )
        })?;
        messages.push((m.log_time, topic, batches));
    }
    // Stable: messages of equal time keep their order in the file.
    messages.sort_by_key(|(t, _, _)| *t);
    let mut batches: BTreeMap<String, Vec<RecordBatch>> = BTreeMap::new();
    for (_, topic, b) in messages {
        batches.entry(topic).or_default().extend(b);
    }
    Ok(Recording {
        channels: channels.into_iter().collect(),
        batches,
    })
}

const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Every length prefix of every record checked against the bytes that hold it, before the
/// `mcap` reader sees the file: it allocates strings and byte arrays at their declared length
/// first (a 4-byte length field could ask for 4 GiB), so a corrupt or hostile file must be
/// refused here. Field layouts from the MCAP specification's record list.
fn check_lengths(bytes: &[u8]) -> Result<(), String> {
    let body = bytes
        .strip_prefix(MAGIC)
        .ok_or("not an MCAP file (no magic at the start)")?;
    check_records(body, false)
}

fn check_records(mut b: &[u8], in_chunk: bool) -> Result<(), String> {
    let mut index = 0;
    while !b.is_empty() {
        if !in_chunk && b == MAGIC {
            return Ok(());
        }
        let mut c = Fields(b);
        let op = c.take(1)?[0];
        let len = c.u64()?;
        let record = c.take(len)?;
        let place = if in_chunk {
            "record in a chunk"
        } else {
            "record"
        };
        check_record(op, record, in_chunk)
            .map_err(|e| format!("{place} {index} (opcode 0x{op:02x}): {e}"))?;
        b = c.0;
        index += 1;
    }
    Ok(())
}

fn check_record(op: u8, record: &[u8], in_chunk: bool) -> Result<(), String> {
    let mut c = Fields(record);
    match op {
        0x01 => {
            c.string()?;
            c.string()?;
        }
        0x03 => {
            c.take(2)?;
            c.string()?;
            c.string()?;
            c.bytes32()?;
        }
        0x04 => {
            c.take(4)?;
            c.string()?;
            c.string()?;
            c.string_map()?;
        }
        0x06 => {
            c.take(8 + 8)?;
            let uncompressed = c.u64()?;
            c.take(4)?;
            let compression = c.string()?;
            let records = c.bytes64()?;
            if !compression.is_empty() {
                return Err(format!(
                    "chunk compression '{}' is not supported by this build",
                    String::from_utf8_lossy(compression)
                ));
            }
            if uncompressed != records.len() as u64 || in_chunk {
                return Err("malformed chunk".into());
            }
            check_records(records, true)?;
        }
        0x07 | 0x0B => {
            c.take(if op == 0x07 { 2 } else { 8 + 2 + 4 * 4 + 8 + 8 })?;
            c.bytes32()?;
        }
        0x08 => {
            c.take(32)?;
            c.bytes32()?;
            c.take(8)?;
            c.string()?;
            c.take(16)?;
        }
        0x09 => {
            c.take(16)?;
            c.string()?;
            c.string()?;
            c.bytes64()?;
        }
        0x0A => {
            c.take(40)?;
            c.string()?;
            c.string()?;
        }
        0x0C => {
            c.string()?;
            c.string_map()?;
        }
        0x0D => {
            c.take(16)?;
            c.string()?;
        }
        _ => {}
    }
    Ok(())
}

/// A cursor over a record's fields; every read is bounds-checked.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: u64) -> Result<&'a [u8], String> {
        if n > self.0.len() as u64 {
            return Err(format!(
                "a field of {n} bytes where {} remain",
                self.0.len()
            ));
        }
        let (head, rest) = self.0.split_at(n as usize);
        self.0 = rest;
        Ok(head)
    }

    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }

    fn string(&mut self) -> Result<&'a [u8], String> {
        self.bytes32()
    }

    fn bytes32(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()?;
        self.take(u64::from(n))
    }

    fn bytes64(&mut self) -> Result<&'a [u8], String> {
        let n = self.u64()?;
        self.take(n)
    }

    fn string_map(&mut self) -> Result<(), String> {
        let mut entries = Fields(self.bytes32()?);
        while !entries.0.is_empty() {
            entries.string()?;
            entries.string()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_schemas::rows::{QualityRow, Rows};

    fn recording() -> Vec<u8> {
        let path = std::env::temp_dir().join(format!("sh-rec-test-{}.mcap", std::process::id()));
        let mut rec = Recorder::create(&path).unwrap();
        let rows: Vec<QualityRow> = (0..3)
            .map(|i| QualityRow {
                clip_id: "c".into(),
                frame: i,
                error_mm: [1.0; 4],
                quality: [0.5; 4],
            })
            .collect();
        rec.write_batch("quality/q", &QualityRow::to_batch(&rows).unwrap(), 1, 1)
            .unwrap();
        let path = rec.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(path).unwrap();
        bytes
    }

    #[test]
    fn a_length_field_past_its_record_is_refused_before_the_mcap_reader_allocates_it() {
        let good = recording();
        assert_eq!(
            read_bytes(&good, Path::new("r.mcap"))
                .unwrap()
                .batches
                .len(),
            1
        );
        // The first top-level Schema record (opcode 0x03): its name's u32 length prefix follows
        // the opcode, the u64 record length and the u16 id.
        let mut at = MAGIC.len();
        while good[at] != 0x03 {
            at += 9 + u64::from_le_bytes(good[at + 1..at + 9].try_into().unwrap()) as usize;
        }
        let mut bad = good.clone();
        bad[at + 11..at + 15].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
        let Err(err) = read_bytes(&bad, Path::new("r.mcap")) else {
            panic!("a schema name of 2 GiB in a small file was accepted");
        };
        let err = err.to_string();
        assert!(
            err.contains("r.mcap") && err.contains("bytes where"),
            "{err}"
        );
        assert!(read_bytes(b"not mcap", Path::new("x.mcap")).is_err());
    }
}
