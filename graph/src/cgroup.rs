//! Telling a node killed by the kernel's OOM killer from one preempted, and a node's `memory:`
//! limit. Where the launcher may make memory cgroups (cgroup v1, or v2 with the memory
//! controller delegated), each node runs in one of its own, `<launcher's cgroup>/stablehand-<pid>-<node>`,
//! limited to the node's `memory:` (swap included) when it has one; its `oom_kill` count
//! (`memory.oom_control` in v1, `memory.events` in v2) rising while the node died of SIGKILL
//! says the OOM killer ended it. Elsewhere the launcher's own cgroup's count, or failing that the
//! machine's (`/proc/vmstat`), is the evidence, and the message says which.

use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Version {
    V1,
    V2,
}

/// The launcher's own memory cgroup directory and its version, from `/proc/self/cgroup`.
fn own_memory_cgroup() -> Option<(PathBuf, Version)> {
    let text = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    for line in text.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        if controllers.split(',').any(|c| c == "memory") {
            let dir = Path::new("/sys/fs/cgroup/memory").join(path.trim_start_matches('/'));
            if dir.join("memory.oom_control").exists() {
                return Some((dir, Version::V1));
            }
        }
    }
    let path = text.lines().find_map(|l| l.strip_prefix("0::"))?;
    let dir = Path::new("/sys/fs/cgroup").join(path.trim_start_matches('/'));
    dir.join("memory.events")
        .exists()
        .then_some((dir, Version::V2))
}

/// The `oom_kill` count of the cgroup `dir`.
fn oom_kills(dir: &Path, version: Version) -> Option<u64> {
    let file = match version {
        Version::V1 => "memory.oom_control",
        Version::V2 => "memory.events",
    };
    counter(&std::fs::read_to_string(dir.join(file)).ok()?, "oom_kill")
}

/// The value of the `key value` line `key` of `text`.
fn counter(text: &str, key: &str) -> Option<u64> {
    text.lines().find_map(|l| {
        let (k, v) = l.split_once(' ')?;
        (k == key).then(|| v.trim().parse().ok())?
    })
}

/// Where a node's OOM kills are counted.
#[derive(Debug)]
enum Counter {
    /// The node's own cgroup.
    Own(PathBuf, Version),
    /// The launcher's cgroup: any process of the run.
    Launcher(PathBuf, Version),
    /// The machine's.
    Machine,
}

/// One node's memory cgroup (or the fallback counter) and its OOM-kill count at its start.
#[derive(Debug)]
pub struct MemoryWatch {
    node: String,
    counter: Counter,
    at_start: u64,
    pub limit: Option<u64>,
    /// Why the node has no cgroup of its own, when it has none (said once, at its start).
    pub fallback: Option<String>,
}

impl MemoryWatch {
    /// Node `node`'s cgroup under the launcher's (named with the launcher's pid), made and
    /// limited to `limit` if the launcher may; otherwise the fallback counter.
    pub fn new(node: &str, limit: Option<u64>) -> Self {
        let mut why = "no memory cgroup of the launcher's".to_string();
        if let Some((parent, version)) = own_memory_cgroup() {
            let dir = parent.join(format!("stablehand-{}-{node}", std::process::id()));
            match make(&dir, version, limit) {
                Ok(()) => {
                    return Self {
                        node: node.to_string(),
                        at_start: oom_kills(&dir, version).unwrap_or(0),
                        counter: Counter::Own(dir, version),
                        limit,
                        fallback: None,
                    };
                }
                Err(e) => {
                    why = format!("cannot make {}: {e}", dir.display());
                    let _ = std::fs::remove_dir(&dir);
                    let at_start = oom_kills(&parent, version).unwrap_or(0);
                    return Self {
                        node: node.to_string(),
                        counter: Counter::Launcher(parent, version),
                        at_start,
                        limit,
                        fallback: Some(why),
                    };
                }
            }
        }
        Self {
            node: node.to_string(),
            at_start: machine_oom_kills().unwrap_or(0),
            counter: Counter::Machine,
            limit,
            fallback: Some(why),
        }
    }

