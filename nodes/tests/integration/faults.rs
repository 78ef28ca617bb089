//! Fault injection with real processes (issue: exactly-once output under node failure): the
//! default inference graph, its built-in nodes killed with SIGKILL at random points (as a node
//! starts, mid-clip, between clips), the launcher killed too and the same command run again;
//! every clip must come out exactly once, byte-identical to an uninterrupted run, in the Parquet
//! dataset and in metrics.json, with no process and no state left behind. A poison clip (a
//! node that aborts on it every time) is reported and skipped, and the rest finishes.
//!
//! `STABLEHAND_FAULT_KILLS` sets the number of node kills (default 20).

use crate::bounded::Bounded;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Clips of the poison test; the kill matrix needs more (a clip finishes every two kills).
const CLIPS: usize = 24;
const MATRIX_CLIPS: usize = 40;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stablehand-faults-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `stablehand run graph/infer.yaml` on `clips` clips into `out`, small and fast (2 ODE steps),
/// with its state in `state` and the run id `run`.
fn infer(clips: usize, out: &Path, state: &Path, run: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stablehand"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args(["run", "graph/infer.yaml", "--run-id", run, "--state"])
        .arg(state)
        .args([
            "--set",
            &format!("CLIPS={clips}"),
            "--set",
            "STEPS=2",
            "--set",
        ])
        .arg(format!("OUT={}", out.display()))
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// Every file under `dir` (relative path → bytes).
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().map(Result::unwrap) {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// The pids of the live processes of run `run` (node `node`, or any node when `None`).
fn pids(run: &str, node: Option<&str>) -> Vec<i32> {
    let want_run = format!("STABLEHAND_RUN_ID={run}");
    let want_node = node.map(|n| format!("STABLEHAND_NODE_ID={n}"));
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
        .filter(|pid| {
            let Ok(env) = std::fs::read(format!("/proc/{pid}/environ")) else {
                return false;
            };
            let alive = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .is_ok_and(|s| !s.contains(") Z "));
            let vars: Vec<&[u8]> = env.split(|b| *b == 0).collect();
            alive
                && vars.contains(&want_run.as_bytes())
                && want_node
                    .as_ref()
                    .is_none_or(|n| vars.contains(&n.as_bytes()))
        })
        .collect()
}

/// Clips both ledger sinks have finished so far.
fn finished(state: &Path) -> usize {
    let lines = |n: &str| {
        std::fs::read_to_string(state.join(format!("{n}.jsonl")))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    lines("parquet").min(lines("metrics"))
}

/// A small deterministic generator for the kill points.
struct Lcg(u64);
impl Lcg {
    fn below(&mut self, n: u64) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) % n
    }
}

/// A launcher whose stderr is gathered as it comes, so the test can see each restart.
struct Launcher {
    child: Child,
    log: Arc<Mutex<String>>,
    reader: std::thread::JoinHandle<()>,
}

impl Launcher {
    fn spawn(mut cmd: Command) -> Self {
        let mut child = cmd.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&log);
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut log = sink.lock().unwrap();
                log.push_str(&line);
                log.push('\n');
            }
        });
        Self { child, log, reader }
    }

    /// How many times this launcher has started the graph again.
    fn restarts(&self) -> usize {
        self.log
            .lock()
            .unwrap()
            .matches("starting the graph again")
            .count()
    }

    fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Wait for the end; its exit status and everything it printed.
    fn wait(mut self) -> (ExitStatus, String) {
        let status = self.child.wait().unwrap();
        self.reader.join().unwrap();
        let log = self.log.lock().unwrap().clone();
        (status, log)
    }
}

