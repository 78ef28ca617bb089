//! Graph files: the default one loads; each kind of mistake gives one clear error that names
//! the file and, where it applies, the line and the node.

use stablehand_graph::{GraphError, Transport, load};
use std::collections::HashMap;

const GOOD: &str = r#"
graph: t
hosts: { gpu: {zenoh: "tcp/10.0.0.3:7447"} }
nodes:
  - id: ingest
    kind: ingest
    outputs:
      obs: { schema: observations, max_bytes: 1MiB, history: 1 }
  - id: world
    exec: /bin/true
    inputs:
      obs: { from: ingest/obs, queue: 3, policy: lossless, schema: observations }
    outputs:
      world: { schema: world_observations, max_bytes: 64KiB }
  - id: quality
    kind: quality
    host: gpu
    inputs:
      world: world/world
    outputs:
      q: { schema: quality, max_bytes: 4KiB }
"#;

fn vars() -> HashMap<String, String> {
    HashMap::new()
}

#[test]
fn a_good_graph_loads_with_transports_and_budget() {
    let g = load(GOOD, "good.yaml", &vars(), Some(1 << 30)).unwrap();
    assert_eq!(g.nodes.len(), 3);
    let local = g.edges.iter().find(|e| e.to_node == "world").unwrap();
    assert_eq!(
        local.transport,
        Transport::Iceoryx2 {
            service: "sh/t/ingest/obs".into()
        }
    );
    let remote = g.edges.iter().find(|e| e.to_node == "quality").unwrap();
    assert_eq!(
        remote.transport,
        Transport::Zenoh {
            key: "sh/t/world/world".into()
        }
    );
    // ingest/obs: 1 MiB × ((queue 3 + 1) + history 1 + one loan); world/world has no local
    // subscriber and no history: one loan of 64 KiB.
    assert_eq!(g.shm_budget()["local"], (1 << 20) * 6 + (64 << 10));
}

#[test]
fn the_default_graph_file_is_valid() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/infer.yaml")).unwrap();
    // Every variable has a default.
    let g = load(&text, "infer.yaml", &HashMap::new(), None).unwrap();
    // Eight pipeline nodes (the no-learning pipeline among them) and the recorder its `record:`
    // section adds.
    assert_eq!(g.nodes.len(), 9);
    assert!(g.nodes.iter().any(|n| n.id == "no_learning"));
    assert!(g.nodes.iter().any(|n| n.id == "record"));
    assert!(
        g.edges
            .iter()
            .all(|e| matches!(e.transport, Transport::Iceoryx2 { .. }))
    );
    let ingest = g.nodes.iter().find(|n| n.id == "ingest").unwrap();
    assert_eq!(ingest.args, ["--synth", "24", "--seed", "7"]);
    let v = HashMap::from([("CLIPS".to_string(), "3".to_string())]);
    let g = load(&text, "infer.yaml", &v, None).unwrap();
    assert_eq!(g.nodes[0].args[1], "3");
}

/// `graph/two-hosts.yaml` with capture at 10.77.0.1 and gpu at 10.77.0.2.
fn two_hosts() -> stablehand_graph::Graph {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/two-hosts.yaml")).unwrap();
    let v = HashMap::from([
        ("CAPTURE".to_string(), "10.77.0.1".to_string()),
        ("GPU".to_string(), "10.77.0.2".to_string()),
    ]);
    load(&text, "two-hosts.yaml", &v, None).unwrap()
}