    /// Put the process `pid` (a node just started) into the node's cgroup. Where the kernel
    /// refuses the move, the launcher's cgroup counts instead (said once, with the limit lost).
    pub fn enter(&mut self, pid: u32) {
        if let Counter::Own(dir, version) = &self.counter
            && let Err(e) = std::fs::write(dir.join("cgroup.procs"), pid.to_string())
        {
            let why = format!("cannot move node into {}: {e}", dir.display());
            if let Some(limit) = self.limit {
                eprintln!(
                    "[launcher] node '{}': its memory limit ({} MiB) is not applied: {why}",
                    self.node,
                    limit >> 20
                );
            }
            let _ = std::fs::remove_dir(dir);
            let parent = dir.parent().map(Path::to_path_buf).unwrap_or_default();
            self.counter = Counter::Launcher(parent, *version);
            self.fallback = Some(why);
        }
        self.at_start = self.count();
    }

    fn count(&self) -> u64 {
        match &self.counter {
            Counter::Own(d, v) | Counter::Launcher(d, v) => oom_kills(d, *v),
            Counter::Machine => machine_oom_kills(),
        }
        .unwrap_or(0)
    }

    /// For a node that died of SIGKILL: what says the OOM killer ended it, if anything does.
    pub fn oom_evidence(&self) -> Option<String> {
        if self.count() <= self.at_start {
            return None;
        }
        let limit = self
            .limit
            .map(|l| format!(", its limit {} MiB", l >> 20))
            .unwrap_or_default();
        Some(match &self.counter {
            Counter::Own(d, _) => format!(
                "its memory cgroup {} counted an OOM kill{limit}",
                d.display()
            ),
            Counter::Launcher(d, _) => {
                format!(
                    "the run's memory cgroup {} counted an OOM kill{limit}",
                    d.display()
                )
            }
            Counter::Machine => format!("the machine's oom_kill count rose (/proc/vmstat){limit}"),
        })
    }
}

/// The node's cgroup goes with the run (the kernel refuses while a process is still in it).
impl Drop for MemoryWatch {
    fn drop(&mut self) {
        if let Counter::Own(dir, _) = &self.counter {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

fn machine_oom_kills() -> Option<u64> {
    counter(&std::fs::read_to_string("/proc/vmstat").ok()?, "oom_kill")
}

/// Make the cgroup `dir`, limited to `limit` bytes of memory and swap together.
fn make(dir: &Path, version: Version, limit: Option<u64>) -> std::io::Result<()> {
    match std::fs::create_dir(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::AlreadyExists => return Err(e),
        _ => {}
    }
    // In cgroup v2 a child has memory files only where the parent delegates the controller.
    if oom_kills(dir, version).is_none() {
        return Err(std::io::Error::other(
            "it has no memory controller (not delegated here)",
        ));
    }
    let Some(limit) = limit else { return Ok(()) };
    let set = |file: &str, value: &str| std::fs::write(dir.join(file), value);
    match version {
        Version::V1 => {
            set("memory.limit_in_bytes", &limit.to_string())?;
            // Swap accounting, where the kernel has it: the limit holds swap included.
            if dir.join("memory.memsw.limit_in_bytes").exists() {
                set("memory.memsw.limit_in_bytes", &limit.to_string())?;
            }
        }
        Version::V2 => {
            set("memory.max", &limit.to_string())?;
            if dir.join("memory.swap.max").exists() {
                set("memory.swap.max", "0")?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_are_read_from_key_value_lines() {
        let v1 = "oom_kill_disable 0\nunder_oom 0\noom_kill 3\n";
        assert_eq!(counter(v1, "oom_kill"), Some(3));
        let v2 = "low 0\nhigh 0\nmax 12\noom 2\noom_kill 1\noom_group_kill 0\n";
        assert_eq!(counter(v2, "oom_kill"), Some(1));
        assert_eq!(counter(v2, "oom_kills"), None);
    }
}
