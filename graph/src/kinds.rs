//! The built-in node kinds and the one fact the launcher, the progress line and the run summary
//! need of each: its role. The binary's node table (`stablehand node KIND`) runs them; a test
//! there checks that both list the same kinds.

/// What a built-in kind is to the runtime.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Brings clips into the graph.
    Source,
    /// Pipeline work between the source and the models (the world frame, fits).
    Transform,
    /// The networks, their training and the solve: its CPU time is model compute.
    Model,
    /// Another method beside the model (the baselines): shown apart in the run summary.
    Method,
    /// A sink that records each finished clip in a ledger in the run's state (the sinks whose
    /// ledgers say which clips are complete).
    LedgerSink,
    /// A sink that keeps no ledger and records what it is sent.
    Recorder,
}

/// Every built-in kind with its role.
pub const BUILT_IN: &[(&str, Role)] = &[
    ("ingest", Role::Source),
    ("fit", Role::Transform),
    ("world", Role::Transform),
    ("quality", Role::Model),
    ("sampler", Role::Model),
    ("baseline", Role::Method),
    ("metrics", Role::LedgerSink),
    ("parquet", Role::LedgerSink),
    (RECORDER, Role::Recorder),
    ("train", Role::Model),
    ("calibrate", Role::Model),
];

/// The recorder's kind, which a graph file's `record:` section adds.
pub const RECORDER: &str = "record";

/// The role of built-in `kind`; `None` for a kind that is not built in.
pub fn role(kind: &str) -> Option<Role> {
    Kind::parse(kind).map(Kind::role)
}

/// A built-in node kind: one of [`BUILT_IN`], so that its role is known wherever it is used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Kind(usize);

impl Kind {
    /// The built-in kind named `name`.
    pub fn parse(name: &str) -> Option<Kind> {
        BUILT_IN.iter().position(|(k, _)| *k == name).map(Kind)
    }

    /// The kind's name, as `stablehand node NAME` takes it.
    pub fn name(self) -> &'static str {
        BUILT_IN[self.0].0
    }

    pub fn role(self) -> Role {
        BUILT_IN[self.0].1
    }

    /// Every built-in kind's name, for messages.
    pub fn names() -> String {
        BUILT_IN
            .iter()
            .map(|(k, _)| *k)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_one_role() {
        for (i, (k, _)) in BUILT_IN.iter().enumerate() {
            assert!(BUILT_IN[..i].iter().all(|(o, _)| o != k), "{k} twice");
        }
        assert_eq!(role(RECORDER), Some(Role::Recorder));
        assert_eq!(role("parquet"), Some(Role::LedgerSink));
        assert_eq!(role("exec"), None);
        for (k, r) in BUILT_IN {
            let kind = Kind::parse(k).unwrap();
            assert_eq!((kind.name(), kind.role()), (*k, *r));
        }
    }
}