/// The two-host graph: edges between hosts are Zenoh, inside a host iceoryx2; each node that
/// publishes across hosts listens on its own port, and consumers dial exactly those.
#[test]
fn the_two_host_graph_splits_its_edges_and_endpoints() {
    use stablehand_graph::wiring::{Link, Wiring};
    let g = two_hosts();
    for e in &g.edges {
        let host = |id: &str| g.nodes.iter().find(|n| n.id == id).unwrap().host.clone();
        let remote = host(&e.from_node) != host(&e.to_node);
        assert_eq!(
            remote,
            matches!(e.transport, Transport::Zenoh { .. }),
            "{e:?}"
        );
    }
    let world = Wiring::for_node(&g, "world", "r").unwrap();
    assert_eq!(world.zenoh.as_ref().unwrap().listen, ["tcp/10.77.0.1:7447"]);
    let out = &world.outputs[0];
    assert_eq!(out.shm.as_ref().unwrap().max_subscribers, 3); // slam, metrics, parquet
    assert_eq!(out.zenoh.as_ref().unwrap().subscribers, 2); // quality, sampler
    let sampler = Wiring::for_node(&g, "sampler", "r").unwrap();
    let z = sampler.zenoh.as_ref().unwrap();
    // quality and sampler both publish across hosts: ports 7457 and 7458.
    assert_eq!(z.listen, ["tcp/10.77.0.2:7458"]);
    assert_eq!(z.connect, ["tcp/10.77.0.1:7447"]);
    let by_name = |w: &Wiring, n: &str| w.inputs.iter().find(|i| i.name == n).unwrap().link.clone();
    assert!(matches!(by_name(&sampler, "world"), Link::Zenoh(_)));
    assert!(matches!(by_name(&sampler, "q"), Link::Shm(_)));
    let parquet = Wiring::for_node(&g, "parquet", "r").unwrap();
    let pz = parquet.zenoh.as_ref().unwrap();
    assert!(pz.listen.is_empty());
    assert_eq!(pz.connect, ["tcp/10.77.0.2:7457", "tcp/10.77.0.2:7458"]);
}

/// The two-host graph has Zenoh endpoints on both hosts and no replica set: its launchers start
/// again together (built-in nodes restart on failure), each fleet generation on Zenoh keys of
/// its own, with the launchers listening after their hosts' publishing nodes. A graph with a
/// host that has no endpoint does not restart across hosts.
#[test]
fn the_two_host_graph_restarts_together_on_keys_of_each_fleet_generation() {
    use stablehand_graph::spec::Restart;
    use stablehand_graph::wiring::{Wiring, launcher_endpoint};
    let g = two_hosts();
    assert!(g.coordinated());
    assert!(g.nodes.iter().all(|n| n.restart == Restart::OnFailure));
    // capture publishes across hosts from world alone (7447), gpu from quality and sampler.
    assert_eq!(
        launcher_endpoint(&g, "capture").as_deref(),
        Some("tcp/10.77.0.1:7448")
    );
    assert_eq!(
        launcher_endpoint(&g, "gpu").as_deref(),
        Some("tcp/10.77.0.2:7459")
    );
    assert_eq!(g.in_fleet_generation(0), g);
    let third = g.in_fleet_generation(3);
    for (e, f) in g.edges.iter().zip(&third.edges) {
        match (&e.transport, &f.transport) {
            (Transport::Zenoh { key: a }, Transport::Zenoh { key: b }) => {
                assert_eq!(*b, a.replacen("sh/two-hosts/", "sh/two-hosts/f3/", 1))
            }
            (a, b) => assert_eq!(a, b, "shared memory keeps its names"),
        }
    }
    // The nodes' wiring follows: the sampler of generation 3 reads world on generation 3's key.
    let sampler = Wiring::for_node(&third, "sampler", "r").unwrap();
    let world = sampler.inputs.iter().find(|i| i.name == "world").unwrap();
    let stablehand_graph::wiring::Link::Zenoh(z) = &world.link else {
        panic!("{world:?}")
    };
    assert_eq!(z.key, "sh/two-hosts/f3/world/world");
    // A host without an endpoint (`local`) leaves the graph uncoordinated.
    assert!(
        !load(GOOD, "good.yaml", &vars(), None)
            .unwrap()
            .coordinated()
    );
}

