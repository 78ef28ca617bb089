//! `--mcap FILE`: the observations of a recorded run (`record:` in a graph file), replayed
//! clip by clip in recorded order.

use super::{Clip, Source};
use stablehand_graph::shard::Shard;
use std::path::Path;

pub struct Replay {
    clips: std::vec::IntoIter<Clip>,
}

impl Replay {
    /// The recorded clips of `shard` (by clip id).
    pub fn open(file: &Path, topic: &str, shard: Shard) -> anyhow::Result<Self> {
        let clips = crate::clips::recorded_clips(file, topic)?;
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
