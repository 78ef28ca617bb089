//! Whole graphs through the real launcher: an external Python node (eclipse-zenoh + pyarrow)
//! replacing the quality network, and the two-host graph split across two Linux network
//! namespaces joined by a veth pair, Zenoh shared memory off, bytes counted on the link.

use crate::bounded::{Bounded, Start, Started, finish_all};
use stablehand_data::parquet_out::read_clip;
use stablehand_graph::netns::Link;
use stablehand_schemas::rows::HandFrame;
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

pub(crate) fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sh-pipe-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Every Parquet row's quality equals its detection flag: the stream the binary-mask node
/// published reached the writer intact.
fn assert_quality_is_detection(dir: &Path, clips: usize) {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), clips, "{files:?}");
    let mut detected = 0;
    for f in files {
        let rows = read_clip(&f).unwrap();
        assert_eq!(rows.len(), 2 * 150);
        for r in rows {
            let want = if r.detected { 1.0 } else { 0.0 };
            assert_eq!((r.quality_wrist, r.quality_fingers), (want, want), "{r:?}");
            detected += usize::from(r.detected);
        }
    }
    assert!(detected > 0);
}

/// ingest (with `ingest_args`) → world (with `world_args`) → SLAM projection → metrics and the
/// Parquet writer into `out`, as graph `name` written under `dir`; run to success, the
/// baseline's scores returned.
fn run_baseline_graph(
    dir: &Path,
    name: &str,
    ingest_args: &str,
    world_args: &str,
    out: &Path,
) -> serde_json::Value {
    run_baseline_graph_with(dir, name, ingest_args, world_args, out, &[]);
    slam_scores(out)
}

/// A method has one name in metrics, the report and the Parquet dataset: a metrics input named
/// unlike the method its rows carry is one error naming both, not a report under another name.
#[test]
fn a_metrics_input_named_unlike_its_method_is_one_clear_error() {
    let d = scratch("method-name");
    let graph = d.join("g.yaml");
    std::fs::write(
        &graph,
        format!(
            r#"graph: method-name
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "1"]
    outputs: {{ obs: {{ schema: observations, max_bytes: 4MiB }} }}
  - id: world
    kind: world
    inputs: {{ obs: ingest/obs }}
    outputs: {{ world: {{ schema: world_observations, max_bytes: 2MiB }} }}
  - id: slam
    kind: baseline
    inputs: {{ world: world/world }}
    outputs: {{ motion: {{ schema: motion, max_bytes: 4MiB }} }}
  - id: metrics
    kind: metrics
    args: ["--out", "{}"]
    inputs: {{ world: world/world, baseline: slam/motion }}
"#,
            d.join("out").display()
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .arg("run")
        .arg(&graph)
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{log}");
    assert!(
        log.contains("input 'baseline' carries the motion of method 'slam_projection'"),
        "{log}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// [`run_baseline_graph`] with extra `stablehand run` arguments (e.g. `--shard K/N`).
fn run_baseline_graph_with(
    dir: &Path,
    name: &str,
    ingest_args: &str,
    world_args: &str,
    out: &Path,
    run_args: &[&str],
) {
    let graph = dir.join(format!("{name}.yaml"));
    std::fs::write(
        &graph,
        format!(
            r#"graph: {name}
nodes:
  - id: ingest
    kind: ingest
    args: [{ingest_args}]
    outputs: {{ obs: {{ schema: observations, max_bytes: 4MiB }} }}
  - id: world
    kind: world
    args: [{world_args}]
    inputs: {{ obs: ingest/obs }}
    outputs: {{ world: {{ schema: world_observations, max_bytes: 2MiB }} }}
  - id: slam
    kind: baseline
    args: ["--fill", "hold"]
    inputs: {{ world: world/world }}
    outputs: {{ motion: {{ schema: motion, max_bytes: 4MiB }} }}
  - id: metrics
    kind: metrics
    args: ["--out", "{out}"]
    inputs: {{ world: world/world, slam_projection: slam/motion }}
  - id: parquet
    kind: parquet
    args: ["--out", "{out}/dataset"]
    inputs: {{ world: world/world, slam_projection: slam/motion }}
"#,
            out = out.display()
        ),
    )
    .unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .arg("run")
        .arg(&graph)
        .args(run_args)
        .finish()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

/// The Parquet files under `dir/dataset`, by relative path, with their bytes.
fn dataset_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let root = dir.join("dataset");
    let mut out = std::collections::BTreeMap::new();
    for method in std::fs::read_dir(&root).unwrap() {
        let method = method.unwrap().path();
        for f in std::fs::read_dir(&method).unwrap() {
            let f = f.unwrap().path();
            let rel = f.strip_prefix(&root).unwrap().display().to_string();
            out.insert(rel, std::fs::read(&f).unwrap());
        }
    }
    out
}

#[test]
fn shards_run_together_give_exactly_the_unsharded_dataset() {
    let d = scratch("shards");
    let (whole, sharded) = (d.join("whole"), d.join("sharded"));
    let ingest = r#""--synth", "7", "--seed", "31""#;
    run_baseline_graph_with(&d, "whole", ingest, "", &whole, &[]);
    let n = 3;
    let status = |args: &[&str]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_stablehand"));
        cmd.args(["dataset", "status"])
            .arg(sharded.join("dataset"))
            .args(["--synth", "7", "--seed", "31", "--json"])
            .args(args);
        let out = cmd.finish().unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (
            out.status.success(),
            v["methods"]["slam_projection"].clone(),
        )
    };
    for k in 0..n {
        let shard = format!("{k}/{n}");
        run_baseline_graph_with(&d, "sharded", ingest, "", &sharded, &["--shard", &shard]);
        // After shards 0..k: those shards are complete, the corpus is not (until the last).
        let (ok, mine) = status(&["--shard", &shard]);
        assert!(
            ok && mine["missing"] == serde_json::json!([]),
            "shard {shard}: {mine}"
        );
        let (ok, all) = status(&[]);
        assert_eq!(ok, k == n - 1, "corpus after shard {shard}: {all}");
        assert_eq!(all["total"], 7);
    }
    let (a, b) = (dataset_files(&whole), dataset_files(&sharded));
    assert_eq!(
        a.len(),
        7,
        "one file per clip of the method: {:?}",
        a.keys()
    );
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "the shards together wrote other clips"
    );
    // Row for row the same motion; only the run id (one per run) differs.
    let rows = |dir: &Path, name: &str| {
        let mut r = read_clip(&dir.join("dataset").join(name)).unwrap();
        r.iter_mut().for_each(|f| f.run_id.clear());
        r
    };
    for name in a.keys() {
        assert!(
            rows(&whole, name) == rows(&sharded, name),
            "{name}: rows differ"
        );
    }
    // Each shard scored its own clips, in its own directory; together, every clip once.
    let mut scored = 0;
    for k in 0..n {
        let m = sharded.join(format!("shards/{k}-of-{n}/metrics.json"));
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&m).unwrap()).unwrap();
        scored += m["methods"]["slam_projection"]["clips"].as_u64().unwrap();
    }
    let whole_clips = slam_scores(&whole)["clips"].as_u64().unwrap();
    assert_eq!((scored, whole_clips), (7, 7));
    // A rerun of a shard computes nothing new (its clips are already written).
    run_baseline_graph_with(&d, "sharded", ingest, "", &sharded, &["--shard", "1/3"]);
    assert_eq!(dataset_files(&sharded).len(), 7);
    let bad = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args([
            "run",
            d.join("sharded.yaml").to_str().unwrap(),
            "--shard",
            "3/3",
        ])
        .finish()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("3/3"));
    std::fs::remove_dir_all(d).unwrap();
}