/// The fleet graph: the set's nodes run once per member host; world/world is dealt out on one
/// key per replica, the replicas' outputs come back on the node's key, merged, and every
/// consumer of them reports clips to the dealer.
#[test]
fn the_fleet_graph_deals_its_source_to_each_replica_and_merges_what_comes_back() {
    use stablehand_graph::wiring::{Link, Wiring};
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fleet.yaml")).unwrap();
    let v = HashMap::from([
        ("CAPTURE".to_string(), "10.78.0.1".to_string()),
        ("GPU1".to_string(), "10.78.0.2".to_string()),
        ("GPU2".to_string(), "10.78.0.3".to_string()),
    ]);
    let g = load(&text, "fleet.yaml", &v, None).unwrap();
    let mut ids: Vec<&str> = g.nodes.iter().map(|n| n.id.as_str()).collect();
    ids.sort();
    assert_eq!(
        ids,
        [
            "ingest",
            "metrics",
            "parquet",
            "quality@gpu1",
            "quality@gpu2",
            "sampler@gpu1",
            "sampler@gpu2",
            "slam",
            "world"
        ]
    );
    let set = &g.replica_sets[0];
    assert_eq!(
        (set.name.as_str(), &set.hosts[..]),
        ("workers", &["gpu1".to_string(), "gpu2".to_string()][..])
    );
    assert_eq!(set.source, ("world".to_string(), "world".to_string()));
    assert_eq!(set.outgoing.len(), 3); // parquet.q, metrics.stablehand, parquet.stablehand
    // Every host restarts its own nodes: the replicas (one that goes away has its clips dealt
    // to the others and comes back as a late member), and the capture host, whose only peers
    // are replicas (its dealer gone, they start again and rejoin the new one).
    for n in &g.nodes {
        assert_eq!(
            n.restart,
            stablehand_graph::spec::Restart::OnFailure,
            "{}",
            n.id
        );
    }

    let world = Wiring::for_node(&g, "world", "r").unwrap();
    let out = &world.outputs[0];
    assert_eq!(out.shm.as_ref().unwrap().max_subscribers, 3); // slam, metrics, parquet
    assert!(out.zenoh.is_none(), "no plain remote consumer");
    let d = out.dispatch.as_ref().unwrap();
    assert_eq!(
        (d.key.as_str(), d.subscribers),
        ("sh/fleet/world/world/r", 2)
    );
    assert_eq!(world.zenoh.as_ref().unwrap().listen, ["tcp/10.78.0.1:7447"]);

    let quality = Wiring::for_node(&g, "quality@gpu2", "r").unwrap();
    let Link::Zenoh(z) = &quality.inputs[0].link else {
        panic!("the dealt-out input is remote")
    };
    assert_eq!(z.key, "sh/fleet/world/world/r/1");
    assert_eq!(
        quality.inputs[0].dispatch.as_deref(),
        Some("sh/fleet/world/world/r")
    );
    assert_eq!(quality.outputs[0].replica, Some(1));
    let sampler = Wiring::for_node(&g, "sampler@gpu2", "r").unwrap();
    let q = sampler.inputs.iter().find(|i| i.name == "q").unwrap();
    let Link::Shm(c) = &q.link else {
        panic!("a replica's own nodes share memory")
    };
    assert!(
        c.service.ends_with("sh/fleet/quality@gpu2/q"),
        "{}",
        c.service
    );
    assert_eq!(
        sampler.outputs[0].zenoh.as_ref().unwrap().key,
        "sh/fleet/sampler/motion"
    );

    let parquet = Wiring::for_node(&g, "parquet", "r").unwrap();
    let motion = parquet
        .inputs
        .iter()
        .find(|i| i.name == "stablehand")
        .unwrap();
    assert_eq!(motion.from, "sampler/motion");
    assert_eq!(
        motion.merge.as_deref(),
        Some("sh/fleet/world/world/r/done/parquet/stablehand")
    );
    assert_eq!(
        parquet
            .inputs
            .iter()
            .filter(|i| i.name == "stablehand")
            .count(),
        1
    );
    let mut connect = parquet.zenoh.as_ref().unwrap().connect.clone();
    connect.sort();
    // Both replicas' quality and sampler, and the dealer (done reports).
    assert_eq!(
        connect,
        [
            "tcp/10.78.0.1:7447",
            "tcp/10.78.0.2:7457",
            "tcp/10.78.0.2:7458",
            "tcp/10.78.0.3:7467",
            "tcp/10.78.0.3:7468"
        ]
    );
}

/// `each:` in the evaluation graph: one sampler node per method, each told its method, every
/// metrics input resolved to one of them; a template without `{each}` in its id is refused at
/// its line.
#[test]
fn each_makes_one_node_per_item() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/eval.yaml")).unwrap();
    let g = load(&text, "eval.yaml", &vars(), None).unwrap();
    let methods = [
        "stablehand",
        "standard_fm",
        "scalar_q",
        "binary_q",
        "median_q",
        "oracle_q",
    ];
    for m in methods {
        let n = g.nodes.iter().find(|n| n.id == m).unwrap();
        let at = n.args.iter().position(|a| a == "--method").unwrap();
        assert_eq!(n.args[at + 1], m);
        assert!(
            g.edges
                .iter()
                .any(|e| e.from_node == m && e.to_node == "metrics")
        );
    }
    let samplers = g.nodes.iter().filter(|n| {
        n.program
            == stablehand_graph::spec::Program::BuiltIn(
                stablehand_graph::kinds::Kind::parse("sampler").unwrap(),
            )
    });
    assert_eq!(samplers.count(), methods.len());
    let bad = text.replace("id: \"{each}\"", "id: samplers");
    let GraphError::Invalid { line, why, .. } = load(&bad, "eval.yaml", &vars(), None).unwrap_err();
    assert!(why.contains("{each}"), "{why}");
    let want = bad
        .lines()
        .position(|l| l.contains("id: samplers"))
        .unwrap()
        + 1;
    assert_eq!(line, Some(want));
}

