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
        let tmp = path.with_extension(format!("mcap.tmp-{}", std::process::id()));
        let file = std::fs::File::create(&tmp).map_err(|e| DataError::io(&tmp, e))?;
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
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    let mut channels = BTreeMap::new();
    let mut messages: Vec<(u64, String, Vec<RecordBatch>)> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| fmt(path, e))? {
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
