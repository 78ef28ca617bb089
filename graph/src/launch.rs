//! The launcher/supervisor behind `stablehand run`: every node is its own process in its own
//! process group, its output is prefixed with its id, failures are restarted per the node's
//! policy, and Ctrl-C (SIGINT/SIGTERM) or a failed node stops the whole graph with no orphans —
//! each child also dies with the launcher (`PR_SET_PDEATHSIG`), even when the launcher is
//! killed with SIGKILL. (The death signal reaches the node's own process; a node that forks
//! helpers of its own must make them follow it, e.g. with `exec` or its own death signal.)

use crate::shm::remove_stale_resources;
use crate::spec::{Graph, Node, Program, Restart};
use crate::wiring::{WIRING_ENV, Wiring};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Restarts allowed per node under `on-failure`/`always` before the graph gives up.
pub const MAX_RESTARTS: usize = 3;
/// A node's exit code for "finished, but reported and skipped some inputs": the graph runs on
/// to the end, then the run fails naming the node.
pub const EXIT_PARTIAL: u8 = 3;
/// How long children get to exit after SIGTERM before SIGKILL.
pub const GRACE: Duration = Duration::from_secs(2);

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("node '{node}': cannot start {program}: {source}")]
    Spawn {
        node: String,
        program: String,
        source: std::io::Error,
    },
    #[error("node '{node}' failed: {status} (after {restarts} restart(s))")]
    NodeFailed {
        node: String,
        status: String,
        restarts: usize,
    },
    #[error("interrupted: stopped {0} running node(s)")]
    Interrupted(usize),
    #[error("the graph finished, but node(s) {} skipped some clips (see their logs above)", .0.join(", "))]
    Partial(Vec<String>),
}

/// What happened to each node, in graph order.
#[derive(Debug, Default)]
pub struct RunReport {
    pub restarts: Vec<(String, usize)>,
    /// What each node's processes used over all its starts, from the kernel's accounting at
    /// exit (`wait4`), in graph order.
    pub usage: Vec<NodeUsage>,
}

/// One node's resource use, with its kind (`None` for an `exec` node).
#[derive(Clone, Debug)]
pub struct NodeUsage {
    pub node: String,
    pub kind: Option<String>,
    /// User + system CPU time, summed over restarts.
    pub cpu: Duration,
    /// Peak resident set size in bytes, the largest of its starts.
    pub peak_rss: u64,
}

/// Reap `pid` if it has exited (without blocking), with the CPU time and peak RSS (bytes) of it
/// and the children it waited for. The `Child` handle is then stale and must not be waited on
/// again.
fn try_reap(pid: u32) -> Option<(ExitStatus, Duration, u64)> {
    use std::os::unix::process::ExitStatusExt;
    let mut status = 0;
    // SAFETY: rusage is plain old data, zero-initialised; wait4 writes it and `status`.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid as i32, &mut status, libc::WNOHANG, &mut usage) };
    if r != pid as i32 {
        return None;
    }
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    Some((
        ExitStatus::from_raw(status),
        tv(usage.ru_utime) + tv(usage.ru_stime),
        // Linux reports ru_maxrss in KiB.
        usage.ru_maxrss.max(0) as u64 * 1024,
    ))
}

/// A started node process and the threads forwarding its output (joined when it is reaped, so
/// no line is lost at exit).
struct Proc {
    child: Child,
    forwarders: Vec<JoinHandle<()>>,
}

impl Proc {
    /// After the node's process has exited: end whatever it left behind in its process group
    /// (helpers holding its output pipes open), then drain the forwarders.
    fn reap(self) {
        // SAFETY: plain syscall; the group id is the exited node's pid.
        unsafe { libc::kill(-(self.child.id() as i32), libc::SIGKILL) };
        self.forwarders.into_iter().for_each(|t| {
            let _ = t.join();
        });
    }
}

struct Running<'a> {
    node: &'a Node,
    child: Option<Proc>,
    restarts: usize,
    done: bool,
    partial: bool,
    cpu: Duration,
    peak_rss: u64,
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "unknown status".into(),
    }
}

/// Forward a child's stream line by line with the node id in front.
fn prefix(
    id: String,
    stream: impl std::io::Read + Send + 'static,
    to_stderr: bool,
) -> JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            if to_stderr {
                let _ = writeln!(std::io::stderr().lock(), "[{id}] {line}");
            } else {
                let _ = writeln!(std::io::stdout().lock(), "[{id}] {line}");
            }
        }
    })
}

