//! The launcher/supervisor behind `stablehand run`: every node is its own process in its own
//! process group, its output is prefixed with its id, a failure starts the graph again per the
//! node's policy with the finished clips left out (`ledger`: exactly-once output), and Ctrl-C (SIGINT/SIGTERM) or a failed node stops the whole graph with no orphans —
//! each child also dies with the launcher (`PR_SET_PDEATHSIG`), even when the launcher is
//! killed with SIGKILL. (The death signal reaches the node's own process; a node that forks
//! helpers of its own must make them follow it, e.g. with `exec` or its own death signal.)

use crate::coordinate::{Coordinator, Phase, Standing};
use crate::kinds::Role;
use crate::ledger::{HEARTBEAT_EVERY, RunMeta, RunState, STATE_ENV};
use crate::progress::Progress;
use crate::shm::remove_stale_resources;
use crate::spec::{Graph, Node, Program, Restart};
use crate::wiring::{WIRING_ENV, Wiring};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Failures in a row allowed per node (no clip finished in between), and failures blamed on one
/// clip before it is skipped as poison, under `on-failure`/`always`.
pub const MAX_RESTARTS: usize = 3;
/// A node's exit code for "finished, but reported and skipped some inputs": the graph runs on
/// to the end, then the run fails naming the node.
pub const EXIT_PARTIAL: u8 = 3;
/// How long a node may go without a heartbeat (`ledger::start_heartbeat`) before the launcher
/// takes it for stopped or hung and kills it, so that its restart policy applies; the
/// environment variable `STABLEHAND_LIVENESS_S` sets it (seconds, 0: never).
pub const LIVENESS: Duration = Duration::from_secs(60);

fn liveness() -> Option<Duration> {
    seconds_from_env("STABLEHAND_LIVENESS_S", LIVENESS)
}

/// A time limit the environment variable `var` may set (seconds; 0 or less: none), `default`
/// where it is unset or not a number.
pub(crate) fn seconds_from_env(var: &str, default: Duration) -> Option<Duration> {
    match std::env::var(var).ok().and_then(|v| v.parse::<f64>().ok()) {
        Some(v) if v <= 0.0 => None,
        Some(v) => Some(Duration::from_secs_f64(v)),
        None => Some(default),
    }
}

/// How long children get to exit after SIGTERM before SIGKILL.
pub const GRACE: Duration = Duration::from_secs(2);

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Stop the run in progress as SIGINT or SIGTERM would, its state kept: for a caller that
/// finds the run must not go on here (another launcher has taken it over).
pub fn stop() {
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
    #[error("the graph finished without poison clip(s) it kept failing on: {}", .0.join(", "))]
    Poison(Vec<String>),
    #[error("run state {}: {}", .0.display(), .1)]
    State(PathBuf, std::io::Error),
    #[error("host '{0}' ended the run (see its launcher's log); this host's nodes are stopped")]
    PeerFailed(String),
    #[error("cannot reach the other hosts' launchers: {0}")]
    Coordinate(String),
    #[error(
        "host '{host}' has said nothing for {secs:.0} s (its launcher stopped, or the link to it \
         is down): this host's nodes are stopped and its state is kept; run the same command \
         again on every host to resume (STABLEHAND_PEER_SILENCE_S sets how long to wait)"
    )]
    PeerSilent { host: String, secs: f64 },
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
    /// Failures in a row with no clip finished in between.
    stalled: usize,
    done: bool,
    partial: bool,
    cpu: Duration,
    peak_rss: u64,
    /// The node's memory cgroup (or the counter standing in for it): OOM kills told apart.
    memory: crate::cgroup::MemoryWatch,
}

impl<'a> Running<'a> {
    fn new(node: &'a Node) -> Self {
        Running {
            node,
            child: None,
            restarts: 0,
            stalled: 0,
            done: false,
            partial: false,
            cpu: Duration::ZERO,
            peak_rss: 0,
            memory: crate::cgroup::MemoryWatch::new(&node.id, node.memory),
        }
    }
}