#[test]
fn a_replica_set_mistake_gives_one_clear_error() {
    let fleet =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fleet.yaml")).unwrap();
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            fleet.replace("replicas: [gpu1, gpu2]", "replicas: [gpu1, gpu9]"),
            vec!["replica set 'workers'", "'gpu9'", "not a declared host"],
        ),
        (
            fleet.replace("replicas: [gpu1, gpu2]", "replicas: [gpu1, gpu1]"),
            vec!["replica set 'workers'", "twice"],
        ),
        (
            fleet.replace("workers: { replicas:", "workers: { zenoh: \"tcp/1.2.3.4:1\", replicas:"),
            vec!["host 'workers'", "exactly one of"],
        ),
        (
            fleet.replace("q: { from: quality/q, queue: 4 }", "q: { from: quality/q, queue: 4 }\n      obs: { from: ingest/obs }"),
            vec!["replica set 'workers'", "2 streams", "ingest/obs", "world/world"],
        ),
        (
            fleet.replace("      world: { from: world/world, queue: 4 }\n    outputs:\n      q:", "      world: { from: world/world, queue: 4, policy: lossy }\n    outputs:\n      q:"),
            vec!["node 'quality@gpu1'", "lossless"],
        ),
        (
            fleet.replace("id: slam", "id: sl@m"),
            vec!["node 'sl@m'", "'@'"],
        ),
        (
            // Nothing outside reads the set's outputs: no clip could be known done.
            fleet
                .replace("      q: { from: quality/q, queue: 8 }\n", "")
                .replace("      stablehand: { from: sampler/motion, queue: 8 }\n", ""),
            vec!["replica set 'workers'", "nothing outside it reads"],
        ),
    ];
    assert_each_fails_naming(cases);
}

/// Each text fails to load with one line holding every one of its needles.
fn assert_each_fails_naming(cases: Vec<(String, Vec<&str>)>) {
    for (text, needles) in cases {
        let (msg, _) = err(&text);
        assert_eq!(msg.lines().count(), 1, "one line: {msg}");
        for n in needles {
            assert!(msg.contains(n), "expected '{n}' in: {msg}");
        }
    }
}

fn err(text: &str) -> (String, GraphError) {
    let e = load(text, "bad.yaml", &vars(), Some(64 << 20)).unwrap_err();
    (e.to_string(), e)
}