fn spawn(
    graph: &Graph,
    node: &Node,
    self_exe: &std::path::Path,
    run_id: &str,
) -> Result<Proc, LaunchError> {
    let (program, mut args) = match &node.program {
        Program::BuiltIn(kind) => (
            self_exe.display().to_string(),
            vec!["node".to_string(), kind.clone()],
        ),
        Program::Exec(path) => (path.clone(), vec![]),
    };
    args.extend(node.args.iter().cloned());
    let mut cmd = Command::new(&program);
    cmd.args(&args)
        .envs(&node.env)
        .env("STABLEHAND_GRAPH", &graph.name)
        .env("STABLEHAND_NODE_ID", &node.id)
        .env("STABLEHAND_RUN_ID", run_id)
        .env(
            WIRING_ENV,
            Wiring::for_node(graph, &node.id, run_id)
                .map(|w| w.to_json())
                .unwrap_or_default(),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().map_err(|source| LaunchError::Spawn {
        node: node.id.clone(),
        program: program.clone(),
        source,
    })?;
    let mut forwarders = Vec::new();
    if let Some(out) = child.stdout.take() {
        forwarders.push(prefix(node.id.clone(), out, false));
    }
    if let Some(err) = child.stderr.take() {
        forwarders.push(prefix(node.id.clone(), err, true));
    }
    Ok(Proc { child, forwarders })
}

/// SIGTERM every running node's process group, wait up to [`GRACE`], then SIGKILL, and reap.
fn stop_all(running: &mut [Running]) -> usize {
    let mut n = 0;
    for r in running.iter() {
        if let Some(p) = &r.child {
            n += 1;
            // SAFETY: plain syscall on a pid we own; negative pid = the child's process group.
            unsafe { libc::kill(-(p.child.id() as i32), libc::SIGTERM) };
        }
    }
    let deadline = Instant::now() + GRACE;
    for r in running.iter_mut() {
        if let Some(mut p) = r.child.take() {
            while Instant::now() < deadline && matches!(p.child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            if matches!(p.child.try_wait(), Ok(None)) {
                // SAFETY: as above.
                unsafe { libc::kill(-(p.child.id() as i32), libc::SIGKILL) };
            }
            let _ = p.child.wait();
            p.reap();
        }
    }
    n
}

/// Run the nodes of `graph` on `host` (every node when `None`) until all have exited
/// successfully. Shared memory left by dead nodes of an earlier run is removed first, and after
/// every node exit (a restarted consumer must not find its dead predecessor's full queue).
pub fn run(graph: &Graph, run_id: &str, host: Option<&str>) -> Result<RunReport, LaunchError> {
    STOP.store(false, Ordering::SeqCst);
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    let self_exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("stablehand"));
    let stale = remove_stale_resources();
    if stale > 0 {
        eprintln!("[launcher] removed shared memory of {stale} dead node(s) of an earlier run");
    }
    let mut running: Vec<Running> = Vec::new();
    for node in graph
        .nodes
        .iter()
        .filter(|n| host.is_none_or(|h| n.host == h))
    {
        match spawn(graph, node, &self_exe, run_id) {
            Ok(child) => running.push(Running {
                node,
                child: Some(child),
                restarts: 0,
                done: false,
                partial: false,
                cpu: Duration::ZERO,
                peak_rss: 0,
            }),
            Err(e) => {
                stop_all(&mut running);
                return Err(e);
            }
        }
    }
    loop {
        if STOP.load(Ordering::SeqCst) {
            return Err(LaunchError::Interrupted(stop_all(&mut running)));
        }
        let mut failure = None;
        for r in running.iter_mut().filter(|r| !r.done) {
            let Some(p) = r.child.as_mut() else {
                continue;
            };
            let Some((status, cpu, rss)) = try_reap(p.child.id()) else {
                continue;
            };
            r.cpu += cpu;
            r.peak_rss = r.peak_rss.max(rss);
            if let Some(p) = r.child.take() {
                p.reap();
            }
            remove_stale_resources();
            if status.success() || status.code() == Some(i32::from(EXIT_PARTIAL)) {
                r.done = true;
                r.partial = !status.success();
                continue;
            }
            let may_restart = matches!(r.node.restart, Restart::OnFailure | Restart::Always)
                && r.restarts < MAX_RESTARTS;
            if may_restart {
                r.restarts += 1;
                eprintln!(
                    "[launcher] node '{}' {}; restarting ({}/{MAX_RESTARTS})",
                    r.node.id,
                    describe(status),
                    r.restarts
                );
                match spawn(graph, r.node, &self_exe, run_id) {
                    Ok(c) => r.child = Some(c),
                    Err(e) => failure = Some(e),
                }
            } else {
                failure = Some(LaunchError::NodeFailed {
                    node: r.node.id.clone(),
                    status: describe(status),
                    restarts: r.restarts,
                });
            }
            if failure.is_some() {
                break;
            }
        }
        if let Some(e) = failure {
            stop_all(&mut running);
            return Err(e);
        }
        if running.iter().all(|r| r.done) {
            let partial: Vec<String> = running
                .iter()
                .filter(|r| r.partial)
                .map(|r| r.node.id.clone())
                .collect();
            if !partial.is_empty() {
                return Err(LaunchError::Partial(partial));
            }
            return Ok(RunReport {
                restarts: running
                    .iter()
                    .map(|r| (r.node.id.clone(), r.restarts))
                    .collect(),
                usage: running
                    .iter()
                    .map(|r| NodeUsage {
                        node: r.node.id.clone(),
                        kind: match &r.node.program {
                            Program::BuiltIn(k) => Some(k.clone()),
                            Program::Exec(_) => None,
                        },
                        cpu: r.cpu,
                        peak_rss: r.peak_rss,
                    })
                    .collect(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