fn describe(status: ExitStatus) -> String {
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
    transport: &str,
    state: &std::path::Path,
) -> Result<Proc, LaunchError> {
    let (program, mut args) = match &node.program {
        Program::BuiltIn(kind) => (
            self_exe.display().to_string(),
            vec!["node".to_string(), kind.name().to_string()],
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
        .env(STATE_ENV, state)
        .env(
            WIRING_ENV,
            Wiring::for_node(graph, &node.id, transport)
                .map(|mut w| {
                    w.run_id = run_id.to_string();
                    w.to_json()
                })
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

/// How to run a graph.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Passed to every node (`STABLEHAND_RUN_ID`); a resumed run keeps the one it started with.
    pub run_id: String,
    /// Start only this host's nodes (every node when `None`).
    pub host: Option<String>,
    /// The run's state directory (`ledger`): give the same one to resume a run whose launcher
    /// died. `None`: a temporary one, removed at the end.
    pub state: Option<PathBuf>,
}

/// The sinks whose ledgers say which clips are complete; `None` when some sink keeps no ledger
/// (a `train` node, an `exec` sink), so that no clip may be left out of a new start. The
/// recorder is not counted: a new start records only what it sends.
fn ledger_sinks(graph: &Graph, nodes: &[&Node]) -> Option<Vec<String>> {
    let mut sinks = Vec::new();
    for n in nodes
        .iter()
        .filter(|n| n.outputs.is_empty() && !n.inputs.is_empty())
    {
        match n.program.role() {
            Some(Role::LedgerSink) => sinks.push(n.id.clone()),
            Some(Role::Recorder) => {}
            _ => return None,
        }
    }
    // Sinks on other hosts keep their ledgers there: nothing is known complete here.
    let all_here = graph.nodes.iter().filter(|n| n.outputs.is_empty()).count()
        <= nodes.iter().filter(|n| n.outputs.is_empty()).count();
    all_here.then_some(sinks)
}

/// Run `graph` with a temporary state (see [`run_with`]).
pub fn run(graph: &Graph, run_id: &str, host: Option<&str>) -> Result<RunReport, LaunchError> {
    run_with(
        graph,
        &RunOptions {
            run_id: run_id.to_string(),
            host: host.map(str::to_string),
            state: None,
        },
    )
}

/// One start of the graph: how it ended.
enum Outcome {
    Finished,
    Interrupted(usize),
    /// A node failed (index into the running nodes, its status).
    Failed(usize, ExitStatus),
    /// Another host started this fleet generation (`coordinate`): this host's nodes were stopped
    /// to start again in it.
    Peer(u32),
    Error(LaunchError),
}

/// Run the nodes of `graph` on `opts.host` until all have exited successfully. When a node
/// fails and its policy allows, every node is stopped and the graph starts again (a new
/// generation), leaving out the clips every ledger sink has finished — so each clip comes out
/// once — and, after [`MAX_RESTARTS`] failures blamed on one clip, that clip (poison: reported at
/// the end). A node may fail [`MAX_RESTARTS`] times in a row without any clip finishing in
/// between before the run gives up. Shared memory left by dead nodes is removed first and
/// after every node exit. In a coordinated multi-host graph (`coordinate`) every host's launcher
/// starts again when any one does, in a new fleet generation, and ends when all have finished.
pub fn run_with(graph: &Graph, opts: &RunOptions) -> Result<RunReport, LaunchError> {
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
    let temporary = opts.state.is_none();
    let dir = opts.state.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!(
            "stablehand-state-{}-{}",
            opts.run_id,
            std::process::id()
        ))
    });
    let state = RunState::open(&dir).map_err(|e| LaunchError::State(dir.clone(), e))?;
    let result = supervise(graph, opts, &state, &self_exe);
    // A finished run's state has served its purpose (the same command again is a new run); a
    // failed or interrupted one keeps it for a resume, unless it was temporary or nothing was
    // done that a resume would keep.
    if finished(&result) || temporary || !state.holds_progress() {
        let _ = state.remove();
    }
    result
}

/// Whether a run that ended so has finished (its state has served its purpose: the same command
/// again is a new run). A failure, a stop, a node that could not start or hosts that could not
/// reach each other leave a run a resume goes on with.
pub fn finished(result: &Result<RunReport, LaunchError>) -> bool {
    matches!(
        result,
        Ok(_) | Err(LaunchError::Partial(_) | LaunchError::Poison(_))
    )
}

