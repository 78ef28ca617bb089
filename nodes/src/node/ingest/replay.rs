//! `--mcap FILE`: the observations of a recorded run (`record:` in a graph file), replayed
//! clip by clip in recorded order.

use super::{Clip, Source};
use anyhow::Context;
use stablehand_graph::shard::Shard;
use stablehand_schemas::rows::{Observation, Rows};
use std::path::Path;

pub struct Replay {
    clips: std::vec::IntoIter<Clip>,
}

impl Replay {
    /// The recorded clips of `shard` (by clip id).
    pub fn open(file: &Path, topic: &str, shard: Shard) -> anyhow::Result<Self> {
        let rec = stablehand_data::recording::read(file)?;
        let Some(batches) = rec.batches.get(topic) else {
            let have: Vec<_> = rec.batches.keys().cloned().collect();
            anyhow::bail!(
                "{}: no Arrow channel '{topic}' (recorded: {})",
                file.display(),
                have.join(", ")
            );
        };
        // Frames of one clip arrive together; a clip id seen again continues its clip.
        let mut clips: Vec<(String, Vec<Observation>)> = Vec::new();
        let mut index = std::collections::HashMap::new();
        for (i, b) in batches.iter().enumerate() {
            let rows = Observation::from_batch(b)
                .with_context(|| format!("{}: '{topic}' message {i}", file.display()))?;
            for r in rows {
                let i = *index.entry(r.clip_id.clone()).or_insert_with(|| {
                    clips.push((r.clip_id.clone(), Vec::new()));
                    clips.len() - 1
                });
                clips[i].1.push(r);
            }
        }
        Ok(Self {
            clips: clips
                .into_iter()
                .filter(|(id, _)| shard.keeps(id))
                .map(Ok)
                .collect::<Vec<_>>()
                .into_iter(),
        })
    }
}

impl Source for Replay {
    fn remaining(&self) -> usize {
        self.clips.len()
    }

    fn next_clip(&mut self) -> Option<Clip> {
        self.clips.next()
    }
}
