//! Sharded batch runs: `stablehand run GRAPH --shard K/N` — or the array index a cluster
//! scheduler gives the job — makes every source node take only the clips whose stable hash falls
//! in shard K of N, so N runs of one graph on N machines cover a corpus exactly once, and a
//! rerun of one shard redoes only its own clips. The launcher hands the shard to every node as
//! `STABLEHAND_SHARD=K/N`; nodes that write per-run files (metrics, recordings) name them after
//! the shard, so all shards can share one output directory.

use std::fmt;
use std::path::{Path, PathBuf};

/// The environment variable the launcher sets for every node of a sharded run.
pub const SHARD_ENV: &str = "STABLEHAND_SHARD";

/// Shard `index` of `count` (0 ≤ index < count).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl Shard {
    /// The whole corpus.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// `K/N`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad = || format!("shard '{s}': expected K/N with 0 ≤ K < N, e.g. 3/16");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    /// The shard the launcher gave this node ([`SHARD_ENV`]), or [`Shard::ALL`].
    pub fn from_env() -> Result<Self, String> {
        match std::env::var(SHARD_ENV) {
            Ok(s) => Self::parse(&s).map_err(|e| format!("{SHARD_ENV}: {e}")),
            Err(_) => Ok(Self::ALL),
        }
    }

    /// The shard a cluster scheduler assigned, from its environment (`var` looks a name up):
    /// a Slurm job array (`SLURM_ARRAY_TASK_ID` − `SLURM_ARRAY_TASK_MIN` of
    /// `SLURM_ARRAY_TASK_COUNT`), or a Kubernetes Indexed Job (`JOB_COMPLETION_INDEX` of
    /// `count`: Kubernetes does not export the completion count, so the job passes it).
    /// `None` outside both.
    pub fn from_scheduler(
        var: impl Fn(&str) -> Option<String>,
        count: Option<u64>,
    ) -> Result<Option<Self>, String> {
        let num = |name: &str| -> Result<Option<u64>, String> {
            var(name)
                .map(|v| {
                    v.trim()
                        .parse()
                        .map_err(|_| format!("{name}='{v}' is not a number"))
                })
                .transpose()
        };
        if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let n = num("SLURM_ARRAY_TASK_COUNT")?
                .ok_or("SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not")?;
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id
                .checked_sub(min)
                .ok_or("SLURM_ARRAY_TASK_ID < SLURM_ARRAY_TASK_MIN")?;
            return Self::parse(&format!("{index}/{n}")).map(Some);
        }
        if let Some(index) = num("JOB_COMPLETION_INDEX")? {
            let n = count.ok_or(
                "JOB_COMPLETION_INDEX is set: give the job's completions with --shard-count N",
            )?;
            return Self::parse(&format!("{index}/{n}")).map(Some);
        }
        Ok(None)
    }

    pub fn is_all(&self) -> bool {
        self.count <= 1
    }

    /// Whether this shard takes the clip with this key (its id, or its file's stem): FNV-1a
    /// (64-bit) of the key's UTF-8 bytes, modulo the shard count — the same on every machine
    /// and in every release.
    pub fn keeps(&self, key: &str) -> bool {
        self.is_all() || fnv1a(key.as_bytes()) % self.count == self.index
    }

    /// `K-of-N`, for the names of per-shard files.
    pub fn label(&self) -> String {
        format!("{}-of-{}", self.index, self.count)
    }

    /// Where a per-run output directory goes: `dir` itself for a whole run, `dir/shards/K-of-N`
    /// for a shard (so the shards of one corpus can share `dir`).
    pub fn dir(&self, dir: &Path) -> PathBuf {
        if self.is_all() {
            dir.to_path_buf()
        } else {
            dir.join("shards").join(self.label())
        }
    }

    /// Where a per-run output file goes: `run.mcap` stays, or becomes `run.shard-K-of-N.mcap`.
    pub fn file(&self, path: &Path) -> PathBuf {
        if self.is_all() {
            return path.to_path_buf();
        }
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        let name = match path.extension() {
            Some(ext) => format!("{stem}.shard-{}.{}", self.label(), ext.to_string_lossy()),
            None => format!("{stem}.shard-{}", self.label()),
        };
        path.with_file_name(name)
    }
}

/// FNV-1a, 64-bit: a stable hash of a clip id (shards, per-clip seeds).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn fnv1a_is_the_published_function() {
        // Reference values of FNV-1a 64 (the FNV authors' test vectors).
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn shards_partition_the_keys() {
        let keys: Vec<String> = (0..1000).map(|i| format!("clip-{i:05}")).collect();
        let n = 7;
        let mut taken = vec![0; keys.len()];
        for k in 0..n {
            let s = Shard::parse(&format!("{k}/{n}")).unwrap();
            let mine = keys.iter().filter(|key| s.keeps(key)).count();
            assert!((100..186).contains(&mine), "shard {k} took {mine} of 1000");
            for (i, key) in keys.iter().enumerate() {
                taken[i] += usize::from(s.keeps(key));
            }
        }
        assert!(
            taken.iter().all(|&t| t == 1),
            "every key in exactly one shard"
        );
        assert!(keys.iter().all(|k| Shard::ALL.keeps(k)));
    }

    #[test]
    fn bad_shards_and_scheduler_environments_are_named() {
        for bad in ["3", "3/3", "-1/2", "a/b", "1/0"] {
            assert!(Shard::parse(bad).unwrap_err().contains(bad), "{bad}");
        }
        let env = |pairs: &[(&str, &str)]| {
            let m: HashMap<String, String> = pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            move |k: &str| m.get(k).cloned()
        };
        let slurm = env(&[
            ("SLURM_ARRAY_TASK_ID", "5"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "8"),
        ]);
        assert_eq!(
            Shard::from_scheduler(slurm, None).unwrap(),
            Some(Shard { index: 4, count: 8 })
        );
        let k8s = env(&[("JOB_COMPLETION_INDEX", "2")]);
        assert!(
            Shard::from_scheduler(&k8s, None)
                .unwrap_err()
                .contains("--shard-count")
        );
        assert_eq!(
            Shard::from_scheduler(&k8s, Some(3)).unwrap(),
            Some(Shard { index: 2, count: 3 })
        );
        assert_eq!(Shard::from_scheduler(env(&[]), None).unwrap(), None);
    }

    #[test]
    fn per_shard_outputs_have_their_own_names() {
        let s = Shard::parse("2/5").unwrap();
        assert_eq!(s.dir(Path::new("out/x")), Path::new("out/x/shards/2-of-5"));
        assert_eq!(
            s.file(Path::new("out/run.mcap")),
            Path::new("out/run.shard-2-of-5.mcap")
        );
        assert_eq!(
            Shard::ALL.file(Path::new("out/run.mcap")),
            Path::new("out/run.mcap")
        );
        assert_eq!(Shard::ALL.dir(Path::new("out")), Path::new("out"));
    }
}