fn supervise(
    graph: &Graph,
    opts: &RunOptions,
    state: &RunState,
    self_exe: &std::path::Path,
) -> Result<RunReport, LaunchError> {
    let dir = state.dir.clone();
    let state_err = |e: std::io::Error| LaunchError::State(dir.clone(), e);
    let mut meta = match state.load() {
        Some(m) => {
            eprintln!(
                "[launcher] resuming run '{}' from {} (start {})",
                m.run_id,
                dir.display(),
                m.generation + 1
            );
            m
        }
        None => RunMeta {
            run_id: opts.run_id.clone(),
            ..RunMeta::default()
        },
    };
    let mine: Vec<&Node> = graph
        .nodes
        .iter()
        .filter(|n| opts.host.as_deref().is_none_or(|h| n.host == h))
        .collect();
    let ids: Vec<&str> = mine.iter().map(|n| n.id.as_str()).collect();
    let mut progress = Progress::new(graph, &mine, opts.host.as_deref().unwrap_or("local"));
    let sinks = ledger_sinks(graph, &mine);
    let mut running: Vec<Running> = mine.iter().map(|node| Running::new(node)).collect();
    for r in &running {
        if let (Some(limit), Some(why)) = (r.memory.limit, &r.memory.fallback) {
            eprintln!(
                "[launcher] node '{}': its memory limit ({} MiB) is not applied: {why}",
                r.node.id,
                limit >> 20
            );
        }
    }
    let complete = |meta: &RunMeta| -> std::collections::BTreeSet<String> {
        match &sinks {
            Some(s) => {
                let s: Vec<&str> = s.iter().map(String::as_str).collect();
                state.complete(&s)
            }
            None => Default::default(),
        }
        .into_iter()
        .chain(meta.poison.keys().cloned())
        .collect()
    };
    // In a coordinated multi-host graph a resume is a new fleet generation: the other hosts'
    // nodes, stranded mid-stream, start again in it.
    if meta.generation > 0 && graph.coordinated() {
        meta.fleet += 1;
    }
    let coordinator = match opts.host.as_deref() {
        Some(h) => Coordinator::open(graph, h, meta.fleet)
            .map_err(|e| LaunchError::Coordinate(e.to_string()))?,
        None => None,
    };
    let coord = coordinator.as_ref();
    let result = (|| loop {
        if let Some(c) = coord {
            meta.fleet = meta.fleet.max(c.latest());
            c.say(Standing {
                fleet: meta.fleet,
                phase: Phase::Running,
            });
        }
        let skip = complete(&meta);
        if meta.generation > 0 && !skip.is_empty() {
            eprintln!(
                "[launcher] {} clip(s) finished or poisoned: left out of this start",
                skip.len()
            );
        }
        state.write_skip(&skip).map_err(state_err)?;
        state.clear_current(&ids);
        // Each start has its own shared-memory services; the first keeps the plain run id,
        // which other hosts' launchers share.
        let transport = match meta.generation {
            0 => meta.run_id.clone(),
            g => format!("{}.{g}", meta.run_id),
        };
        meta.generation += 1;
        state.save(&meta).map_err(state_err)?;
        let keyed = graph.in_fleet_generation(meta.fleet);
        let outcome = generation(
            &keyed,
            &mut running,
            self_exe,
            &meta.run_id,
            &transport,
            state,
            progress.as_mut(),
            coord.map(|c| (c, meta.fleet)),
        );
        let peer = |f: u32| {
            eprintln!(
                "[launcher] another host started fleet generation {f}: starting this host's \
                 nodes again in it"
            );
            f
        };
        let (i, status) = match outcome {
            Outcome::Finished => match coord.map(|c| settle(c, meta.fleet)).transpose()? {
                Some(Some(f)) => {
                    meta.fleet = peer(f);
                    reset(&mut running);
                    continue;
                }
                _ => break finish(&running, &mut meta),
            },
            Outcome::Peer(f) => {
                meta.fleet = peer(f);
                reset(&mut running);
                continue;
            }
            Outcome::Interrupted(n) => return Err(LaunchError::Interrupted(n)),
            Outcome::Error(e) => return Err(e),
            Outcome::Failed(i, status) => (i, status),
        };
        // A clip finished since this start: every node's run of failures, and every clip's
        // count of failures blamed on it, begins again (a poison clip is one that fails its node
        // on every start, with nothing finishing in between).
        if complete(&meta).len() > skip.len() {
            running.iter_mut().for_each(|r| r.stalled = 0);
            meta.blamed.clear();
        }
        after_failure(&mut running[i], status, state, &mut meta)?;
        if let Some(c) = coord {
            meta.fleet = meta.fleet.max(c.latest()) + 1;
        }
        reset(&mut running);
    })();
    if let (Err(_), Some(c)) = (&result, coord) {
        c.say(Standing {
            fleet: meta.fleet,
            phase: Phase::Failed,
        });
    }
    result
}