/// The SLAM-projection row of `dir/metrics.json`.
fn slam_scores(dir: &Path) -> serde_json::Value {
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    m["methods"]["slam_projection"].clone()
}

/// Every Parquet row's quality is a network's q̂: in [0, 1], exactly 0 where the hand is
/// undetected (δ overrides), and strictly between 0 and 1 on some detected frames.
fn assert_quality_is_the_networks(dir: &Path, clips: usize) {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), clips, "{files:?}");
    let mut graded = 0;
    for r in files.iter().flat_map(|f| read_clip(f).unwrap()) {
        for q in [r.quality_wrist, r.quality_fingers] {
            assert!((0.0..=1.0).contains(&q), "{r:?}");
            assert!(r.detected || q == 0.0, "{r:?}");
            graded += usize::from(r.detected && q > 0.0 && q < 1.0);
        }
    }
    assert!(graded > 0);
}

#[test]
fn a_python_node_replaces_the_quality_network() {
    let d = scratch("python");
    let (main, py) = (free_port(), free_port());
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/examples/python-quality.yaml", "--set"])
        .arg(format!("OUT={}", d.display()))
        .args(["--set", &format!("MAIN_PORT={main}")])
        .args(["--set", &format!("PY_PORT={py}")])
        .args(["--set", "CLIPS=3"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("[pyquality] pyquality: published quality for 450 frame(s)"),
        "{log}"
    );
    assert_quality_is_detection(&d.join("slam_projection"), 3);
    std::fs::remove_dir_all(d).unwrap();
}

/// The SDK as a user installs it (`pip install ./graph/python`, here a copy of it into a target
/// directory, so the checkout stays clean) runs the Python example node: the package, not the
/// source tree on PYTHONPATH, joins the graph.
#[test]
fn the_pip_installed_sdk_runs_the_python_node() {
    let d = scratch("pip-sdk");
    let src = d.join("python");
    std::fs::create_dir_all(src.join("stablehand_node")).unwrap();
    let sdk = Path::new(ROOT).join("graph/python");
    for f in ["pyproject.toml", "stablehand_node/__init__.py"] {
        std::fs::copy(sdk.join(f), src.join(f)).unwrap();
    }
    let site = d.join("site");
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "--no-deps", "--target"])
        .arg(&site)
        .arg(&src)
        .finish()
        .unwrap();
    assert!(
        pip.status.success(),
        "{}",
        String::from_utf8_lossy(&pip.stderr)
    );
    assert!(site.join("stablehand_node/__init__.py").exists());
    let (main, py) = (free_port(), free_port());
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/examples/python-quality.yaml", "--set"])
        .arg(format!("OUT={}", d.join("out").display()))
        .args(["--set", &format!("SDK={}", site.display())])
        .args(["--set", &format!("MAIN_PORT={main}")])
        .args(["--set", &format!("PY_PORT={py}")])
        .args(["--set", "CLIPS=2"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("published quality for 300 frame(s)"), "{log}");
    std::fs::remove_dir_all(d).unwrap();
}

/// Wait for the two hosts' launchers; both must succeed (their logs otherwise).
fn both_succeed(capture: Started, gpu: Started) {
    let [c, g]: [std::process::Output; 2] = finish_all([capture, gpu]).try_into().unwrap();
    let (cl, gl) = (
        String::from_utf8_lossy(&c.stderr),
        String::from_utf8_lossy(&g.stderr),
    );
    assert!(
        c.status.success() && g.status.success(),
        "capture:\n{cl}\ngpu:\n{gl}"
    );
}

#[test]
fn the_two_host_graph_runs_across_network_namespaces() {
    // Needs root and iproute2 (CI has both); fails loudly rather than passing silently.
    let link = Link::between_new_namespaces(&format!("sh{}", std::process::id())).unwrap();
    let d = scratch("two-hosts");
    let launcher = |host: &str, end: usize| {
        link.command(end, env!("CARGO_BIN_EXE_stablehand"))
            .current_dir(ROOT)
            .args(["run", "graph/two-hosts.yaml", "--host", host])
            .args(["--set", &format!("CAPTURE={}", link.ends[0].addr)])
            .args(["--set", &format!("GPU={}", link.ends[1].addr)])
            .args(["--set", &format!("OUT={}", d.display())])
            .args(["--set", "CLIPS=3"])
            .stderr(std::process::Stdio::piped())
            .start()
    };
    let before = [link.rx_bytes(0), link.rx_bytes(1)];
    let (capture, gpu) = (launcher("capture", 0), launcher("gpu", 1));
    both_succeed(capture, gpu);
    // The quality stream was computed on the gpu host (the network on the embedded weights) and
    // written on the capture host; the method's motion came back across the link too.
    assert_quality_is_the_networks(&d.join("dataset/slam_projection"), 3);
    assert_eq!(
        std::fs::read_dir(d.join("dataset/stablehand"))
            .unwrap()
            .count(),
        3
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap()).unwrap();
    assert!(
        m["methods"]["slam_projection"]["w_mpjpe_mm"]
            .as_f64()
            .is_some()
    );
    // World observations (3 clips × 150 frames × 225 floats) went to two gpu nodes: over 800 kB
    // must have crossed the veth into the gpu namespace; quality came back the other way.
    let into_gpu = link.rx_bytes(1) - before[1];
    let into_capture = link.rx_bytes(0) - before[0];
    eprintln!("veth: {into_gpu} bytes into the gpu namespace, {into_capture} back");
    assert!(
        into_gpu > 800_000,
        "only {into_gpu} bytes reached the gpu namespace"
    );
    assert!(into_capture > 10_000, "only {into_capture} bytes came back");
    std::fs::remove_dir_all(d).unwrap();
}