#[test]
fn each_mistake_gives_one_clear_error() {
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            GOOD.replace("    kind: quality\n", "    kind: quality\n  oops: [\n"),
            vec!["bad.yaml:"],
        ),
        (
            GOOD.replace("history: 1", "histroy: 1"),
            vec!["bad.yaml:", "histroy"],
        ),
        // Inside an input's long form: the key and the keys allowed, the value and the values
        // allowed (issue 33), not "did not match any variant".
        (
            GOOD.replace("queue: 3,", "queu: 3,"),
            vec![
                "bad.yaml:",
                "unknown field `queu`",
                "expected one of",
                "`queue`",
            ],
        ),
        (
            GOOD.replace("policy: lossless", "policy: losless"),
            vec!["bad.yaml:", "unknown variant `losless`", "`lossless`"],
        ),
        (
            GOOD.replace("id: world", "id: ingest"),
            vec!["node 'ingest'", "duplicate"],
        ),
        (
            GOOD.replace("id: quality", "id: qual/ity"),
            vec!["qual/ity", "no '/'"],
        ),
        (
            GOOD.replace("from: ingest/obs", "from: ingest"),
            vec!["node 'world'", "node/output"],
        ),
        (
            GOOD.replace("from: ingest/obs", "from: nowhere/obs"),
            vec!["node 'world'", "no node 'nowhere'"],
        ),
        (
            GOOD.replace("from: ingest/obs", "from: ingest/frames"),
            vec!["node 'world'", "no output 'frames'", "obs"],
        ),
        (
            GOOD.replace("    exec: /bin/true\n", ""),
            vec!["node 'world'", "exactly one of"],
        ),
        (
            GOOD.replace("host: gpu", "host: tpu"),
            vec!["node 'quality'", "unknown host 'tpu'"],
        ),
        (
            GOOD.replace("schema: quality,", "schema: qualty,"),
            vec!["node 'quality'", "unknown schema 'qualty'"],
        ),
        (
            GOOD.replace(
                "policy: lossless, schema: observations",
                "policy: lossless, schema: motion",
            ),
            vec!["node 'world'", "expects schema 'motion'"],
        ),
        (
            GOOD.replace("max_bytes: 4KiB", "max_bytes: 4 furlongs"),
            vec!["bad.yaml:", "invalid size"],
        ),
        (
            GOOD.replace("max_bytes: 1MiB", "max_bytes: 1GiB"),
            vec!["host 'local'", "shared memory"],
        ),
        (
            format!("{GOOD}record: {{ path: x.mcap, topics: [ingest/nope] }}\n"),
            vec!["record", "ingest/nope"],
        ),
        (
            GOOD.replace("kind: ingest", "kind: ${SOURCE}"),
            vec!["bad.yaml:6", "SOURCE", "--set"],
        ),
        (
            GOOD.replace("kind: quality", "kind: qualty"),
            vec![
                "bad.yaml:",
                "node 'quality'",
                "unknown built-in node kind 'qualty'",
                "sampler",
            ],
        ),
        (
            GOOD.replace("queue: 3", "queue: 0"),
            vec!["node 'world'", "queue"],
        ),
        (
            GOOD.replace(
                "    exec: /bin/true
",
                "    exec: /bin/true
    restart: on-failure
",
            ),
            vec!["node 'world'", "restart", "one-host"],
        ),
        (
            format!("{GOOD}auth: {{ user: \"a:b\", password_file: p, dictionary_file: d }}\n"),
            vec!["auth", "user"],
        ),
        (
            format!("{GOOD}auth: {{ user: a, password: hunter2, dictionary_file: d }}\n"),
            vec!["password"],
        ),
        (
            format!(
                "{GOOD}auth: {{ user: a, password_file: p, dictionary_file: d, users: [b, c] }}\n"
            ),
            vec!["auth", "\"a\"", "users", "lock"],
        ),
        (
            format!("{GOOD}tls: {{ ca: ca.pem, certificate: node.pem, key: node.key }}\n"),
            vec!["tls", "gpu", "tcp/10.0.0.3:7447", "tls/ADDRESS:PORT"],
        ),
        (
            GOOD.replace("tcp/10.0.0.3", "tls/10.0.0.3"),
            vec!["gpu", "TLS endpoint", "no `tls:`"],
        ),
        (
            format!(
                "{}tls: {{ ca: ca.pem, certificate: \"\", key: node.key }}\n",
                GOOD.replace("tcp/10.0.0.3", "tls/10.0.0.3")
            ),
            vec!["tls", "certificate", "must name a file"],
        ),
        (
            GOOD.replace(
                "    exec: /bin/true\n",
                "    exec: /bin/true\n    memory: 1000\n",
            ),
            vec!["node 'world'", "memory", "below 1 MiB"],
        ),
    ];
    assert!(cases.len() >= 10);
    assert_each_fails_naming(cases);
}

#[test]
fn semantic_errors_point_at_the_node_line() {
    let text = GOOD.replace("host: gpu", "host: tpu");
    let GraphError::Invalid { line, .. } = load(&text, "bad.yaml", &vars(), None).unwrap_err();
    let expected = text
        .lines()
        .position(|l| l.contains("id: quality"))
        .unwrap()
        + 1;
    assert_eq!(line, Some(expected));
}

#[test]
fn yaml_merge_keys_reuse_a_node_block() {
    let text = r#"
graph: t
nodes:
  - id: ingest
    kind: ingest
    outputs:
      obs: { schema: observations, max_bytes: 1MiB }
  - &consumer
    id: a
    exec: /bin/true
    args: ["--which", "a"]
    inputs:
      obs: { from: ingest/obs, queue: 5 }
  - <<: *consumer
    id: b
    args: ["--which", "b"]
"#;
    let g = load(text, "merge.yaml", &vars(), None).unwrap();
    let b = g.nodes.iter().find(|n| n.id == "b").unwrap();
    assert_eq!(b.args, ["--which", "b"]);
    assert_eq!((b.inputs.len(), b.inputs[0].queue), (1, 5));
    assert_eq!(g.edges.len(), 2);
}
