//! The fleet graph (`graph/fleet.yaml`) over three network namespaces on one bridge, Zenoh
//! shared memory off so every byte crosses a link: capture (ingest, world, baseline, writers)
//! and a replica set of two sampler hosts. Its output equals the single-host run's clip for
//! clip; a replica that starts late takes clips; `kill -9` of a sampler replica mid-run still
//! gives every clip exactly once: its host's launcher starts its nodes again, and they rejoin;
//! `kill -9` of a node on the capture host, and of the capture host's launcher (the same command
//! run again), each resume the fleet run with every clip once. The two-host graph
//! (`graph/two-hosts.yaml`: plain cross-host edges, no replica set) over two namespaces: a node
//! killed on either host (the sampler, the Parquet writer), and the capture launcher killed and
//! run again, start both hosts' nodes again together, with every clip once.

use crate::bounded::{Bounded, Start, Started, finish_all};
use crate::pipeline::scratch;
use stablehand_data::parquet_out::read_clip;
use stablehand_graph::netns::{Lan, Link};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
const CLIPS: usize = 8;
const HOSTS: [&str; 3] = ["capture", "gpu1", "gpu2"];

fn settings(out: &Path) -> Vec<String> {
    [
        format!("OUT={}", out.display()),
        format!("CLIPS={CLIPS}"),
        "SEED=11".into(),
        "STEPS=6".into(),
    ]
    .into_iter()
    .flat_map(|s| ["--set".to_string(), s])
    .collect()
}

/// The launcher of `host` in its namespace.
fn launcher(lan: &Lan, host: usize, out: &Path) -> Started {
    let addr = |i: usize| lan.hosts[i].addr.clone();
    lan.hosts[host]
        .command(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/fleet.yaml", "--host", HOSTS[host]])
        .args(["--set", &format!("CAPTURE={}", addr(0))])
        .args(["--set", &format!("GPU1={}", addr(1))])
        .args(["--set", &format!("GPU2={}", addr(2))])
        .args(settings(out))
        .env("STABLEHAND_PROGRESS_S", "0.3")
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .start()
}

/// The metrics sink's per-clip status rows: every clip exactly once.
fn assert_status_rows_once(out: &Path) {
    let text = std::fs::read_to_string(out.join("clips.jsonl")).unwrap();
    let mut clips: Vec<String> = text
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(v["methods"]["stablehand"]["w_mpjpe_mm"].is_number(), "{l}");
            v["clip"].as_str().unwrap().to_string()
        })
        .collect();
    assert_eq!(clips.len(), CLIPS, "{text}");
    clips.sort();
    clips.dedup();
    assert_eq!(clips.len(), CLIPS, "a clip twice: {text}");
}