/// Every node of this host to be started again.
fn reset(running: &mut [Running]) {
    for r in running {
        r.done = false;
        r.partial = false;
    }
}

/// After this host's nodes have finished fleet generation `fleet`: wait until every other host
/// has finished it too. `Some(f)`: a host started generation `f` meanwhile, which needs this
/// host's nodes again; `None`: the run is over everywhere.
fn settle(c: &Coordinator, fleet: u32) -> Result<Option<u32>, LaunchError> {
    c.say(Standing {
        fleet,
        phase: Phase::Finished,
    });
    let (since, limit) = (Instant::now(), crate::coordinate::silence());
    let mut told = since;
    loop {
        if STOP.load(Ordering::SeqCst) {
            return Err(LaunchError::Interrupted(0));
        }
        if let Some(h) = c.failed() {
            return Err(LaunchError::PeerFailed(h));
        }
        if let Some(e) = limit.and_then(|l| c.silent(l, Some(since))).map(silent) {
            return Err(e);
        }
        if c.latest() > fleet {
            return Ok(Some(c.latest()));
        }
        let waiting = c.unfinished(fleet);
        if waiting.is_empty() {
            return Ok(None);
        }
        if told.elapsed() >= Duration::from_secs(10) {
            eprintln!(
                "[launcher] this host's nodes have finished; waiting for host(s) {} to finish",
                waiting.join(", ")
            );
            told = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The error for a host that has said nothing for `quiet`.
fn silent((host, quiet): (String, Duration)) -> LaunchError {
    LaunchError::PeerSilent {
        host,
        secs: quiet.as_secs_f64(),
    }
}

/// The exit status of a node that ended to be started again (`EX_TEMPFAIL`): a replica whose
/// dealer went away mid-stream. Never a setup error, whether or not it had taken a clip.
pub const EXIT_RETRY: i32 = 75;

/// The failure policy: what node `r`'s failed exit means for the run. `Err` ends it (a node
/// that must not restart, one that failed to set up, one failing again and again); `Ok` starts
/// the graph again, the restart counted and the clip the node was on blamed — poison once it
/// has failed its node [`MAX_RESTARTS`] times.
fn after_failure(
    r: &mut Running,
    status: ExitStatus,
    state: &RunState,
    meta: &mut RunMeta,
) -> Result<(), LaunchError> {
    // Killed by SIGKILL while its memory cgroup counted an OOM kill: out of memory, not
    // preempted.
    let oom = (status.signal() == Some(libc::SIGKILL))
        .then(|| r.memory.oom_evidence())
        .flatten();
    let why = match &oom {
        Some(evidence) => format!("was killed by the kernel's OOM killer ({evidence})"),
        None => describe(status),
    };
    let fail = |r: &Running| LaunchError::NodeFailed {
        node: r.node.id.clone(),
        status: why.clone(),
        restarts: r.restarts,
    };
    // A built-in node that exits with an error before it took a single clip failed to set
    // up (bad weights, bad arguments): starting it again cannot help; nor can it for any
    // node out of memory before its first clip. Killed otherwise (a signal), it was
    // preempted: that is worth a restart.
    let setup_error = (matches!(r.node.program, Program::BuiltIn(_))
        && status.code().is_some_and(|c| c != EXIT_RETRY)
        || oom.is_some())
        && !state.took_a_clip(&r.node.id);
    if r.node.restart == Restart::Never || setup_error {
        return Err(fail(r));
    }
    if let Some(clip) = state.current(&r.node.id) {
        let n = meta.blamed.entry(clip.clone()).or_default();
        *n += 1;
        if *n as usize >= MAX_RESTARTS {
            eprintln!(
                "[launcher] clip '{clip}': node '{}' failed on it {n} times: skipped as poison",
                r.node.id
            );
            meta.poison.insert(clip, r.node.id.clone());
        }
    }
    r.stalled += 1;
    if r.stalled > MAX_RESTARTS {
        return Err(fail(r));
    }
    r.restarts += 1;
    eprintln!(
        "[launcher] node '{}' {why}; starting the graph again ({} restart(s) of it, {} in a row)",
        r.node.id, r.restarts, r.stalled
    );
    Ok(())
}

/// The run's end: its report, unless clips were poisoned or a node finished partially.
fn finish(running: &[Running], meta: &mut RunMeta) -> Result<RunReport, LaunchError> {
    let partial: Vec<String> = running
        .iter()
        .filter(|r| r.partial)
        .map(|r| r.node.id.clone())
        .collect();
    let poison = std::mem::take(&mut meta.poison);
    let report = RunReport {
        restarts: running
            .iter()
            .map(|r| (r.node.id.clone(), r.restarts))
            .collect(),
        usage: running
            .iter()
            .map(|r| NodeUsage {
                node: r.node.id.clone(),
                kind: match &r.node.program {
                    Program::BuiltIn(k) => Some(k.name().to_string()),
                    Program::Exec(_) => None,
                },
                cpu: r.cpu,
                peak_rss: r.peak_rss,
            })
            .collect(),
    };
    if !poison.is_empty() {
        return Err(LaunchError::Poison(
            poison
                .into_iter()
                .map(|(c, n)| format!("{c} (node {n})"))
                .collect(),
        ));
    }
    if !partial.is_empty() {
        return Err(LaunchError::Partial(partial));
    }
    Ok(report)
}

/// Start every node and supervise them until all have finished, one failed, or the launcher
/// was told to stop.
#[allow(clippy::too_many_arguments)]
fn generation(
    graph: &Graph,
    running: &mut [Running],
    self_exe: &std::path::Path,
    run_id: &str,
    transport: &str,
    state: &RunState,
    mut progress: Option<&mut Progress>,
    coordinated: Option<(&Coordinator, u32)>,
) -> Outcome {
    let (limit, silence) = (liveness(), crate::coordinate::silence());
    // Heartbeats are read once a second (they are touched once a second), not every poll.
    let mut last_beat_check = std::time::Instant::now();
    for i in 0..running.len() {
        // A heartbeat left by an earlier start must not count against this one.
        let _ = std::fs::remove_file(crate::ledger::heartbeat_path(
            &state.dir,
            &running[i].node.id,
        ));
        match spawn(
            graph,
            running[i].node,
            self_exe,
            run_id,
            transport,
            &state.dir,
        ) {
            Ok(child) => {
                running[i].memory.enter(child.child.id());
                running[i].child = Some(child);
            }
            Err(e) => {
                stop_all(running);
                return Outcome::Error(e);
            }
        }
    }
    loop {
        if STOP.load(Ordering::SeqCst) {
            return Outcome::Interrupted(stop_all(running));
        }
        if let Some((c, fleet)) = coordinated {
            if let Some(h) = c.failed() {
                stop_all(running);
                return Outcome::Error(LaunchError::PeerFailed(h));
            }
            if let Some(e) = silence.and_then(|l| c.silent(l, None)).map(silent) {
                stop_all(running);
                return Outcome::Error(e);
            }
            if c.latest() > fleet {
                stop_all(running);
                remove_stale_resources();
                return Outcome::Peer(c.latest());
            }
        }
        let check_beats = limit.is_some() && last_beat_check.elapsed() >= HEARTBEAT_EVERY;
        if check_beats {
            last_beat_check = std::time::Instant::now();
        }
        for i in 0..running.len() {
            let r = &mut running[i];
            if r.done {
                continue;
            }
            let Some(p) = r.child.as_mut() else {
                continue;
            };
            let Some((status, cpu, rss)) = try_reap(p.child.id()) else {
                let age = check_beats
                    .then(|| crate::ledger::heartbeat_age(&state.dir, &r.node.id))
                    .flatten();
                if let (Some(limit), Some(age)) = (limit, age)
                    && age > limit
                {
                    eprintln!(
                        "[launcher] node '{}': no heartbeat for {:.0} s (stopped or hung): \
                         killing it",
                        r.node.id,
                        age.as_secs_f64()
                    );
                    // SAFETY: plain syscall on the node's own process group; it is reaped
                    // next time round, killed by a signal, and its restart policy applies.
                    unsafe { libc::kill(-(p.child.id() as i32), libc::SIGKILL) };
                    let _ =
                        std::fs::remove_file(crate::ledger::heartbeat_path(&state.dir, &r.node.id));
                }
                continue;
            };
            r.cpu += cpu;
            r.peak_rss = r.peak_rss.max(rss);
            if let Some(p) = r.child.take() {
                p.reap();
            }
            if status.success() || status.code() == Some(i32::from(EXIT_PARTIAL)) {
                r.done = true;
                r.partial = !status.success();
                remove_stale_resources();
                continue;
            }
            stop_all(running);
            remove_stale_resources();
            return Outcome::Failed(i, status);
        }
        if running.iter().all(|r| r.done) {
            return Outcome::Finished;
        }
        if let Some(line) = progress.as_mut().and_then(|p| p.tick(state)) {
            eprintln!("{line}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
