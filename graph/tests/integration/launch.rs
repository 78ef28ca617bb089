//! The supervisor with real processes: completion, a failing node named, restart on failure,
//! and a node killed with SIGKILL mid-run restarted by policy.

use stablehand_graph::launch::{LaunchError, run};
use stablehand_graph::load;
use std::collections::HashMap;
use std::path::PathBuf;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sh-launch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A graph of `/bin/sh -c SCRIPT` nodes; `${DIR}`, where a script uses it, is the scratch
/// directory.
fn graph(nodes: &[(&str, &str, &str)], d: &std::path::Path) -> stablehand_graph::Graph {
    let mut text = String::from("graph: t\nnodes:\n");
    for (id, restart, script) in nodes {
        text.push_str(&format!("  - id: {id}\n    exec: /bin/sh\n    restart: {restart}\n    args: [\"-c\", {script:?}]\n"));
    }
    let mut vars = HashMap::new();
    if text.contains("${DIR}") {
        vars.insert("DIR".to_string(), d.display().to_string());
    }
    load(&text, "t.yaml", &vars, None).unwrap()
}

#[test]
fn all_nodes_complete_and_see_their_identity() {
    let d = dir("ok");
    let g = graph(
        &[
            ("a", "never", "echo $STABLEHAND_NODE_ID > ${DIR}/a"),
            ("b", "never", "echo $STABLEHAND_GRAPH > ${DIR}/b"),
        ],
        &d,
    );
    let report = run(&g, "r1", None).unwrap();
    assert_eq!(std::fs::read_to_string(d.join("a")).unwrap().trim(), "a");
    assert_eq!(std::fs::read_to_string(d.join("b")).unwrap().trim(), "t");
    assert!(report.restarts.iter().all(|(_, n)| *n == 0));
}

#[test]
fn a_failing_node_is_named_and_stops_the_others() {
    let d = dir("fail");
    let g = graph(
        &[
            ("slow", "never", "echo $$ > ${DIR}/pid; sleep 30"),
            ("broken", "never", "sleep 0.2; exit 5"),
        ],
        &d,
    );
    let err = run(&g, "r2", None).unwrap_err();
    assert!(
        matches!(&err, LaunchError::NodeFailed { node, .. } if node == "broken"),
        "{err}"
    );
    assert!(err.to_string().contains("exit status 5"));
    let pid: i32 = std::fs::read_to_string(d.join("pid"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    // SAFETY: signal 0 only probes whether the process exists.
    assert_ne!(
        unsafe { libc::kill(pid, 0) },
        0,
        "the other node was left running"
    );
}

#[test]
fn on_failure_restarts_until_success() {
    let d = dir("restart");
    // Fails on the first two starts, succeeds on the third.
    let script =
        "n=$(cat ${DIR}/n 2>/dev/null || echo 0); n=$((n+1)); echo $n > ${DIR}/n; [ $n -ge 3 ]";
    let report = run(&graph(&[("flaky", "on-failure", script)], &d), "r3", None).unwrap();
    assert_eq!(report.restarts, vec![("flaky".to_string(), 2)]);
    let never = dir("never");
    assert!(
        run(
            &graph(
                &[(
                    "flaky",
                    "never",
                    &script.replace("${DIR}", never.to_str().unwrap())
                )],
                &never
            ),
            "r4",
            None
        )
        .is_err()
    );
}

#[test]
fn a_node_killed_mid_stream_is_restarted() {
    let d = dir("kill9");
    // First start: record the pid and wait to be killed; later starts finish at once.
    let script = "if [ -f ${DIR}/started ]; then exit 0; fi; touch ${DIR}/started; echo $$ > ${DIR}/pid; sleep 30";
    let g = graph(&[("victim", "on-failure", script)], &d);
    let pidfile = d.join("pid");
    let killer = std::thread::spawn(move || {
        for _ in 0..200 {
            if let Ok(p) = std::fs::read_to_string(&pidfile)
                && let Ok(pid) = p.trim().parse::<i32>()
            {
                // SAFETY: plain syscall on the node's pid.
                unsafe { libc::kill(pid, libc::SIGKILL) };
                return true;
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        false
    });
    let report = run(&g, "r5", None).unwrap();
    assert!(killer.join().unwrap(), "the node never started");
    assert_eq!(report.restarts, vec![("victim".to_string(), 1)]);
}

/// A node that skipped some inputs (exit code 3) lets the rest of the graph finish; the run then
/// fails naming it.
#[test]
fn a_node_that_skipped_inputs_lets_the_graph_finish_and_is_named() {
    let d = dir("partial");
    let g = graph(
        &[
            ("skipper", "on-failure", "exit 3"),
            ("worker", "never", "sleep 0.5; touch ${DIR}/finished"),
        ],
        &d,
    );
    let err = run(&g, "r6", None).unwrap_err();
    assert!(
        matches!(&err, LaunchError::Partial(nodes) if nodes == &["skipper".to_string()]),
        "{err}"
    );
    assert!(d.join("finished").exists(), "the other node was stopped");
}