#[test]
fn every_clip_comes_out_exactly_once_through_node_and_launcher_kills() {
    let d = scratch("matrix");
    let run = format!("faults-{}", std::process::id());
    // The uninterrupted reference, with the same run id (the dataset carries it).
    let reference = infer(MATRIX_CLIPS, &d.join("ref"), &d.join("ref-state"), &run)
        .finish()
        .unwrap();
    assert!(
        reference.status.success(),
        "{}",
        String::from_utf8_lossy(&reference.stderr)
    );
    let kills: usize = std::env::var("STABLEHAND_FAULT_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    let (out, state) = (d.join("faulty"), d.join("state"));
    let targets = [
        "sampler", "world", "quality", "parquet", "metrics", "slam", "ingest", "record",
    ];
    let mut rng = Lcg(7);
    let mut launcher = Launcher::spawn(infer(MATRIX_CLIPS, &out, &state, &run));
    let mut log = String::new();
    // Kills that started the graph again; a kill that lands while the launcher is already
    // taking the graph down after the previous one restarts nothing and is not counted.
    let (mut landed, mut missed, mut launcher_killed) = (0, 0, false);
    let deadline = Instant::now() + Duration::from_secs(600);
    let mut target = 0;
    while landed < kills && Instant::now() < deadline {
        if !launcher.running() {
            break; // finished before every kill landed: checked below
        }
        // Half-way, the launcher itself, then the same command again.
        if landed == kills / 2 && !launcher_killed {
            launcher.child.kill().unwrap();
            log += &launcher.wait().1;
            launcher_killed = true;
            let until = Instant::now() + Duration::from_secs(10);
            while !pids(&run, None).is_empty() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
            assert!(
                pids(&run, None).is_empty(),
                "nodes outlived the SIGKILLed launcher"
            );
            launcher = Launcher::spawn(infer(MATRIX_CLIPS, &out, &state, &run));
        }
        // The next target that runs now (a node may have finished its stream already).
        let until = Instant::now() + Duration::from_secs(10);
        let mut pid = None;
        while pid.is_none() && Instant::now() < until && launcher.running() {
            pid = (0..targets.len())
                .map(|k| (target + k) % targets.len())
                .find_map(|k| Some((k, *pids(&run, Some(targets[k])).first()?)))
                .map(|(k, pid)| {
                    target = k + 1;
                    pid
                });
            std::thread::sleep(Duration::from_millis(5));
        }
        let Some(pid) = pid else { continue };
        // A random point: as it starts, mid-clip or between clips.
        std::thread::sleep(Duration::from_millis(rng.below(400)));
        let (before, restarts) = (finished(&state), launcher.restarts());
        // SAFETY: plain syscall on a process of this test's run.
        if unsafe { libc::kill(pid, libc::SIGKILL) } != 0 {
            continue;
        }
        let until = Instant::now() + Duration::from_secs(20);
        while launcher.restarts() == restarts && Instant::now() < until && launcher.running() {
            std::thread::sleep(Duration::from_millis(5));
        }
        if launcher.restarts() == restarts {
            missed += 1;
            continue;
        }
        landed += 1;
        // Let a clip finish after every second kill, so that no innocent clip is blamed three
        // times (the poison rule), and killing faster than clips finish cannot go on forever.
        if landed % 2 == 0 {
            let until = Instant::now() + Duration::from_secs(60);
            while finished(&state) <= before && Instant::now() < until && launcher.running() {
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
    let (status, last) = launcher.wait();
    log += &last;
    // The launcher's log first: a CI tail shows the reason, which comes last.
    assert!(
        status.success(),
        "{log}\nthe interrupted run failed: {status}"
    );
    assert!(
        launcher_killed && landed >= kills,
        "{log}\nonly {landed} of {kills} kills started the graph again ({missed} restarted nothing)"
    );
    eprintln!("{landed} kills started the graph again, {missed} restarted nothing");
    // Every clip once, byte-identical to the uninterrupted run; the recording only covers the
    // last start, so it is left out.
    let (mut want, mut got) = (files(&d.join("ref")), files(&out));
    // The status rows carry the time each clip was scored: one row per clip, in any order.
    let rows = |f: &BTreeMap<String, Vec<u8>>| {
        let text = String::from_utf8_lossy(&f["clips.jsonl"]).to_string();
        let mut clips: Vec<String> = text
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["clip"].to_string())
            .collect();
        clips.sort();
        clips
    };
    assert_eq!(rows(&got), rows(&want), "one status row per clip");
    assert_eq!(rows(&want).len(), MATRIX_CLIPS);
    want.retain(|k, _| !k.ends_with(".mcap") && k != "clips.jsonl");
    got.retain(|k, _| !k.ends_with(".mcap") && k != "clips.jsonl");
    let parquet = want.keys().filter(|k| k.ends_with(".parquet")).count();
    assert_eq!(
        parquet,
        2 * MATRIX_CLIPS,
        "the reference has a file per clip and method"
    );
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>()
    );
    for (k, v) in &want {
        assert!(got[k] == *v, "{k} differs from the uninterrupted run");
    }
    assert!(pids(&run, None).is_empty(), "a node outlived the run");
    assert!(!state.exists(), "a finished run leaves no state");
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_poison_clip_is_reported_and_skipped_and_the_rest_finishes() {
    let d = scratch("poison");
    let run = format!("poison-{}", std::process::id());
    let out = infer(CLIPS, &d.join("out"), &d.join("state"), &run)
        .env("STABLEHAND_FAILPOINT", "sampler:synth-7-00003")
        .finish()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let last = err.lines().rev().find(|l| !l.trim().is_empty()).unwrap();
    assert!(
        last.contains("poison") && last.contains("synth-7-00003") && last.contains("sampler"),
        "{last}"
    );
    for method in ["stablehand", "slam_projection"] {
        let mut names: Vec<String> = std::fs::read_dir(d.join("out/dataset").join(method))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        // The baseline may have finished the poison clip before the method's node died on it:
        // that output stays; the method's never exists.
        if method != "stablehand" {
            names.retain(|n| n != "synth-7-00003.parquet");
        }
        let want: Vec<String> = (0..CLIPS)
            .filter(|&i| i != 3)
            .map(|i| format!("synth-7-{i:05}.parquet"))
            .collect();
        assert_eq!(names, want, "{method}");
    }
    let report = std::fs::read_to_string(d.join("out/report.md")).unwrap();
    assert!(
        report.contains(&format!("— {} clip(s)", CLIPS - 1)),
        "{report}"
    );
    assert!(pids(&run, None).is_empty());
    std::fs::remove_dir_all(d).unwrap();
}

/// The dataset under `dir` is exactly the complete one of `clips` synthetic clips (seed 7):
/// for each method one file per clip, each with every frame of both hands, and nothing else.
fn assert_complete_dataset(dir: &Path, clips: usize) {
    for method in ["stablehand", "slam_projection"] {
        let mut names: Vec<String> = std::fs::read_dir(dir.join(method))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        let want: Vec<String> = (0..clips)
            .map(|i| format!("synth-7-{i:05}.parquet"))
            .collect();
        assert_eq!(names, want, "{method}");
        for n in &names {
            let rows = stablehand_data::parquet_out::read_clip(&dir.join(method).join(n)).unwrap();
            assert_eq!(rows.len(), 2 * 150, "{method}/{n}");
        }
    }
}

/// Issue 28: the dataset on a full disk (a 2 MiB tmpfs, room for about half of it). The clips
/// whose files could not be written are reported and never recorded as done; once space is
/// freed, the same command writes exactly the complete dataset.
#[test]
fn a_full_disk_loses_no_clip_once_space_is_freed() {
    let d = scratch("full-disk");
    let (out, state) = (d.join("out"), d.join("state"));
    let dataset = out.join("dataset");
    std::fs::create_dir_all(&dataset).unwrap();
    // Needs root (CI has it); fails loudly rather than passing silently.
    let mount = |args: &[&str]| {
        let s = Command::new("mount")
            .args(args)
            .arg(&dataset)
            .status()
            .unwrap();
        assert!(
            s.success(),
            "mount {args:?} {} (needs root)",
            dataset.display()
        );
    };
    mount(&["-t", "tmpfs", "-o", "size=2m", "tmpfs"]);
    let run = format!("full-disk-{}", std::process::id());
    let first = infer(CLIPS, &out, &state, &run).finish().unwrap();
    let log = String::from_utf8_lossy(&first.stderr).into_owned();
    let freed = Command::new("mount")
        .args(["-o", "remount,size=256m"])
        .arg(&dataset)
        .status()
        .unwrap();
    assert!(
        !first.status.success(),
        "{log}\nthe run on a full disk succeeded"
    );
    assert!(log.contains("not recorded as done"), "{log}");
    assert!(freed.success());
    let second = infer(CLIPS, &out, &state, &run).finish().unwrap();
    let log2 = String::from_utf8_lossy(&second.stderr).into_owned();
    let checked = std::panic::catch_unwind(|| {
        assert!(second.status.success(), "{log}\n{log2}\nthe rerun failed");
        assert_complete_dataset(&out.join("dataset"), CLIPS);
    });
    let _ = Command::new("umount").arg(&dataset).status();
    if let Err(e) = checked {
        std::panic::resume_unwind(e);
    }
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 28: the method's dataset directory unwritable for 4 s mid-run (swapped for a plain
/// file: root ignores permissions), then the launcher killed with SIGKILL and the same command
/// run again: the failed writes were not recorded as done, so the rerun writes them and the
/// dataset is exactly the complete one.
#[test]
fn a_transient_write_failure_then_a_killed_launcher_loses_no_clip() {
    let d = scratch("transient");
    let (out, state) = (d.join("out"), d.join("state"));
    let run = format!("transient-{}", std::process::id());
    let mut launcher = Launcher::spawn(infer(CLIPS, &out, &state, &run));
    let until = Instant::now() + Duration::from_secs(300);
    while finished(&state) < 2 && Instant::now() < until && launcher.running() {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(launcher.running(), "{}", launcher.wait().1);
    let (dir, away) = (out.join("dataset/stablehand"), out.join("dataset/away"));
    std::fs::rename(&dir, &away).unwrap();
    std::fs::write(&dir, b"").unwrap();
    std::thread::sleep(Duration::from_secs(4));
    std::fs::remove_file(&dir).unwrap();
    std::fs::rename(&away, &dir).unwrap();
    launcher.child.kill().unwrap();
    let (_, log) = launcher.wait();
    assert!(
        log.contains("not recorded as done"),
        "{log}\nno write failed in the outage"
    );
    let until = Instant::now() + Duration::from_secs(10);
    while !pids(&run, None).is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    let again = infer(CLIPS, &out, &state, &run).finish().unwrap();
    assert!(
        again.status.success(),
        "{log}\n{}\nthe rerun failed",
        String::from_utf8_lossy(&again.stderr)
    );
    assert_complete_dataset(&out.join("dataset"), CLIPS);
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 32: a second launcher on the state directory of a live run is refused at once, naming
/// the first one's pid (so it can neither "resume" a live run nor `--fresh` its state away); once
/// the first is killed with SIGKILL its lock is gone and the same command resumes the run to
/// exactly the complete dataset.
#[test]
fn a_second_launcher_on_a_live_state_is_refused_and_a_killed_ones_lock_is_not_stale() {
    let d = scratch("lock");
    let (out, state) = (d.join("out"), d.join("state"));
    let run = format!("lock-{}", std::process::id());
    let mut first = Launcher::spawn(infer(CLIPS, &out, &state, &run));
    let until = Instant::now() + Duration::from_secs(300);
    while finished(&state) < 1 && Instant::now() < until && first.running() {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(first.running(), "{}", first.wait().1);
    let pid = first.child.id();
    for extra in [None, Some("--fresh")] {
        let mut cmd = infer(CLIPS, &out, &state, &run);
        cmd.args(extra);
        let second = cmd.finish().unwrap();
        let err = String::from_utf8_lossy(&second.stderr);
        assert!(!second.status.success(), "{extra:?}: {err}");
        assert!(
            err.contains("another launcher") && err.contains(&format!("pid {pid}")),
            "{extra:?}: {err}"
        );
    }
    assert!(first.running(), "the refused launchers disturbed the first");
    first.child.kill().unwrap();
    let _ = first.wait();
    let until = Instant::now() + Duration::from_secs(10);
    while !pids(&run, None).is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    let again = infer(CLIPS, &out, &state, &run).finish().unwrap();
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success() && err.contains("resuming"), "{err}");
    assert_complete_dataset(&out.join("dataset"), CLIPS);
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 32: a node stopped with SIGSTOP (it neither dies nor works) is found by its missing
/// heartbeat, killed and started again by its restart policy; the run then finishes with exactly
/// the complete dataset.
#[test]
fn a_stopped_node_is_found_by_its_heartbeat_and_the_run_still_completes() {
    let d = scratch("liveness");
    let (out, state) = (d.join("out"), d.join("state"));
    let run = format!("liveness-{}", std::process::id());
    let mut cmd = infer(CLIPS, &out, &state, &run);
    cmd.env("STABLEHAND_LIVENESS_S", "3");
    let mut launcher = Launcher::spawn(cmd);
    let until = Instant::now() + Duration::from_secs(300);
    while finished(&state) < 2 && Instant::now() < until && launcher.running() {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(launcher.running(), "{}", launcher.wait().1);
    let sampler = pids(&run, Some("sampler"));
    assert!(!sampler.is_empty(), "no sampler process");
    for p in &sampler {
        // SAFETY: plain syscall on a process of this test's run.
        unsafe { libc::kill(*p, libc::SIGSTOP) };
    }
    let (status, log) = launcher.wait();
    assert!(
        log.contains("node 'sampler': no heartbeat"),
        "{log}\nthe stopped node was not found"
    );
    assert!(log.contains("starting the graph again"), "{log}");
    assert!(status.success(), "{log}");
    assert_complete_dataset(&out.join("dataset"), CLIPS);
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 32: a node the kernel's OOM killer ends is told apart from a preempted one (its memory
/// cgroup, made by the launcher with the node's `memory:` limit, counts the kill), said so, and
/// not started again when it had not taken a clip (it would run out of memory again). Skipped
/// where the launcher may not make memory cgroups (it says so).
#[test]
fn a_node_out_of_memory_is_told_apart_from_preemption() {
    let d = scratch("oom");
    let g = d.join("g.yaml");
    std::fs::write(
        &g,
        "graph: oom\nnodes:\n  - id: hog\n    exec: python3\n    args: [\"-c\", \"import time; b = b'x' * (512 * 2**20); time.sleep(5)\"]\n    memory: 64MiB\n    restart: on-failure\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["run", g.to_str().unwrap(), "--state"])
        .arg(d.join("state"))
        .finish()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    if err.contains("is not applied") {
        eprintln!("no memory cgroup here: skipped ({err})");
        std::fs::remove_dir_all(d).unwrap();
        return;
    }
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("was killed by the kernel's OOM killer") && err.contains("64 MiB"),
        "{err}"
    );
    assert!(
        !err.contains("starting the graph again"),
        "restarted: {err}"
    );
    // The node's cgroup went with the run.
    let cgroups = std::fs::read_to_string("/proc/self/cgroup").unwrap();
    let left = cgroups.lines().any(|l| {
        let path = l.rsplit(':').next().unwrap_or_default();
        ["/sys/fs/cgroup/memory", "/sys/fs/cgroup"]
            .iter()
            .any(|root| {
                std::fs::read_dir(format!("{root}{path}"))
                    .into_iter()
                    .flatten()
                    .flatten()
                    .any(|e| e.file_name().to_string_lossy().contains("-hog"))
            })
    });
    assert!(!left, "a node cgroup was left behind");
    std::fs::remove_dir_all(d).unwrap();
}
