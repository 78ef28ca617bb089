//! Graph files as the binary reads them: substitution (`--set KEY=VALUE`), the runtime's
//! validation (`stablehand_graph::load`), then every built-in node's arguments parsed by that
//! node's own parser, and the shared-memory budget from the size of /dev/shm.

use anyhow::{Context, Result};
use stablehand_graph::spec::Program;
use stablehand_graph::{Graph, load};
use std::collections::HashMap;

/// Size of the file system under /dev/shm (total bytes, as `df` shows it), by `statvfs`: also
/// right for a tmpfs mounted without `size=` (its default, half the memory) and where /dev/shm is
/// a directory of the root file system.
pub fn dev_shm_bytes() -> Option<u64> {
    let path = c"/dev/shm";
    let mut st = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `path` is NUL-terminated and `st` is writable; statvfs fills it when it returns 0.
    if unsafe { libc::statvfs(path.as_ptr(), st.as_mut_ptr()) } != 0 {
        return None;
    }
    // SAFETY: initialised by the successful call above.
    let st = unsafe { st.assume_init() };
    Some(st.f_blocks.saturating_mul(st.f_frsize))
}

/// Read, substitute (`--set KEY=VALUE`) and validate a graph file; shared by `graph` and `run`.
pub fn read_graph(path: &std::path::Path, set: &[String], shm_limit: Option<u64>) -> Result<Graph> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    // The file's own directory, for the files it names beside it (unless `--set` gives one).
    let dir = std::fs::canonicalize(path)
        .ok()
        .and_then(|p| p.parent().map(|d| d.display().to_string()));
    let dir_var = stablehand_graph::vars::GRAPH_DIR;
    let mut set = set.to_vec();
    if let Some(d) = dir.filter(|_| !set.iter().any(|kv| kv.starts_with(&format!("{dir_var}=")))) {
        set.push(format!("{dir_var}={d}"));
    }
    parse_graph(&text, &path.display().to_string(), &set, shm_limit)
}

/// Substitute and validate graph-file text (`name` is what errors call the file).
pub fn parse_graph(
    text: &str,
    name: &str,
    set: &[String],
    shm_limit: Option<u64>,
) -> Result<Graph> {
    let vars: HashMap<String, String> = set
        .iter()
        .map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .with_context(|| format!("--set {kv}: expected KEY=VALUE"))
        })
        .collect::<Result<_>>()?;
    let graph = load(text, name, &vars, shm_limit)?;
    for node in &graph.nodes {
        if let Program::BuiltIn(kind) = &node.program {
            crate::node::validate(kind.name(), &node.args).map_err(|e| {
                let why = e.to_string();
                let first = why
                    .lines()
                    .next()
                    .unwrap_or_default()
                    .trim_start_matches("error: ");
                anyhow::anyhow!("{name}: node '{}' (kind {kind}): {first}", node.id)
            })?;
        }
    }
    Ok(graph)
}

/// [`crate::node::preflight`] for every built-in node this launcher starts (those of `host`, or
/// all of them): each error names the graph file and the node.
pub fn preflight(graph: &Graph, name: &str, host: Option<&str>) -> Result<()> {
    for node in &graph.nodes {
        if host.is_some_and(|h| h != node.host) {
            continue;
        }
        if let Program::BuiltIn(kind) = &node.program {
            crate::node::preflight(kind.name(), &node.args)
                .map_err(|e| anyhow::anyhow!("{name}: node '{}' (kind {kind}): {e}", node.id))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_shm_size_is_what_df_reports() {
        let Ok(out) = std::process::Command::new("df")
            .args(["-B1", "--output=size", "/dev/shm"])
            .output()
        else {
            return eprintln!("skipped: no df");
        };
        let df: Option<u64> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .nth(1)
            .and_then(|l| l.trim().parse().ok());
        assert_eq!(super::dev_shm_bytes(), df.filter(|_| out.status.success()));
    }
}