/// Malformed clip files among good ones, through the whole default graph: each is reported with
/// its file and field and skipped, the good clips are all scored and written, and the run exits
/// non-zero naming the node that skipped them.
#[test]
fn malformed_clips_are_reported_and_skipped_and_the_rest_goes_on() {
    use stablehand_data::ClipFile;
    use stablehand_data::array::{Array, Dtype};
    let d = scratch("malformed");
    let clips = d.join("clips");
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["synth", "--clips", "3", "--seed", "5", "--out"])
        .arg(&clips)
        .finish()
        .unwrap();
    assert!(out.status.success());
    let good: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> = std::fs::read_dir(&clips)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "npz"))
            .collect();
        v.sort();
        v
    };
    let base = ClipFile::read(&good[0]).unwrap();
    let t = base.frames();
    let bad = |name: &str, edit: &dyn Fn(&mut stablehand_data::npz::Npz)| {
        let mut z = base.to_npz();
        edit(&mut z);
        z.insert("clip_id", Array::string(name));
        z.write(&clips.join(format!("{name}.npz"))).unwrap();
    };
    bad("bad-nan", &|z| {
        let mut v = base.obs_cam.iter().flatten().copied().collect::<Vec<_>>();
        v[7] = f64::NAN;
        z.insert("obs_cam", Array::f64(&[t, 108], v));
    });
    bad("bad-shape", &|z| {
        z.insert("cam_est", Array::f64(&[t, 7], vec![0.0; t * 7]));
    });
    bad("bad-missing", &|z| {
        z.arrays.remove("detected");
    });
    bad("bad-version", &|z| {
        z.insert("version", Array::num(&[], Dtype::I64, vec![99.0]));
    });
    let bytes = std::fs::read(&good[1]).unwrap();
    std::fs::write(clips.join("bad-truncated.npz"), &bytes[..bytes.len() / 2]).unwrap();
    // Issue 32: what the file reader accepts but no clip may be. A value the stream contract
    // refuses (a confidence of 5: a node failure downstream before), an id with a newline (it
    // broke the poison list), two ids that make one file name, an id used twice, no frames;
    // and files that are no files: a FIFO (it blocked the reader) and a link to an endless
    // device (it filled memory).
    let file = |name: &str, c: &ClipFile| {
        c.to_npz()
            .write(&clips.join(format!("{name}.npz")))
            .unwrap()
    };
    let with = |id: &str, edit: &dyn Fn(&mut ClipFile)| {
        let mut c = ClipFile {
            clip_id: id.into(),
            ..base.clone()
        };
        edit(&mut c);
        c
    };
    file(
        "bad-confidence",
        &with("bad-confidence", &|c| c.confidence[3][0] = 5.0),
    );
    file("bad-newline", &with("evil\nsynth-5-00001", &|_| {}));
    file("bad-collide-1", &with("pair/x", &|_| {}));
    file("bad-collide-2", &with("pair_x", &|_| {}));
    file("bad-twice", &with("pair/x", &|_| {}));
    file(
        "bad-empty",
        &with("bad-empty", &|c| {
            c.gt_state.clear();
            c.gt_valid.clear();
            c.obs_cam.clear();
            c.detected.clear();
            c.confidence.clear();
            c.cam_gt.clear();
            c.cam_est.clear();
            c.in_view.clear();
            c.occluded.clear();
            c.locked.clear();
            c.flipped.clear();
        }),
    );
    let fifo = clips.join("bad-fifo.npz");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    std::os::unix::fs::symlink("/dev/zero", clips.join("bad-endless.npz")).unwrap();

    let graph = d.join("g.yaml");
    let text = std::fs::read_to_string(format!("{ROOT}/graph/infer.yaml"))
        .unwrap()
        .replace(
            r#"args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-7}"]"#,
            r#"args: ["--clips", "${CLIPS}"]"#,
        );
    std::fs::write(&graph, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .arg("run")
        .arg(&graph)
        .args(["--set", &format!("CLIPS={}", clips.display())])
        .args(["--set", &format!("OUT={}", d.join("out").display())])
        .args(["--set", "WEIGHTS=none"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{log}");
    assert!(log.contains("node(s) ingest skipped some clips"), "{log}");
    for (file, field) in [
        ("bad-nan.npz", "obs_cam"),
        ("bad-shape.npz", "cam_est"),
        ("bad-missing.npz", "detected"),
        ("bad-version.npz", "version"),
        ("bad-truncated.npz", ""),
        ("bad-confidence", "confidence"),
        ("evil\\nsynth-5-00001", "control character"),
        ("pair_x", "share its output file"),
        ("pair/x", "comes twice"),
        ("bad-empty", "no frames"),
        ("bad-fifo.npz", "FIFO"),
        ("bad-endless.npz", "character device"),
    ] {
        let line = log
            .lines()
            .find(|l| l.contains("skipping") && l.contains(file) && l.contains(field))
            .unwrap_or_else(|| panic!("no report for {file} naming {field}:\n{log}"));
        assert!(line.contains(field), "{line}");
    }
    // Nothing was a node failure: no restart.
    assert!(!log.contains("starting the graph again"), "{log}");
    // Every good clip went all the way through, and the first of the two colliding ids.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/metrics.json")).unwrap())
            .unwrap();
    assert_eq!(m["methods"]["slam_projection"]["clips"], 4);
    let mut written: Vec<String> = std::fs::read_dir(d.join("out/dataset/slam_projection"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    written.sort();
    assert_eq!(written.len(), 4, "{written:?}");
    assert!(
        written.contains(&"pair_x.parquet".to_string()),
        "{written:?}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// `graph/train.yaml` fits both networks from the streams and writes checkpoints that the
/// default graph then runs: the method gets scores of its own.
#[test]
fn the_train_graph_writes_weights_the_infer_graph_runs() {
    let d = scratch("train-graph");
    let w = d.join("weights");
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/train.yaml", "--set"])
        .arg(format!("OUT={}", w.display()))
        .args([
            "--set",
            "CLIPS=3",
            "--set",
            "QN_STEPS=3",
            "--set",
            "DIT_STEPS=4",
        ])
        .args(["--set", "BATCH=2", "--set", "WINDOW=16"])
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.join("dit/train_state.json")).unwrap())
            .unwrap();
    assert_eq!(state["step"], 4);
    // The default graph on two clips with these weights, into `out`.
    let run_demo = |out: &Path| {
        let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
            .args(["demo", "--clips", "2", "--steps", "2", "--out"])
            .arg(out)
            .arg("--weights")
            .arg(&w)
            .finish()
            .unwrap();
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
    };
    let demo = d.join("demo");
    run_demo(&demo);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(demo.join("metrics.json")).unwrap()).unwrap();
    assert!(
        m["methods"]["stablehand"]["w_mpjpe_mm"].as_f64().is_some(),
        "{m}"
    );
    assert_eq!(
        std::fs::read_dir(demo.join("dataset/stablehand"))
            .unwrap()
            .count(),
        2
    );

    // graph/calibrate.yaml: the sweep is k·σ̂_W of these weights, the choice is its lowest
    // W-MPJPE (tolerance 0 here), and the quality node then uses it: q = exp(−ê/(kσ̂)) = q̂^(1/k)
    // on the wrists of the same clips, fingers unchanged.
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/calibrate.yaml", "--set"])
        .arg(format!("WEIGHTS={}", w.display()))
        .args([
            "--set",
            "CLIPS=2",
            "--set",
            "SCALES=3,4",
            "--set",
            "STEPS=2",
        ])
        .args(["--set", "SEED=8", "--set", "TOLERANCE=0"])
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(w.join("calibration.json")).unwrap())
            .unwrap();
    let sigma_hat = state["sigma"]["wrist_mm"].as_f64().unwrap();
    let sweep = cal["sweep"].as_array().unwrap();
    assert_eq!(sweep.len(), 2, "{cal}");
    for (p, k) in sweep.iter().zip([3.0, 4.0]) {
        assert_eq!(p["wrist_scale"], k);
        assert!((p["sigma_wrist_mm"].as_f64().unwrap() - k * sigma_hat).abs() < 1e-9);
    }
    let w_of = |p: &serde_json::Value| p["w_mpjpe_mm"].as_f64().unwrap();
    let best = if w_of(&sweep[1]) < w_of(&sweep[0]) {
        4.0
    } else {
        3.0
    };
    assert_eq!(cal["wrist_scale"], best, "{cal}");
    assert!((cal["sigma"]["wrist_mm"].as_f64().unwrap() - best * sigma_hat).abs() < 1e-9);
    assert_eq!(cal["sigma"]["fingers_mm"], state["sigma"]["fingers_mm"]);

    let calibrated = d.join("demo-calibrated");
    run_demo(&calibrated);
    let rows = |dir: &Path| -> Vec<_> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir.join("dataset/stablehand"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        files.iter().flat_map(|f| read_clip(f).unwrap()).collect()
    };
    let (before, after) = (rows(&demo), rows(&calibrated));
    assert_eq!(before.len(), after.len());
    let mut graded = 0;
    for (b, a) in before.iter().zip(&after) {
        assert_eq!(
            (&b.clip_id, b.frame, &b.hand),
            (&a.clip_id, a.frame, &a.hand)
        );
        let want = f64::from(b.quality_wrist).powf(1.0 / best) as f32;
        assert!((a.quality_wrist - want).abs() < 1e-5, "{b:?} → {a:?}");
        assert_eq!(a.quality_fingers, b.quality_fingers);
        graded += usize::from(b.quality_wrist > 0.0 && b.quality_wrist < 1.0);
    }
    assert!(graded > 0);
    std::fs::remove_dir_all(d).unwrap();
}

/// The default graph's MCAP recording opens in the Python `mcap` package and pyarrow (Arrow
/// channels in the proposed layout, Foxglove pose channels as JSON), and replaying its
/// observations through `ingest --mcap` scores the baseline exactly as the recorded run did.
#[test]
fn a_recorded_run_reads_in_python_and_replays_to_the_same_scores() {
    let d = scratch("record");
    let demo = d.join("demo");
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["demo", "--clips", "3", "--out"])
        .arg(&demo)
        .args(["--weights", "none"])
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec = demo.join("run.mcap");
    let out = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/python/read_recording.py"
        ))
        .arg(&rec)
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (topic, stream) in [
        ("ingest/obs", "observations"),
        ("quality/q", "quality"),
        ("slam/motion", "motion"),
    ] {
        assert_eq!(c[topic]["message_encoding"], "arrow", "{c}");
        assert_eq!(c[topic]["stream"], stream, "{c}");
        assert_eq!(c[topic]["rows"], 450, "{topic}: 3 clips × 150 frames");
    }
    for (topic, poses) in [("slam/motion/wrists", 2), ("slam/motion/joints", 32)] {
        assert_eq!(c[topic]["schema"], "foxglove.PosesInFrame", "{c}");
        assert_eq!(c[topic]["schema_encoding"], "jsonschema");
        assert_eq!(c[topic]["messages"], 450, "one per frame");
        assert_eq!(c[topic]["first_poses"], poses);
    }

    let replayed = d.join("replayed");
    let b = run_baseline_graph(
        &d,
        "replay",
        &format!(r#""--mcap", "{}""#, rec.display()),
        "",
        &replayed,
    );
    let a = slam_scores(&demo);

    assert!(a["w_mpjpe_mm"].as_f64().is_some(), "{a}");
    for k in [
        "pa_mpjpe_mm",
        "w_mpjpe_mm",
        "wa_mpjpe_mm",
        "accel_err_m_s2",
        "mrrpe_mm",
    ] {
        assert_eq!(a[k], b[k], "{k}: recorded run vs replay");
    }
    std::fs::remove_dir_all(d).unwrap();
}