/// The single-host run of the same pipeline (`graph/infer.yaml`, same clips and settings).
fn single_host(out: &Path) {
    let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/infer.yaml"])
        .args(settings(out))
        .finish()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

fn log(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Every method's Parquet rows under `a` equal `b`'s, clip for clip (the run id aside), with
/// `CLIPS` clips each.
fn assert_same_dataset(a: &Path, b: &Path) {
    for method in ["stablehand", "slam_projection"] {
        let names = |d: &Path| {
            let mut v: Vec<String> = std::fs::read_dir(d.join("dataset").join(method))
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(a).len(), CLIPS, "{method}: {:?}", names(a));
        assert_eq!(names(a), names(b), "{method}: other clips");
        for name in names(a) {
            let rows = |d: &Path| {
                let mut r = read_clip(&d.join("dataset").join(method).join(&name)).unwrap();
                r.iter_mut().for_each(|f| f.run_id.clear());
                r
            };
            assert!(rows(a) == rows(b), "{method}/{name}: rows differ");
        }
    }
    let scores = |d: &Path| {
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap())
                .unwrap();
        m["methods"]["stablehand"].clone()
    };
    let (sa, sb) = (scores(a), scores(b));
    assert_eq!(sa["clips"].as_u64(), Some(CLIPS as u64), "{sa}");
    assert_eq!(sa["w_mpjpe_mm"], sb["w_mpjpe_mm"], "{sa} vs {sb}");
}

/// The clips of the method's dataset written so far under `out`.
fn written(out: &Path) -> usize {
    std::fs::read_dir(out.join("dataset/stablehand")).map_or(0, |r| r.count())
}

/// Wait (300 s at most) until `n` clips are written under `out`.
fn wait_for_clips(out: &Path, n: usize, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(300);
    while written(out) < n {
        assert!(
            Instant::now() < deadline,
            "{what}: {} clip(s) written in 300 s",
            written(out)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The process of node `id` of `graph` (found by the graph and id the launcher put in its
/// environment), of the run `run` when given (other tests run the same graph at the same time).
fn pid_of(graph: &str, id: &str, run: Option<&str>) -> Option<i32> {
    let mut want = vec![
        format!("STABLEHAND_NODE_ID={id}"),
        format!("STABLEHAND_GRAPH={graph}"),
    ];
    want.extend(run.map(|r| format!("STABLEHAND_RUN_ID={r}")));
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let pid: i32 = e.ok()?.file_name().to_str()?.parse().ok()?;
        // A node that has exited and not yet been reaped is no longer running.
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        if stat.rsplit(") ").next()?.starts_with('Z') {
            return None;
        }
        let env = std::fs::read(format!("/proc/{pid}/environ")).ok()?;
        let vars: Vec<&[u8]> = env.split(|&b| b == 0).collect();
        want.iter()
            .all(|w| vars.contains(&w.as_bytes()))
            .then_some(pid)
    })
}

/// `clips done per replica: gpu1 N, gpu2 M` from the capture launcher's log.
fn shares(capture: &str) -> Vec<usize> {
    let line = capture
        .lines()
        .find_map(|l| l.split("clips done per replica: ").nth(1))
        .unwrap_or_else(|| panic!("no share line in:\n{capture}"));
    line.split(", ")
        .map(|h| h.rsplit(' ').next().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn the_fleet_graph_equals_one_host_takes_late_workers_and_survives_kills_on_every_host() {
    // Needs root and iproute2 (CI has both); fails loudly rather than passing silently.
    let lan = Lan::new(&format!("f{}", std::process::id() % 100_000), 3).unwrap();
    let d = scratch("fleet");
    let reference = d.join("one-host");
    single_host(&reference);

    // 1. The whole fleet, gpu2 a second late: the same dataset, and gpu2 took clips.
    let out = d.join("fleet");
    let before: Vec<u64> = lan.hosts.iter().map(|h| h.rx_bytes()).collect();
    let (capture, gpu1) = (launcher(&lan, 0, &out), launcher(&lan, 1, &out));
    std::thread::sleep(Duration::from_secs(1));
    let gpu2 = launcher(&lan, 2, &out);
    let logs = finish_all([capture, gpu1, gpu2]);
    for (o, host) in logs.iter().zip(HOSTS) {
        assert!(o.status.success(), "{host}:\n{}", log(o));
    }
    assert_same_dataset(&out, &reference);
    assert_status_rows_once(&out);
    // Each host's launcher reports progress: capture against the source's total, a worker its
    // own count.
    let capture = log(&logs[0]);
    assert!(
        capture.contains("[launcher] progress capture: ")
            && capture.contains(&format!("/{CLIPS} clip(s)")),
        "no progress line:\n{capture}"
    );
    assert!(
        log(&logs[2]).contains("[launcher] progress gpu2: "),
        "{}",
        log(&logs[2])
    );
    let share = shares(&log(&logs[0]));
    assert_eq!(share.iter().sum::<usize>(), CLIPS, "{share:?}");
    assert!(
        share.iter().all(|&n| n > 0),
        "a replica took no clip: {share:?}"
    );
    // World observations went out to both workers and motion came back, over the bridge.
    let got: Vec<u64> = lan
        .hosts
        .iter()
        .zip(&before)
        .map(|(h, b)| h.rx_bytes() - b)
        .collect();
    eprintln!(
        "bytes received: capture {}, gpu1 {}, gpu2 {}",
        got[0], got[1], got[2]
    );
    assert!(
        got[1] > 100_000 && got[2] > 100_000 && got[0] > 100_000,
        "{got:?}"
    );

    // 2. kill -9 of gpu1's sampler once the first clip is written, gpu2's sampler paused
    // (SIGSTOP: alive but making no progress, so what comes next is gpu1's): gpu1's launcher
    // starts its host's nodes again, as on one host; gpu1 rejoins and takes the clips it had
    // held and the rest; gpu2 resumes; every clip comes out once.
    let out = d.join("killed");
    let children: Vec<Started> = (0..3).map(|h| launcher(&lan, h, &out)).collect();
    let count = || written(&out);
    let wait_for = |n: usize, what: &str| wait_for_clips(&out, n, what);
    wait_for(1, "before the kill");
    let signal = |node: &str, sig| {
        let pid = pid_of("fleet", node, None).unwrap_or_else(|| panic!("{node} is running"));
        // SAFETY: plain syscall on a test-owned process.
        assert_eq!(unsafe { libc::kill(pid, sig) }, 0);
    };
    signal("sampler@gpu2", libc::SIGSTOP);
    signal("sampler@gpu1", libc::SIGKILL);
    // gpu2 may still finish the one clip its sampler had sent before it stopped.
    let before = count();
    wait_for((before + 2).min(CLIPS), "after gpu1 restarted");
    signal("sampler@gpu2", libc::SIGCONT);
    let logs = finish_all(children);
    let (capture, gpu1, gpu2) = (log(&logs[0]), log(&logs[1]), log(&logs[2]));
    assert!(logs[0].status.success(), "capture:\n{capture}");
    assert!(logs[1].status.success(), "gpu1:\n{gpu1}");
    assert!(logs[2].status.success(), "gpu2:\n{gpu2}");
    assert!(
        gpu1.contains("node 'sampler@gpu1'") && gpu1.contains("starting the graph again"),
        "gpu1's launcher must restart its killed node:\n{gpu1}"
    );
    let dealt: Vec<&str> = capture
        .lines()
        .filter(|l| l.contains("world/world:"))
        .collect();
    eprintln!("{}", dealt.join("\n"));
    // gpu1 died holding clips (mid-clip: one computing, one queued), and they went to others.
    let gone = dealt
        .iter()
        .find_map(|l| l.split("replica 0 (gpu1) is gone; ").nth(1))
        .unwrap_or_else(|| panic!("the dispatcher never saw gpu1 go:\n{capture}"));
    let held: usize = gone.split(' ').next().unwrap().parse().unwrap();
    assert!(held >= 1, "gpu1 held no clip when killed: {gone}");
    let joined = dealt
        .iter()
        .filter(|l| l.contains("replica 0 (gpu1) is taking clips"));
    assert_eq!(joined.count(), 2, "gpu1 did not rejoin:\n{capture}");
    assert_same_dataset(&out, &reference);
    assert_status_rows_once(&out);

    // 3. kill -9 of the capture host's launcher (its nodes die with it) once two clips are
    // written, and the same command run again: it resumes from its ledgers; the replicas, their
    // dealer gone mid-stream, are started again by their launchers and rejoin the new dealer;
    // every clip comes out once.
    let out = d.join("capture-killed");
    let mut children: Vec<Started> = (0..3).map(|h| launcher(&lan, h, &out)).collect();
    let count = || written(&out);
    wait_for_clips(&out, 2, "before the kill");
    children[0].kill();
    let killed = children.remove(0).finish();
    assert!(count() < CLIPS, "the run was over before the kill");
    let again = launcher(&lan, 0, &out);
    let logs = finish_all(std::iter::once(again).chain(children));
    for (o, host) in logs.iter().zip(HOSTS) {
        assert!(o.status.success(), "{host}:\n{}", log(o));
    }
    let (capture, gpu1) = (log(&logs[0]), log(&logs[1]));
    assert!(capture.contains("resuming run"), "{capture}");
    assert!(
        gpu1.contains("dealer went away") && gpu1.contains("starting the graph again"),
        "gpu1's replicas must be started again:\n{gpu1}\nkilled capture:\n{}",
        log(&killed)
    );
    assert_same_dataset(&out, &reference);
    assert_status_rows_once(&out);

    // 4. kill -9 of a node on the capture host (`world`, the dealer) once two clips are written:
    // the capture launcher starts its nodes again, as on one host, resuming from its ledgers;
    // the replicas start again and rejoin; every clip comes out once.
    let out = d.join("world-killed");
    let children: Vec<Started> = (0..3).map(|h| launcher(&lan, h, &out)).collect();
    let count = || written(&out);
    wait_for_clips(&out, 2, "before the kill");
    let pid = pid_of("fleet", "world", None).expect("world is running");
    // SAFETY: plain syscall on a test-owned process.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    assert!(count() < CLIPS, "the run was over before the kill");
    let logs = finish_all(children);
    for (o, host) in logs.iter().zip(HOSTS) {
        assert!(o.status.success(), "{host}:\n{}", log(o));
    }
    let capture = log(&logs[0]);
    assert!(
        capture.contains("node 'world'") && capture.contains("starting the graph again"),
        "{capture}"
    );
    assert_same_dataset(&out, &reference);
    assert_status_rows_once(&out);
    std::fs::remove_dir_all(d).unwrap();
}

/// The launcher of the two-host graph's host `end` (0 capture, 1 gpu) in its namespace, on run
/// `run` writing under `out`, its log captured.
fn two_hosts(link: &Link, end: usize, run: &str, out: &Path) -> Command {
    let mut c = link.command(end, env!("CARGO_BIN_EXE_stablehand"));
    c.current_dir(ROOT)
        .args([
            "run",
            "graph/two-hosts.yaml",
            "--host",
            ["capture", "gpu"][end],
        ])
        .args(["--run-id", run])
        .args(["--set", &format!("CAPTURE={}", link.ends[0].addr)])
        .args(["--set", &format!("GPU={}", link.ends[1].addr)])
        .args(settings(out))
        .stderr(Stdio::piped())
        .stdout(Stdio::null());
    c
}

/// Kill the process of node `id` of the two-host graph's run `run`.
fn kill_node(id: &str, run: &str) {
    let pid = pid_of("two-hosts", id, Some(run)).unwrap_or_else(|| panic!("{id} is running"));
    // SAFETY: plain syscall on a test-owned process.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
}

#[test]
fn the_two_host_graph_starts_both_hosts_again_after_a_kill_on_either_and_of_the_capture_launcher() {
    // Needs root and iproute2 (CI has both); fails loudly rather than passing silently.
    let link = Link::between_new_namespaces(&format!("t{}", std::process::id() % 100_000)).unwrap();
    let d = scratch("two-hosts-restart");
    // Each scenario's run id, which its nodes are found by (the pipeline tests run the same
    // graph at the same time).
    let run_id = |out: &Path| {
        let scenario = out.file_name().unwrap().to_string_lossy().into_owned();
        format!("t{}-{scenario}", std::process::id())
    };
    let launcher = |end: usize, out: &Path| two_hosts(&link, end, &run_id(out), out).start();
    let both = |out: &Path| [launcher(0, out), launcher(1, out)];
    let ends = |children: Vec<Started>| -> Vec<String> {
        let logs = finish_all(children);
        for (o, host) in logs.iter().zip(["capture", "gpu"]) {
            assert!(o.status.success(), "{host}:\n{}", log(o));
        }
        logs.iter().map(log).collect()
    };
    let restarted_together = |logs: &[String], failed_on: usize, node: &str| {
        assert!(
            logs[failed_on].contains(&format!("node '{node}'"))
                && logs[failed_on].contains("starting the graph again"),
            "the launcher of the killed node must start its nodes again:\n{}",
            logs[failed_on]
        );
        assert!(
            logs[1 - failed_on].contains("started fleet generation 1"),
            "the other host must start its nodes again in the new generation:\n{}",
            logs[1 - failed_on]
        );
    };

    // A clean run: the reference.
    let reference = d.join("clean");
    let logs = ends(both(&reference).into());
    assert_status_rows_once(&reference);
    // Each launcher sums up its own host: the gpu host runs two nodes and no pipeline node.
    assert!(
        logs[1].contains("graph 'two-hosts' finished on host 'gpu': 2 node(s)")
            && !logs[1].contains("pipeline overhead"),
        "{}",
        logs[1]
    );

    // 1. kill -9 of the sampler (gpu host) once a clip is written; 2. of the Parquet writer
    // (capture host) once two are. (Both run to the end of the stream; `world` and `slam` may
    // have finished theirs before two clips are written.)
    for (node, host, before) in [("sampler", 1, 1), ("parquet", 0, 2)] {
        let out = d.join(format!("{node}-killed"));
        let children = both(&out);
        wait_for_clips(&out, before, &format!("before {node}'s kill"));
        kill_node(node, &run_id(&out));
        assert!(written(&out) < CLIPS, "the run was over before the kill");
        let logs = ends(children.into());
        restarted_together(&logs, host, node);
        if node == "parquet" {
            assert!(logs[0].contains("left out of this start"), "{}", logs[0]);
        }
        assert_same_dataset(&out, &reference);
        assert_status_rows_once(&out);
    }

    // 3. kill -9 of the capture host's launcher (its nodes die with it) once two clips are
    // written, and the same command run again: it resumes from its ledgers in a new fleet
    // generation, which the gpu host's launcher follows.
    let out = d.join("capture-killed");
    let [mut capture, gpu] = both(&out);
    wait_for_clips(&out, 2, "before the launcher's kill");
    capture.kill();
    let killed = capture.finish();
    assert!(written(&out) < CLIPS, "the run was over before the kill");
    let logs = ends(vec![launcher(0, &out), gpu]);
    assert!(logs[0].contains("resuming run"), "{}", logs[0]);
    assert!(
        logs[1].contains("started fleet generation 1"),
        "gpu:\n{}\nkilled capture:\n{}",
        logs[1],
        log(&killed)
    );
    assert_same_dataset(&out, &reference);
    assert_status_rows_once(&out);
    std::fs::remove_dir_all(d).unwrap();
}

/// A host of the two-host graph whose launcher is killed and not run again: the other host's
/// launcher, having heard nothing from it for `STABLEHAND_PEER_SILENCE_S`, stops its nodes and
/// ends naming the silent host, its state kept for a resume, instead of waiting for ever.
#[test]
fn a_host_whose_launcher_goes_silent_ends_the_run_on_the_other_with_its_name() {
    let link = Link::between_new_namespaces(&format!("q{}", std::process::id() % 100_000)).unwrap();
    let d = scratch("two-hosts-silent");
    let out = d.join("out");
    let launcher = |end: usize| {
        two_hosts(&link, end, &format!("q{}", std::process::id()), &out)
            .arg("--state")
            .arg(d.join(format!("state-{end}")))
            .env("STABLEHAND_PEER_SILENCE_S", "3")
            .start()
    };
    let (capture, mut gpu) = (launcher(0), launcher(1));
    wait_for_clips(&out, 1, "before the gpu launcher's kill");
    gpu.kill();
    let killed = gpu.finish();
    let started = Instant::now();
    let capture = capture.finish();
    let text = log(&capture);
    assert!(written(&out) < CLIPS, "the run was over before the kill");
    assert!(!capture.status.success(), "{text}");
    assert!(
        text.contains("host 'gpu' has said nothing for")
            && text.contains("run the same command again on every host"),
        "capture:\n{text}\nkilled gpu:\n{}",
        log(&killed)
    );
    // It ended soon after the silence, not at some other limit of its own.
    assert!(started.elapsed() < Duration::from_secs(60), "{text}");
    assert!(d.join("state-0").join("run.json").exists(), "{text}");
    std::fs::remove_dir_all(d).unwrap();
}