/// The canonical gravity frame is a rigid change of world applied to cameras and GT alike: every
/// metric of the baseline is unchanged, and the dataset, written back in the source's world, too.
#[test]
fn the_canonical_frame_leaves_every_metric_and_the_dataset_unchanged() {
    let d = scratch("canonical");
    let run = |name: &str, world_args: &str| -> (serde_json::Value, PathBuf) {
        let out = d.join(name);
        let scores = run_baseline_graph(
            &d,
            name,
            r#""--synth", "2", "--seed", "3""#,
            world_args,
            &out,
        );
        (scores, out)
    };
    let (plain, plain_dir) = run("plain", "");
    let (canon, canon_dir) = run("canon", r#""--gravity", "0,0,-1""#);
    for k in [
        "pa_mpjpe_mm",
        "w_mpjpe_mm",
        "wa_mpjpe_mm",
        "accel_err_m_s2",
        "mrrpe_mm",
    ] {
        let (a, b) = (plain[k].as_f64().unwrap(), canon[k].as_f64().unwrap());
        assert!((a - b).abs() < 1e-3 * a.abs().max(1.0), "{k}: {a} vs {b}");
    }
    let wrists = |dir: &Path| -> Vec<[f32; 3]> {
        let f = std::fs::read_dir(dir.join("dataset/slam_projection"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .min()
            .unwrap();
        read_clip(&f).unwrap().iter().map(|r| r.wrist_m).collect()
    };
    // The dataset is written back in the source's world: the same wrists either way.
    let (a, b) = (wrists(&plain_dir), wrists(&canon_dir));
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (0..3).map(|i| (x[i] - y[i]).powi(2)).sum::<f32>().sqrt())
        .fold(0f32, f32::max);
    assert!(
        worst < 1e-4,
        "the dataset moved with the canonical frame by {worst} m"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// A clip file moved by x ↦ A·x + b (an axis change and a yaw and an offset): cameras and GT
/// move, the camera-frame proposals do not.
fn moved(
    c: &stablehand_data::ClipFile,
    a: &nalgebra::Matrix3<f64>,
    b: &nalgebra::Vector3<f64>,
) -> stablehand_data::ClipFile {
    let v = |x: &[f64]| nalgebra::Vector3::new(x[0], x[1], x[2]);
    let put = |dst: &mut [f64], x: nalgebra::Vector3<f64>| dst.copy_from_slice(x.as_slice());
    let mut m = c.clone();
    for cams in [&mut m.cam_gt, &mut m.cam_est] {
        for g in cams.iter_mut() {
            let (c0, c1, ce) = (v(&g[0..3]), v(&g[3..6]), v(&g[6..9]));
            put(&mut g[0..3], a * c0);
            put(&mut g[3..6], a * c1);
            put(&mut g[6..9], a * ce + b);
        }
    }
    for s in m.gt_state.iter_mut() {
        for h in 0..2 {
            let o = 54 * h;
            let (p, c0, c1) = (v(&s[o..o + 3]), v(&s[o + 3..o + 6]), v(&s[o + 6..o + 9]));
            put(&mut s[o..o + 3], a * p + b);
            put(&mut s[o + 3..o + 6], a * c0);
            put(&mut s[o + 6..o + 9], a * c1);
        }
    }
    m
}

/// The issue's property test: a clip re-expressed in another world (z-up → y-up, a yaw, an
/// offset), with its gravity declared accordingly, gives the same motion moved by the same
/// transform, for the method and the baseline alike — the pipeline runs in each clip's
/// canonical frame and writes the dataset back in the source's.
#[test]
fn outputs_move_with_the_input_world_under_any_axis_change_yaw_and_offset() {
    use nalgebra::{Matrix3, Rotation3, Vector3};
    let d = scratch("equivariance");
    let (src, dst) = (d.join("src"), d.join("dst"));
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args([
            "synth", "--clips", "2", "--seed", "23", "--frames", "90", "--out",
        ])
        .arg(&src)
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let z_to_y = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    let a = *Rotation3::from_axis_angle(&Vector3::y_axis(), 0.65).matrix() * z_to_y;
    let b = Vector3::new(3.0, -1.2, 7.0);
    std::fs::create_dir_all(&dst).unwrap();
    for f in std::fs::read_dir(&src).unwrap() {
        let f = f.unwrap().path();
        if f.extension().is_some_and(|e| e == "npz") {
            let c = stablehand_data::ClipFile::read(&f).unwrap();
            moved(&c, &a, &b)
                .write(&dst.join(f.file_name().unwrap()))
                .unwrap();
        }
    }
    let g = a * Vector3::new(0.0, 0.0, -1.0);
    let run = |clips: &Path, gravity: &Vector3<f64>, out: &Path| {
        let graph = out.with_extension("yaml");
        std::fs::write(
            &graph,
            format!(
                r#"graph: equivariance
nodes:
  - id: ingest
    kind: ingest
    args: ["--clips", "{clips}"]
    outputs: {{ obs: {{ schema: observations, max_bytes: 4MiB }} }}
  - id: world
    kind: world
    args: ["--gravity", "{gx},{gy},{gz}"]
    inputs: {{ obs: ingest/obs }}
    outputs: {{ world: {{ schema: world_observations, max_bytes: 2MiB }} }}
  - id: quality
    kind: quality
    args: ["--weights", "{root}/data/weights/small"]
    inputs: {{ world: world/world }}
    outputs: {{ q: {{ schema: quality, max_bytes: 256KiB }} }}
  - id: sampler
    kind: sampler
    args: ["--weights", "{root}/data/weights/small"]
    inputs: {{ world: world/world, q: quality/q }}
    outputs: {{ motion: {{ schema: motion, max_bytes: 4MiB }} }}
  - id: slam
    kind: baseline
    args: ["--fill", "interp"]
    inputs: {{ world: world/world }}
    outputs: {{ motion: {{ schema: motion, max_bytes: 4MiB }} }}
  - id: parquet
    kind: parquet
    args: ["--out", "{out}"]
    inputs: {{ world: world/world, stablehand: sampler/motion, slam: slam/motion }}
"#,
                clips = clips.display(),
                gx = gravity.x,
                gy = gravity.y,
                gz = gravity.z,
                root = ROOT,
                out = out.display()
            ),
        )
        .unwrap();
        let r = Command::new(env!("CARGO_BIN_EXE_stablehand"))
            .arg("run")
            .arg(&graph)
            .finish()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    };
    let (o1, o2) = (d.join("out-src"), d.join("out-dst"));
    run(&src, &Vector3::new(0.0, 0.0, -1.0), &o1);
    run(&dst, &g, &o2);
    let mut compared = 0;
    let mut worst = 0f64;
    for method in ["stablehand", "slam_projection_interp"] {
        for f in std::fs::read_dir(o1.join(method)).unwrap() {
            let f = f.unwrap().path();
            let (x, y) = (
                read_clip(&f).unwrap(),
                read_clip(&o2.join(method).join(f.file_name().unwrap())).unwrap(),
            );
            assert_eq!(x.len(), y.len());
            for (p, q) in x.iter().zip(&y) {
                let v = |w: &[f32]| Vector3::new(f64::from(w[0]), f64::from(w[1]), f64::from(w[2]));
                for j in 0..16 {
                    let e = (a * v(&p.joints_m[3 * j..]) + b - v(&q.joints_m[3 * j..])).norm();
                    worst = worst.max(e);
                }
                worst = worst.max((a * v(&p.wrist_m) + b - v(&q.wrist_m)).norm());
                compared += 1;
            }
        }
    }
    assert!(compared >= 2 * 2 * 90 * 2, "{compared} rows compared");
    assert!(
        worst <= 1e-4,
        "outputs differ from the moved outputs by {worst} m"
    );
}

/// World joints of one hand of one frame, `(frame, hand, joints)`.
type WantJoints = Vec<(usize, usize, Vec<stablehand_geometry::Vec3>)>;

/// An upstream estimator's landmarks file `DIR/take.json` (21 camera-frame keypoints per hand,
/// made by the open skeleton's FK of a synthetic clip's proposals plus 2 mm of noise), and the
/// world joints they were made from.
fn landmarks_take(d: &Path) -> (PathBuf, WantJoints) {
    use stablehand_geometry::kinematics::{HandModel, HandPose};
    use stablehand_geometry::skeleton::{OPENPOSE_FROM_MANO, OpenSkeleton, Side};
    use stablehand_geometry::state::HAND_DIM;
    use stablehand_geometry::{CameraPose, HandState};
    let clips = d.join("clips");
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args([
            "synth", "--clips", "1", "--seed", "41", "--frames", "60", "--out",
        ])
        .arg(&clips)
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let file = std::fs::read_dir(&clips)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "npz"))
        .unwrap();
    let c = stablehand_data::ClipFile::read(&file).unwrap();
    let mut rng = stablehand_rng::Rng::new(3);
    let mut want = Vec::new();
    let frames: Vec<serde_json::Value> = (0..c.frames())
        .map(|t| {
            let cam = CameraPose::from_features(&c.cam_est[t]).unwrap();
            let hands: Vec<serde_json::Value> = (0..2)
                .filter(|&h| c.detected[t][h])
                .map(|h| {
                    let mut s = [0.0; HAND_DIM];
                    s.copy_from_slice(&c.obs_cam[t][HAND_DIM * h..HAND_DIM * (h + 1)]);
                    let side = Side::BOTH[h];
                    let k = OpenSkeleton.forward(side, &[], &HandPose::from_state(&HandState(s)).unwrap()).keypoints;
                    want.push((t, h, (0..16).map(|j| cam.rotation * k[j] + cam.centre).collect::<Vec<_>>()));
                    let kp: Vec<[f64; 3]> = (0..21)
                        .map(|i| {
                            let p = k[OPENPOSE_FROM_MANO[i]];
                            [p.x + 0.002 * rng.normal(), p.y + 0.002 * rng.normal(), p.z + 0.002 * rng.normal()]
                        })
                        .collect();
                    serde_json::json!({"handedness": side.name(), "score": c.confidence[t][h], "keypoints": kp})
                })
                .collect();
            serde_json::json!({ "hands": hands })
        })
        .collect();
    let json = serde_json::json!({"fps": c.fps, "camera": c.cam_est, "frames": frames});
    let lm = d.join("landmarks");
    std::fs::create_dir_all(&lm).unwrap();
    std::fs::write(lm.join("take.json"), json.to_string()).unwrap();
    (lm.join("take.json"), want)
}

/// The written joints of `rows` against the joints the landmarks were made from: their median
/// error is within a few millimetres.
fn assert_joints_kept(rows: &[HandFrame], want: &WantJoints) {
    let mut errors: Vec<f64> = Vec::new();
    for (t, h, joints) in want {
        let r = rows
            .iter()
            .find(|r| r.frame as usize == *t && r.hand == ["left", "right"][*h])
            .unwrap();
        assert!(r.detected);
        for (j, p) in joints.iter().enumerate() {
            let q = &r.joints_m[3 * j..3 * j + 3];
            errors.push(
                ((p.x - q[0] as f64).powi(2)
                    + (p.y - q[1] as f64).powi(2)
                    + (p.z - q[2] as f64).powi(2))
                .sqrt(),
            );
        }
    }
    errors.sort_by(f64::total_cmp);
    assert!(errors.len() > 500, "{} joints compared", errors.len());
    let median = errors[errors.len() / 2];
    assert!(median < 0.004, "median joint error {median} m");
}

/// An upstream estimator's landmarks file through a real graph (`ingest --landmarks`): the
/// joints written come back within a few millimetres of the proposals they were made from.
#[test]
fn estimator_landmarks_run_through_the_graph_and_keep_their_joints() {
    let d = scratch("landmarks");
    let (lm, want) = landmarks_take(&d);
    let out_dir = d.join("out");
    run_baseline_graph_with(
        &d,
        "landmarks",
        &format!(r#""--landmarks", "{}""#, lm.display()),
        "",
        &out_dir,
        &[],
    );
    let rows = read_clip(&out_dir.join("dataset/slam_projection/take.parquet")).unwrap();
    assert_joints_kept(&rows, &want);
}

/// The Python upstream-estimator example (graph/examples/python-estimator.yaml): a Python source
/// node on the SDK publishes the landmarks, the `fit` node fits the skeleton, and the whole
/// inference graph runs on: both methods are written, the baseline keeps the landmarks' joints,
/// and the method's output covers every frame of both hands. A take with a score outside
/// [0, 1] is reported and skipped by `fit` (the run fails naming it), the good one goes on.
#[test]
fn a_python_estimator_node_feeds_the_whole_graph() {
    let d = scratch("python-estimator");
    let (lm, want) = landmarks_take(&d);
    let mut bad: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&lm).unwrap()).unwrap();
    let frame = bad["frames"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|f| !f["hands"].as_array().unwrap().is_empty())
        .unwrap();
    frame["hands"][0]["score"] = serde_json::json!(1.5);
    std::fs::write(lm.with_file_name("bad.json"), bad.to_string()).unwrap();
    let (main, py) = (free_port(), free_port());
    // Run from elsewhere: the graph names its script and the SDK beside it (`${GRAPH_DIR}`).
    let out = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(&d)
        .arg("run")
        .arg(format!("{ROOT}/graph/examples/python-estimator.yaml"))
        .arg("--set")
        .arg(format!("LANDMARKS={}", lm.parent().unwrap().display()))
        .args(["--set", &format!("OUT={}", d.join("out").display())])
        .args(["--set", &format!("MAIN_PORT={main}")])
        .args(["--set", &format!("PY_PORT={py}"), "--set", "STEPS=4"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a bad take must fail the run: {log}");
    assert!(log.contains("take: 60 frame(s) of landmarks"), "{log}");
    assert!(
        log.contains("clip bad") && log.contains("_score") && log.contains("outside [0, 1]"),
        "{log}"
    );
    assert!(!d.join("out/dataset/stablehand/bad.parquet").exists());
    let dataset = d.join("out/dataset");
    assert_joints_kept(
        &read_clip(&dataset.join("slam_projection_interp/take.parquet")).unwrap(),
        &want,
    );
    let method = read_clip(&dataset.join("stablehand/take.parquet")).unwrap();
    assert_eq!(method.len(), 2 * 60);
    assert!(
        method
            .iter()
            .all(|r| r.joints_m.iter().all(|v| v.is_finite()))
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// The two-host graph with Zenoh user/password authentication and access control, across
/// network namespaces: the authorised hosts run it normally, while peers without credentials
/// (or with a wrong password) get no link, and a peer authenticated as a user the graph does
/// not list gets a link but can neither read the graph's keys nor publish into them — and a
/// listed observer, run the same way, does see the traffic, so the zeros are not the probe's
/// own failure.
#[test]
fn an_authenticated_graph_admits_only_peers_with_credentials() {
    let link = Link::between_new_namespaces(&format!("au{}", std::process::id())).unwrap();
    let d = scratch("auth");
    let secret = |name: &str, text: &str| {
        let p = d.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    // The graph's users (its two hosts and an observer) and one more user of the site's
    // dictionary whom the graph's access control leaves out.
    let users = secret(
        "users",
        "capture:c-4f1e\ngpu:g-93ab\nobserver:o-5d21\ntapper:t-77c0\n",
    );
    let (pc, pg, po, pt, wrong) = (
        secret("capture.pw", "c-4f1e\n"),
        secret("gpu.pw", "g-93ab\n"),
        secret("observer.pw", "o-5d21\n"),
        secret("tapper.pw", "t-77c0\n"),
        secret("wrong.pw", "guess\n"),
    );
    let graph = d.join("two-hosts-auth.yaml");
    let text = std::fs::read_to_string(Path::new(ROOT).join("graph/two-hosts.yaml")).unwrap()
        + "auth: { user: \"${ZUSER}\", password_file: \"${ZPASS}\", dictionary_file: \"${ZUSERS}\", \
           users: [capture, gpu, observer] }\n";
    std::fs::write(&graph, text).unwrap();
    let capture_ep = format!("tcp/{}:7447", link.ends[0].addr);
    let launcher = |host: &str, end: usize, pw: &str| {
        link.command(end, env!("CARGO_BIN_EXE_stablehand"))
            .current_dir(ROOT)
            .args(["run", graph.to_str().unwrap(), "--host", host, "--state"])
            .arg(d.join(format!("state-{host}")))
            .args(["--set", &format!("CAPTURE={}", link.ends[0].addr)])
            .args(["--set", &format!("GPU={}", link.ends[1].addr)])
            .args(["--set", &format!("OUT={}", d.join("out").display())])
            .args(["--set", "CLIPS=8", "--set", &format!("ZUSER={host}")])
            .args(["--set", &format!("ZPASS={pw}"), "--set"])
            .arg(format!("ZUSERS={users}"))
            .stderr(std::process::Stdio::piped())
            .start()
    };
    // How long each tap looks: a peer without a link looks for 6 s (no link at all is the
    // evidence); one that links looks until the graph's host has gone, so it watched the whole
    // run; the observer until its first sample (at most 60 s: a loaded machine starts late).
    let unlinked: &[&str] = &["--seconds", "120", "--until-unlinked"];
    let first: &[&str] = &["--seconds", "60", "--stop-after", "1"];
    let brief: &[&str] = &["--seconds", "6"];
    let tap = |key: &str, publish: bool, creds: Option<(&str, &str)>, look: &[&str]| {
        let mut c = link.command(1, env!("CARGO_BIN_EXE_stablehand"));
        c.args(["graph", "tap", "--connect", &capture_ep, "--key", key]);
        c.args(look);
        if publish {
            c.arg("--publish");
        }
        if let Some((user, pw)) = creds {
            c.args([
                "--user",
                user,
                "--password-file",
                pw,
                "--dictionary-file",
                &users,
            ]);
        }
        c.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .start()
    };
    // The taps first (they keep dialling until the host listens), then the graph: 8 clips
    // through lossless queues of 4 keep the world stream flowing while the sampler works, so
    // the observer is linked before it ends.
    let world = "sh/two-hosts/world/world";
    let taps = [
        tap("sh/**", false, None, brief),
        tap(world, true, None, brief),
        tap("sh/**", false, Some(("tapper", &wrong)), brief),
        tap("sh/**", false, Some(("tapper", &pt)), unlinked),
        tap(world, true, Some(("tapper", &pt)), unlinked),
        tap("sh/**", false, Some(("observer", &po)), first),
    ];
    let (capture, gpu) = (launcher("capture", 0, &pc), launcher("gpu", 1, &pg));
    let seen: Vec<serde_json::Value> = taps
        .into_iter()
        .map(|t: Started| {
            let o = t.finish();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            serde_json::from_slice(&o.stdout).unwrap()
        })
        .collect();
    // An empty put that reached a node would have failed its decoder, and so the run.
    both_succeed(capture, gpu);
    assert_quality_is_the_networks(&d.join("out/dataset/slam_projection"), 8);
    for (s, who) in seen[..3].iter().zip([
        "no credentials",
        "a publisher without credentials",
        "a wrong password",
    ]) {
        assert_eq!(s["peers"], 0, "{who} got a link: {s}");
        assert_eq!(s["received"], 0, "{who} read the graph's keys: {s}");
    }
    for (s, who) in seen[3..5].iter().zip([
        "an authenticated outsider",
        "an authenticated outside publisher",
    ]) {
        assert!(s["peers"].as_u64().unwrap() > 0, "{who} got no link: {s}");
        assert_eq!(s["received"], 0, "{who} read the graph's keys: {s}");
    }
    for s in [&seen[1], &seen[4]] {
        assert!(s["published"].as_u64().unwrap() > 0, "{s}");
    }
    assert!(
        seen[5]["received"].as_u64().unwrap() > 0,
        "the observer (a graph user) saw nothing: {}",
        seen[5]
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 36: the two-host graph over mutual TLS across network namespaces (certificates made by
/// `tests/python/make_certs.py` for the two hosts' addresses): the run completes with the
/// network's quality computed on the gpu host; a peer presenting another CA's certificate, an
/// expired one or none gets no link and reads nothing; a peer with the graph's certificate
/// reads the world stream.
#[test]
fn the_two_host_graph_runs_over_mutual_tls_and_strangers_read_nothing() {
    let link = Link::between_new_namespaces(&format!("tl{}", std::process::id())).unwrap();
    let d = scratch("tls");
    let certs = d.join("certs");
    let made = Command::new("python3")
        .arg(format!("{ROOT}/tests/python/make_certs.py"))
        .arg(&certs)
        .args([&link.ends[0].addr, &link.ends[1].addr])
        .finish()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    let file = |f: &str| certs.join(f).display().to_string();
    let graph = d.join("two-hosts-tls.yaml");
    let text = std::fs::read_to_string(Path::new(ROOT).join("graph/two-hosts.yaml"))
        .unwrap()
        .replace("\"tcp/", "\"tls/")
        + &format!(
            "tls: {{ ca: \"{}\", certificate: \"{}\", key: \"{}\", mutual: true }}\n",
            file("ca.pem"),
            file("node.pem"),
            file("node.key")
        );
    std::fs::write(&graph, text).unwrap();
    let capture_ep = format!("tls/{}:7447", link.ends[0].addr);
    let launcher = |host: &str, end: usize| {
        link.command(end, env!("CARGO_BIN_EXE_stablehand"))
            .current_dir(ROOT)
            .args(["run", graph.to_str().unwrap(), "--host", host, "--state"])
            .arg(d.join(format!("state-{host}")))
            .args(["--set", &format!("CAPTURE={}", link.ends[0].addr)])
            .args(["--set", &format!("GPU={}", link.ends[1].addr)])
            .args(["--set", &format!("OUT={}", d.join("out").display())])
            .args(["--set", "CLIPS=8"])
            .stderr(std::process::Stdio::piped())
            .start()
    };
    let brief: &[&str] = &["--seconds", "6"];
    let first: &[&str] = &["--seconds", "60", "--stop-after", "1"];
    let tap = |cert: Option<(&str, &str)>, look: &[&str]| {
        let mut c = link.command(1, env!("CARGO_BIN_EXE_stablehand"));
        c.args(["graph", "tap", "--connect", &capture_ep, "--key", "sh/**"]);
        c.args(look);
        if let Some((ca, who)) = cert {
            c.args(["--tls-ca", &file(&format!("{ca}.pem"))]);
            c.args(["--tls-certificate", &file(&format!("{who}.pem"))]);
            c.args(["--tls-key", &file(&format!("{who}.key"))]);
        }
        c.stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .start()
    };
    let taps = [
        tap(Some(("other-ca", "stranger")), brief),
        tap(Some(("ca", "expired")), brief),
        // No certificate of its own: it trusts the CA, but mutual TLS demands one.
        tap(None, brief),
        tap(Some(("ca", "node")), first),
    ];
    let (capture, gpu) = (launcher("capture", 0), launcher("gpu", 1));
    let seen: Vec<serde_json::Value> = taps
        .into_iter()
        .map(|t: Started| {
            let o = t.finish();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            serde_json::from_slice(&o.stdout).unwrap()
        })
        .collect();
    both_succeed(capture, gpu);
    assert_quality_is_the_networks(&d.join("out/dataset/slam_projection"), 8);
    for (s, who) in seen[..3].iter().zip([
        "another CA's certificate",
        "an expired certificate",
        "no certificate",
    ]) {
        assert_eq!(s["peers"], 0, "{who} got a link: {s}");
        assert_eq!(s["received"], 0, "{who} read the graph's keys: {s}");
    }
    assert!(
        seen[3]["received"].as_u64().unwrap() > 0,
        "a peer with the graph's certificate saw nothing: {}",
        seen[3]
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// The Python SDK checks rows against the schema the launcher hands it (the Rust contract) and
/// refuses a bad one naming the output, the field and the row; a good one round-trips.
#[test]
fn the_python_sdk_refuses_bad_rows_naming_the_field() {
    let text = std::fs::read_to_string(Path::new(ROOT).join("graph/examples/python-quality.yaml"))
        .unwrap();
    let g =
        stablehand_graph::load(&text, "python-quality.yaml", &Default::default(), None).unwrap();
    let w = stablehand_graph::wiring::Wiring::for_node(&g, "pyquality", "t").unwrap();
    let hex = &w.outputs[0].arrow_schema_hex;
    let checks = serde_json::to_string(&w.outputs[0].checks).unwrap();
    let script = r#"
import json, sys
import pyarrow as pa
from stablehand_node import _Output, RowError
out = _Output.__new__(_Output)
out.name = "q"
out.schema = pa.ipc.open_stream(bytes.fromhex(sys.argv[1])).schema
out.checks = json.loads(sys.argv[2])
good = {"clip_id": ["c"], "frame": [0], "error_mm": [[0.0] * 4], "quality": [[1.0] * 4]}
b = out.batch(good)
assert b.schema.metadata[b"stablehand.stream"] == b"quality", b.schema.metadata
cases = [
    {k: v for k, v in good.items() if k != "quality"},
    dict(good, quality=[[1.0] * 3]),
    dict(good, error_mm=[[0.0, float("nan"), 0.0, 0.0]]),
    dict(good, extra=[1]),
    dict(good, frame=["zero"]),
    dict(good, quality=[[1.0, 1.5, 0.0, 0.0]]),
    dict(good, error_mm=[[0.0, -2.0, 0.0, 0.0]]),
]
msgs = []
for c in cases:
    try:
        out.batch(c)
        msgs.append(None)
    except RowError as e:
        msgs.append(str(e))
print(json.dumps(msgs))
"#;
    let o = Command::new("python3")
        .env("PYTHONPATH", Path::new(ROOT).join("graph/python"))
        .args(["-c", script, hex, &checks])
        .finish()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let msgs: Vec<Option<String>> = serde_json::from_slice(&o.stdout).unwrap();
    let want = [
        ("quality", "missing"),
        ("quality", "expected 4"),
        ("error_mm", "not finite"),
        ("extra", "unknown"),
        ("frame", "frame"),
        ("quality", "outside [0, 1]"),
        ("error_mm", ">= 0"),
    ];
    assert_eq!(msgs.len(), want.len());
    for (m, (field, why)) in msgs.iter().zip(want) {
        let m = m
            .as_deref()
            .unwrap_or_else(|| panic!("{field}: a bad row was accepted"));
        assert!(
            m.contains("output 'q'") && m.contains(field) && m.contains(why),
            "{m}"
        );
    }
}

/// Issue 33: own data without ground truth through the shipped `graph/landmarks.yaml`: the
/// report says there is no ground truth and gives what the run produced per method (no empty
/// metric tables, no "GT" in the trajectory figure), the dataset has both methods, and
/// `dataset status --landmarks` counts the take as done.
#[test]
fn own_landmarks_without_ground_truth_get_a_report_of_what_the_run_produced() {
    let d = scratch("landmarks-graph");
    let (lm, _) = landmarks_take(&d);
    let out = d.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/landmarks.yaml", "--state"])
        .arg(d.join("state"))
        .args(["--set", &format!("LANDMARKS={}", lm.display())])
        .args(["--set", &format!("OUT={}", out.display())])
        .args(["--set", "STEPS=2"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{log}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("No ground truth"), "{report}");
    assert!(
        !report.contains("PA-MPJPE (mm) |"),
        "an empty metric table:\n{report}"
    );
    assert!(
        report.contains("| stablehand | 120 |") && report.contains("| no_learning | 120 |"),
        "{report}"
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["ground_truth"], false);
    let q = m["mean_quality_observed"]["left_wrist"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&q), "{m}");
    let svg = std::fs::read_to_string(out.join("trajectory.svg")).unwrap();
    assert!(!svg.contains(">GT<"), "a GT legend without GT");
    let status = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["dataset", "status"])
        .arg(out.join("dataset"))
        .arg("--landmarks")
        .arg(&lm)
        .finish()
        .unwrap();
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&status.stderr)
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 32: a clip larger than an edge's `max_bytes` is not a failure: the SDK sends it in row
/// slices that fit (consumers gather a clip until its end), so every node on a small edge gives
/// exactly the dataset of a run on a large one (the same run id: byte-identical files).
#[test]
fn a_clip_over_an_edges_max_bytes_goes_in_slices_and_the_dataset_is_the_same() {
    let d = scratch("slices");
    let mut datasets = Vec::new();
    for size in ["4MiB", "40KiB"] {
        let out = d.join(format!("out-{size}"));
        let graph = d.join(format!("g-{size}.yaml"));
        std::fs::write(
            &graph,
            format!(
                r#"graph: slices
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "3"]
    outputs: {{ obs: {{ schema: observations, max_bytes: {size} }} }}
  - id: world
    kind: world
    inputs: {{ obs: ingest/obs }}
    outputs: {{ world: {{ schema: world_observations, max_bytes: {size} }} }}
  - id: slam
    kind: baseline
    args: ["--fill", "hold"]
    inputs: {{ world: world/world }}
    outputs: {{ motion: {{ schema: motion, max_bytes: {size} }} }}
  - id: parquet
    kind: parquet
    args: ["--out", "{out}/dataset"]
    inputs: {{ world: world/world, slam_projection: slam/motion }}
"#,
                out = out.display()
            ),
        )
        .unwrap();
        let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
            .args([
                "run",
                graph.to_str().unwrap(),
                "--run-id",
                "same",
                "--state",
            ])
            .arg(d.join(format!("state-{size}")))
            .finish()
            .unwrap();
        let log = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success(), "{size}: {log}");
        // 3 clips of 150 frames (≈ 1 KB a frame): whole clips on 4 MiB — 3 data messages, 3
        // ends of clip and the end of the stream — and slices on 40 KiB.
        let messages: usize = log
            .lines()
            .find_map(|l| l.split("clip(s) in ").nth(1))
            .and_then(|m| m.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap();
        assert_eq!(messages > 7, size == "40KiB", "{size}: {messages} messages");
        datasets.push(dataset_files(&out));
    }
    assert_eq!(datasets[0].len(), 3);
    assert!(
        datasets[0] == datasets[1],
        "the sliced run's dataset differs"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 31: Project Aria MPS folders through `graph/aria.yaml` — one written by Python in the
/// real formats, one missing its trajectory: the good one becomes a row per frame and hand for
/// both methods (its tracking dropout included, as gaps), the broken one is reported by the file
/// it lacks and skipped, and `dataset status --aria` says which is missing.
#[test]
fn aria_mps_folders_run_through_their_graph_and_a_missing_file_is_named() {
    let d = scratch("aria-graph");
    let corpus = d.join("mps");
    let fixture = Command::new("python3")
        .arg(format!("{ROOT}/tests/python/make_aria_mps.py"))
        .arg(corpus.join("rec-good"))
        .finish()
        .unwrap();
    assert!(fixture.status.success(), "{fixture:?}");
    let broken = corpus.join("rec-broken");
    std::fs::create_dir_all(broken.join("slam")).unwrap();
    std::fs::create_dir_all(broken.join("hand_tracking")).unwrap();
    for f in [
        "slam/online_calibration.jsonl",
        "hand_tracking/hand_tracking_results.csv",
    ] {
        std::fs::copy(corpus.join("rec-good").join(f), broken.join(f)).unwrap();
    }
    let out = d.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/aria.yaml", "--state"])
        .arg(d.join("state"))
        .args(["--set", &format!("ARIA={}", corpus.display())])
        .args(["--set", &format!("OUT={}", out.display())])
        .args(["--set", "STEPS=2"])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success(),
        "a skipped clip is not a clean run: {log}"
    );
    assert!(
        log.contains("rec-broken: an MPS folder without slam/closed_loop_trajectory.csv"),
        "{log}"
    );
    for method in ["stablehand", "no_learning"] {
        let file = out.join("dataset").join(method).join("rec-good.parquet");
        let rows = stablehand_data::parquet_out::clip_rows(&file).unwrap();
        assert_eq!(rows, 60 * 2, "{method}: a row per frame and hand");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    // 120 hand-frames less the untracked ones: 5 left, 1 right, 3 × 2 in the dropout.
    assert!(
        report.contains("| stablehand | 120 | 100 % | 108 | 12 |"),
        "{report}"
    );
    let status = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["dataset", "status"])
        .arg(out.join("dataset"))
        .arg("--aria")
        .arg(&corpus)
        .finish()
        .unwrap();
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(said.contains("1 / 2 done, 1 missing: rec-broken"), "{said}");
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 33: a second user of the machine can run a graph after root has (iceoryx2's files are
/// per user: `/tmp/iceoryx2-u{uid}/`, `iox2_u{uid}_` in /dev/shm; its default directory is owned
/// by whoever ran first, mode 750). Root runs the default graph, then `nobody` runs the same from
/// a copy of the binary it can read.
#[test]
fn a_second_user_can_run_a_graph_after_root() {
    // SAFETY: plain syscall.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: skipped (it needs to run as two users)");
        return;
    }
    let d = std::env::temp_dir().join(format!("stablehand-users-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
    let exe = d.join("stablehand");
    std::fs::copy(env!("CARGO_BIN_EXE_stablehand"), &exe).unwrap();
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
    let graph = d.join("infer.yaml");
    std::fs::copy(format!("{ROOT}/graph/infer.yaml"), &graph).unwrap();
    std::fs::set_permissions(&graph, std::fs::Permissions::from_mode(0o644)).unwrap();
    for user in ["root", "nobody"] {
        let out = d.join(format!("out-{user}"));
        let mut cmd = Command::new("setpriv");
        if user == "nobody" {
            cmd.args(["--reuid=nobody", "--regid=nogroup", "--clear-groups"]);
        }
        let run = cmd
            .current_dir(&d)
            .arg(&exe)
            .arg("run")
            .arg(&graph)
            .arg("--state")
            .arg(d.join(format!("state-{user}")))
            .args(["--set", "CLIPS=2", "--set", "WEIGHTS=none"])
            .args(["--set", &format!("OUT={}", out.display())])
            .env("HOME", &d)
            .finish()
            .unwrap();
        let log = String::from_utf8_lossy(&run.stderr);
        assert!(run.status.success(), "{user}: {log}");
        assert_eq!(
            std::fs::read_dir(out.join("dataset/slam_projection"))
                .unwrap()
                .count(),
            2,
            "{user}"
        );
    }
    std::fs::remove_dir_all(d).unwrap();
}
