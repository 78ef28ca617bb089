//! The `stablehand` binary as a user runs it: outputs, determinism, and one-line errors.

use crate::bounded::Bounded;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn stablehand(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(args)
        .finish()
        .expect("run stablehand")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stablehand-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn synth_is_deterministic_and_reports_statistics() {
    let (a, b) = (scratch("synth-a"), scratch("synth-b"));
    for d in [&a, &b] {
        let out = stablehand(&[
            "synth",
            "--clips",
            "3",
            "--seed",
            "11",
            "--frames",
            "60",
            "--out",
            d.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("missing (no detection)") && text.contains("wrist e_W"),
            "{text}"
        );
    }
    for i in 0..3 {
        let name = format!("synth-11-{i:05}.npz");
        assert_eq!(
            std::fs::read(a.join(&name)).unwrap(),
            std::fs::read(b.join(&name)).unwrap(),
            "{name}"
        );
    }
    let corpus: Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("corpus.json")).unwrap()).unwrap();
    assert_eq!(corpus["stats"]["clips"], 3);
    let bad = stablehand(&[
        "synth",
        "--clips",
        "1",
        "--difficulty",
        "brutal",
        "--out",
        a.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--difficulty"));
    // The fingers' and digits' own wander is recorded in the corpus's config; an amplitude out of range is
    // refused with the flag named.
    let lively = scratch("synth-lively");
    let ok = stablehand(&[
        "synth",
        "--clips",
        "1",
        "--frames",
        "30",
        "--finger-wander",
        "0.1",
        "--digit-wander",
        "0.35",
        "--out",
        lively.to_str().unwrap(),
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let corpus: Value =
        serde_json::from_str(&std::fs::read_to_string(lively.join("corpus.json")).unwrap())
            .unwrap();
    assert_eq!(corpus["config"]["difficulty"]["finger_wander"], 0.1);
    assert_eq!(corpus["config"]["difficulty"]["digit_wander"], 0.35);
    let bad = stablehand(&[
        "synth",
        "--clips",
        "1",
        "--finger-wander",
        "2",
        "--out",
        lively.to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--finger-wander"));
    // The motion statistics of the two (identical) corpora: one column each, the same numbers;
    // a directory without clip files is an error that names it.
    let stats = stablehand(&["realdev", "stats", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(
        stats.status.success(),
        "{}",
        String::from_utf8_lossy(&stats.stderr)
    );
    let text = String::from_utf8_lossy(&stats.stdout);
    let row = text
        .lines()
        .find(|l| l.starts_with("| hand-frames"))
        .unwrap_or_else(|| panic!("{text}"));
    assert_eq!(
        row, "| hand-frames | 360 | 360 |",
        "3 clips × 60 frames × 2 hands: {text}"
    );
    let synergy = text.lines().find(|l| l.contains("PC1–2")).unwrap();
    let cells: Vec<&str> = synergy.split('|').map(str::trim).collect();
    assert_eq!(cells[2], cells[3], "{synergy}");
    let empty = scratch("stats-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let bad = stablehand(&["realdev", "stats", empty.to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no clip files"));
    std::fs::remove_dir_all(empty).unwrap();
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

fn frames(t: usize, j: usize, offset_mm: f64) -> Value {
    (0..t)
        .map(|f| {
            (0..j)
                .map(|k| {
                    json!([
                        10.0 * k as f64 + offset_mm,
                        5.0 * (k * k) as f64 + f as f64,
                        3.0 * ((k % 4) as f64) + 0.5 * f as f64
                    ])
                })
                .collect::<Vec<_>>()
        })
        .collect::<Vec<_>>()
        .into()
}

#[test]
fn metrics_prints_one_json_object() {
    let d = scratch("metrics");
    let case = json!({"pred_joints_mm": frames(20, 16, 7.0), "gt_joints_mm": frames(20, 16, 0.0), "valid": vec![true; 20]});
    let p = d.join("case.json");
    std::fs::write(&p, case.to_string()).unwrap();
    let out = stablehand(&[
        "metrics",
        "--protocol",
        "release",
        "--input",
        p.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    // A constant 7 mm offset: release W is exactly 7 mm, WA (wrist-relative) and AccEr 0.
    assert!(
        (v["w_mpjpe_mm"].as_f64().unwrap() - 7.0).abs() < 1e-9,
        "{v}"
    );
    assert!(v["wa_mpjpe_mm"].as_f64().unwrap() < 1e-9);
    assert!(v["accel_err_m_s2"].as_f64().unwrap() < 1e-9);
    assert_eq!(v["n_frames_scored"], 20);
    assert!(v.get("pa_mpjpe_mm").is_some());
    // hawor needs a 16-frame run; the whole 20-frame case qualifies.
    let out = stablehand(&[
        "metrics",
        "--protocol",
        "hawor",
        "--input",
        p.to_str().unwrap(),
    ]);
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        v["w_mpjpe_mm"].as_f64().unwrap() < 1e-6,
        "a translation is absorbed by hawor's fit: {v}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn malformed_cases_fail_with_one_line_naming_the_field() {
    let d = scratch("metrics-bad");
    let good = json!({"pred_joints_mm": frames(20, 16, 1.0), "gt_joints_mm": frames(20, 16, 0.0), "valid": vec![true; 20]});
    let mut ragged = good.clone();
    ragged["pred_joints_mm"][3].as_array_mut().unwrap().pop();
    let mut nan = good.clone();
    nan["gt_joints_mm"][2][1][0] = json!("NaN");
    let mut short_xyz = good.clone();
    short_xyz["pred_joints_mm"][0][0] = json!([1.0, 2.0]);
    let mismatched_j = json!({"pred_joints_mm": frames(20, 21, 1.0), "gt_joints_mm": frames(20, 16, 0.0), "valid": vec![true; 20]});
    let short_t = json!({"pred_joints_mm": frames(2, 16, 1.0), "gt_joints_mm": frames(2, 16, 0.0), "valid": [true, true]});
    let mut valid_len = good.clone();
    valid_len["valid"] = json!(vec![true; 19]);
    let mut valid_type = good.clone();
    valid_type["valid"][4] = json!("yes");
    let mut missing = good.clone();
    missing.as_object_mut().unwrap().remove("gt_joints_mm");
    let mut fps = good.clone();
    fps["fps"] = json!(-3);
    let cases = [
        (ragged, "pred_joints_mm[3]"),
        (nan, "gt_joints_mm[2][1][0]"),
        (short_xyz, "pred_joints_mm[0][0]"),
        (mismatched_j, "gt_joints_mm"),
        (short_t, "valid"),
        (valid_len, "valid"),
        (valid_type, "valid[4]"),
        (missing, "gt_joints_mm"),
        (fps, "fps"),
    ];
    for (i, (case, field)) in cases.iter().enumerate() {
        let p = d.join(format!("bad{i}.json"));
        std::fs::write(&p, case.to_string()).unwrap();
        let out = stablehand(&[
            "metrics",
            "--protocol",
            "paper",
            "--input",
            p.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "case {i} should fail");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "case {i}: one line, got {err}"
        );
        assert!(err.contains(field), "case {i}: expected '{field}' in {err}");
    }
    std::fs::write(d.join("junk.json"), "{not json").unwrap();
    let out = stablehand(&[
        "metrics",
        "--protocol",
        "paper",
        "--input",
        d.join("junk.json").to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("junk.json"));
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn demo_writes_metrics_and_report() {
    let d = scratch("demo");
    let out = stablehand(&["demo", "--clips", "3", "--out", d.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("metrics.json")).unwrap()).unwrap();
    let slam = &m["methods"]["slam_projection"];
    // The method runs on the embedded weights (`data/weights/small`), found from any directory.
    for method in ["slam_projection", "stablehand", "no_learning"] {
        let row = &m["methods"][method];
        for key in [
            "pa_mpjpe_mm",
            "w_mpjpe_mm",
            "wa_mpjpe_mm",
            "accel_err_m_s2",
            "mrrpe_mm",
        ] {
            assert!(
                row[key].as_f64().is_some_and(|v| v.is_finite() && v >= 0.0),
                "{method} {key}: {row}"
            );
        }
    }
    // PA removes everything W keeps: it can only be smaller.
    assert!(slam["pa_mpjpe_mm"].as_f64() < slam["w_mpjpe_mm"].as_f64());
    let report = std::fs::read_to_string(d.join("report.md")).unwrap();
    assert!(report.contains("not a benchmark"));
    // The no-learning pipeline is the first row after the method, and the gain is stated
    // against it: the relative W difference of the two rows above it.
    let rows: Vec<&str> = report
        .lines()
        .filter(|l| l.starts_with("| stablehand |") || l.starts_with("| no_learning |"))
        .take(2)
        .collect();
    assert!(rows[0].starts_with("| stablehand |") && rows[1].starts_with("| no_learning |"));
    let w = |method: &str| m["methods"][method]["w_mpjpe_mm"].as_f64().unwrap();
    let gain = m["protocols"]["paper"]["gain_over_no_learning_pct"]["w_mpjpe"]
        .as_f64()
        .unwrap();
    let expected = 100.0 * (w("stablehand") - w("no_learning")) / w("no_learning");
    assert!((gain - expected).abs() < 1e-9, "{gain} vs {expected}");
    assert!(
        report.contains(&format!("W {gain:+.1} %")),
        "no gain line in {report}"
    );
    // The per-hand count says what it counts: hands under `paper`, hand-frames under `hawor`
    // (3 clips: at most 3 hands a side, and far more frames).
    for (protocol, label) in [("paper", "hands"), ("hawor", "hand-frames")] {
        let section = report
            .split(&format!("## protocol `{protocol}`"))
            .nth(1)
            .unwrap();
        let per_hand = section.split("Per hand:").nth(1).unwrap();
        let header = per_hand
            .lines()
            .find(|l| l.starts_with("| method"))
            .unwrap();
        assert!(header.ends_with(&format!("| {label} |")), "{header}");
        let row = per_hand
            .lines()
            .find(|l| l.starts_with("| slam_projection | left |"))
            .unwrap();
        let n: usize = row
            .trim_end_matches(" |")
            .rsplit("| ")
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(n <= 3, protocol == "paper", "{protocol}: {row}");
    }
    for fig in ["bars.svg", "stratified.svg", "trajectory.svg"] {
        let svg = std::fs::read_to_string(d.join(fig)).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{fig}"
        );
        assert!(
            svg.contains("slam_projection"),
            "{fig} has no legend entry for the baseline"
        );
    }
    assert!(
        std::fs::read_to_string(d.join("trajectory.svg"))
            .unwrap()
            .contains("<polyline")
    );
    // A PNG beside each figure, at twice the SVG's size, for viewers that show no SVG (on a
    // machine with no font at all the PNGs are left out, and the run says so).
    let no_font = String::from_utf8_lossy(&out.stderr).contains("no font installed");
    for fig in [
        "bars",
        "stratified",
        "trajectory",
        "quality-wrist",
        "quality-fingers",
    ] {
        if no_font {
            assert!(
                !d.join(format!("{fig}.png")).exists(),
                "{fig}.png without a font"
            );
            continue;
        }
        let png = std::fs::read(d.join(format!("{fig}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{fig}.png");
        let be = |i: usize| u32::from_be_bytes(png[i..i + 4].try_into().unwrap());
        assert_eq!(be(20), 720, "{fig}.png: IHDR height");
        assert!(be(16) >= 2 * 516, "{fig}.png: IHDR width {}", be(16));
    }
    // The Parquet dataset: one file per clip and method, which `dataset status` counts against
    // the clips of the run's own recording.
    for method in ["slam_projection", "stablehand"] {
        let dir = d.join("dataset").join(method);
        assert_eq!(std::fs::read_dir(dir).unwrap().count(), 3, "{method}");
    }
    let status = stablehand(&[
        "dataset",
        "status",
        d.join("dataset").to_str().unwrap(),
        "--mcap",
        d.join("run.mcap").to_str().unwrap(),
    ]);
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(
        status.status.success() && said.contains("3 / 3 done"),
        "{said}"
    );
    // The quality network measured against the true errors, per channel (issue 29).
    let q = m["quality_network"]["channels"].as_array().unwrap();
    assert_eq!(q.len(), 4, "{q:?}");
    for c in q {
        let rho = c["rho_q"].as_f64().unwrap();
        assert!((-1.0..=1.0).contains(&rho), "{c}");
        assert!(c["samples"].as_u64().unwrap() > 100, "{c}");
        assert_eq!(c["deciles"].as_array().unwrap().len(), 10, "{c}");
        assert!(c["mean_true_mm"].as_f64().unwrap() > 0.0, "{c}");
    }
    assert!(report.contains("## The quality network"), "{report}");
    for fig in ["quality-wrist.svg", "quality-fingers.svg"] {
        let svg = std::fs::read_to_string(d.join(fig)).unwrap();
        assert!(
            svg.contains("left wrist") || svg.contains("left fingers"),
            "{fig}"
        );
    }
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 33: `dataset status` reads every source kind `ingest` does, keyed as the ingest names
/// the clips: raw ARCTIC (`<subject>_<seq>`) and HOT3D-Clips (the tar's stem), written by Python
/// in their real formats, whose clip ids the fixture script computes itself. A source with no
/// clips is one clear error.
#[test]
fn dataset_status_reads_the_raw_dataset_sources() {
    let d = scratch("status-raw");
    let fixture = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/python/make_raw_datasets.py"
        ))
        .arg(&d)
        .arg("5")
        .finish()
        .unwrap();
    assert!(fixture.status.success(), "{fixture:?}");
    let ids: Value = serde_json::from_slice(&fixture.stdout).unwrap();
    let dataset = d.join("dataset");
    std::fs::create_dir_all(dataset.join("m")).unwrap();
    for (flag, dir) in [("--arctic", "arctic"), ("--hot3d", "hot3d")] {
        let id = ids[dir]["clip_id"].as_str().unwrap();
        let corpus = d.join(dir);
        let status = || {
            stablehand(&[
                "dataset",
                "status",
                dataset.to_str().unwrap(),
                flag,
                corpus.to_str().unwrap(),
            ])
        };
        let missing = status();
        let said = String::from_utf8_lossy(&missing.stdout);
        assert_eq!(missing.status.code(), Some(1), "{flag}: {said}");
        assert!(
            said.contains(&format!("0 / 1 done, 1 missing: {id}")),
            "{flag}: {said}"
        );
        std::fs::write(dataset.join("m").join(format!("{id}.parquet")), b"").unwrap();
        let done = status();
        let said = String::from_utf8_lossy(&done.stdout);
        assert!(
            done.status.success() && said.contains("1 / 1 done"),
            "{flag}: {said}"
        );
    }
    let empty = d.join("no-tars");
    std::fs::create_dir_all(&empty).unwrap();
    let out = stablehand(&[
        "dataset",
        "status",
        dataset.to_str().unwrap(),
        "--hot3d",
        empty.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("holds no clips"),
        "{err}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 31: the RGB camera's track of a Project Aria recording at a video's frames, from its MPS
/// trajectory and online calibration (written by Python in the real formats, with the camera
/// poses computed there by scipy), by evenly spaced frames or by a timestamps file; a frame
/// outside the trajectory is one error naming the file.
#[test]
fn aria_camera_track_matches_the_frames_by_device_time() {
    let d = scratch("aria-track");
    let mps = d.join("mps");
    let fixture = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/python/make_aria_mps.py"
        ))
        .arg(&mps)
        .finish()
        .unwrap();
    assert!(fixture.status.success(), "{fixture:?}");
    let want: Value = serde_json::from_slice(&fixture.stdout).unwrap();
    // The fixture's frames: 5 s of device time, then every 33,333 µs.
    let times: Vec<i64> = (0..60).map(|k| 5_000_000 + 33_333 * k).collect();
    let csv = d.join("frames.csv");
    let lines: Vec<String> = times.iter().map(|t| format!("{t},x")).collect();
    std::fs::write(
        &csv,
        format!("tracking_timestamp_us,other\n{}\n", lines.join("\n")),
    )
    .unwrap();
    let out = d.join("clip.camera.json");
    let by_time = [
        vec!["--timestamps", csv.to_str().unwrap()],
        vec!["--start-us", "5000000", "--fps", "30.0003", "--count", "60"],
    ];
    for how in by_time {
        let mut args = vec!["aria", "camera-track", mps.to_str().unwrap(), "--out"];
        args.push(out.to_str().unwrap());
        args.extend(how.iter().copied());
        let run = stablehand(&args);
        assert!(
            run.status.success(),
            "{how:?}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let doc: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let cams = doc["camera"].as_array().unwrap();
        assert_eq!(cams.len(), 60, "{how:?}");
        for (k, g) in cams.iter().enumerate() {
            for (i, w) in want["camera_centre"][k]
                .as_array()
                .unwrap()
                .iter()
                .enumerate()
            {
                let got = g[6 + i].as_f64().unwrap();
                assert!(
                    (got - w.as_f64().unwrap()).abs() < 1e-4,
                    "{how:?} frame {k}: {g}"
                );
            }
            // The first rotation column, R_wc's camera x axis in the world.
            for r in 0..3 {
                let w = want["camera_rotation"][k][r][0].as_f64().unwrap();
                assert!(
                    (g[r].as_f64().unwrap() - w).abs() < 1e-4,
                    "{how:?} frame {k}"
                );
            }
        }
        assert!(doc["intrinsics"]["fx"].as_f64().unwrap() > 0.0);
    }
    let late = stablehand(&[
        "aria",
        "camera-track",
        mps.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--start-us",
        "9000000",
        "--fps",
        "30",
        "--count",
        "3",
    ]);
    let err = String::from_utf8_lossy(&late.stderr);
    assert!(
        !late.status.success()
            && err.contains("closed_loop_trajectory.csv")
            && err.contains("outside"),
        "{err}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn interrupted_training_resumes_bit_identically() {
    let d = scratch("train");
    let clips = d.join("clips");
    let out = stablehand(&[
        "synth",
        "--clips",
        "2",
        "--frames",
        "40",
        "--seed",
        "3",
        "--out",
        clips.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let train = |dir: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--clips",
            clips.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            "--qn-steps",
            "3",
            "--dit-steps",
            "4",
            "--batch",
            "2",
            "--window",
            "16",
            "--lr",
            "1e-3",
            "--warmup",
            "1",
        ];
        args.extend_from_slice(extra);
        let o = stablehand(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (straight, split) = (d.join("straight"), d.join("split"));
    train(&straight, &[]);
    train(&split, &["--stop-after", "5"]); // 3 QN steps + 2 of the 4 DiT steps
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(split.join("dit/train_state.json")).unwrap())
            .unwrap();
    assert_eq!(state["step"], 2);
    train(&split, &["--resume"]);
    for f in [
        "qn/model.safetensors",
        "dit/model.safetensors",
        "dit/optim.safetensors",
    ] {
        assert_eq!(
            std::fs::read(straight.join(f)).unwrap(),
            std::fs::read(split.join(f)).unwrap(),
            "{f} differs after resume"
        );
    }
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn graph_check_accepts_the_default_graph_and_names_what_is_wrong() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../graph/infer.yaml");
    let ok = stablehand(&[
        "graph",
        "check",
        root,
        "--set",
        "CLIPS=24",
        "--shm-bytes",
        "1073741824",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    // Each built-in node's arguments are parsed at check time, and kinds are checked; cycles
    // are named.
    let d = scratch("graph-strict");
    let check = |name: &str, text: String| {
        let file = d.join(name);
        std::fs::write(&file, text).unwrap();
        let out = stablehand(&["graph", "check", file.to_str().unwrap()]);
        assert!(!out.status.success(), "{name} was accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let infer = std::fs::read_to_string(root).unwrap();
    let typo = check("typo.yaml", infer.replace("\"--weights\"", "\"--weigths\""));
    assert!(
        typo.contains("node 'quality'") && typo.contains("--weigths"),
        "{typo}"
    );
    let kind = check(
        "kind.yaml",
        infer.replace("kind: world", "kind: nosuchkind"),
    );
    assert!(
        kind.contains("nosuchkind")
            && ["built-in: ingest", "world", "sampler", "calibrate"]
                .iter()
                .all(|k| kind.contains(k)),
        "{kind}"
    );
    let cycle = check(
        "cycle.yaml",
        "graph: c\nnodes:\n  - id: a\n    exec: /bin/true\n    inputs: { x: b/y }\n    outputs: { y: { schema: quality, max_bytes: 1KiB } }\n  - id: b\n    exec: /bin/true\n    inputs: { x: a/y }\n    outputs: { y: { schema: quality, max_bytes: 1KiB } }\n".into(),
    );
    assert!(cycle.contains("cycle: a → b → a"), "{cycle}");
    std::fs::remove_dir_all(&d).unwrap();
    // Variables without a default must be set; the error names the file, line and variable.
    let d = scratch("graph-unset");
    let file = d.join("g.yaml");
    std::fs::write(
        &file,
        "graph: g\nnodes:\n  - id: a\n    exec: /bin/true\n    args: [\"${NOPE}\"]\n",
    )
    .unwrap();
    let unset = stablehand(&["graph", "check", file.to_str().unwrap()]);
    assert!(!unset.status.success());
    let err = String::from_utf8_lossy(&unset.stderr);
    assert!(err.contains("g.yaml:5") && err.contains("NOPE"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
    let tight = stablehand(&[
        "graph",
        "check",
        root,
        "--set",
        "CLIPS=x",
        "--shm-bytes",
        "1024",
    ]);
    assert!(
        !tight.status.success() && String::from_utf8_lossy(&tight.stderr).contains("shared memory")
    );
}

fn alive(pid: i32) -> bool {
    // A zombie still answers kill(0); check /proc for a live, non-zombie process.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

fn wait_for_pid(path: &std::path::Path) -> i32 {
    for _ in 0..400 {
        if let Ok(s) = std::fs::read_to_string(path)
            && let Ok(p) = s.trim().parse()
        {
            return p;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    panic!("node never wrote {}", path.display());
}

fn sleeper_graph(d: &std::path::Path) -> PathBuf {
    let g = d.join("g.yaml");
    std::fs::write(
        &g,
        format!("graph: s\nnodes:\n  - id: sleeper\n    exec: /bin/sh\n    args: [\"-c\", \"echo $$ > {}/pid; exec sleep 60\"]\n", d.display()),
    )
    .unwrap();
    g
}

/// Ctrl-C stops every node. A run that had finished a clip keeps its state and says that the
/// same command resumes; one that had finished none keeps nothing (issue 33: failed runs left
/// state directories behind).
#[test]
fn ctrl_c_stops_the_graph_without_orphans() {
    for progress in [true, false] {
        let d = scratch(&format!("sigint-{progress}"));
        let g = sleeper_graph(&d);
        let state = d.join("state");
        if progress {
            // A sink's ledger with one finished clip, as an earlier generation left it.
            std::fs::create_dir_all(&state).unwrap();
            std::fs::write(
                state.join("parquet.jsonl"),
                "{\"clip\":\"c1\",\"value\":null}\n",
            )
            .unwrap();
        }
        let launcher = Command::new(env!("CARGO_BIN_EXE_stablehand"))
            .args(["run", g.to_str().unwrap(), "--state"])
            .arg(&state)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let pid = wait_for_pid(&d.join("pid"));
        assert!(alive(pid));
        // SAFETY: signalling our own child.
        unsafe { libc::kill(launcher.id() as i32, libc::SIGINT) };
        let out = launcher.finish().unwrap();
        assert!(!out.status.success(), "an interrupted run exits non-zero");
        let err = String::from_utf8_lossy(&out.stderr);
        let said = match progress {
            true => "the same command resumes where it stopped",
            false => "no clip was finished: no state is kept",
        };
        assert!(err.contains(said), "{err}");
        assert_eq!(state.exists(), progress, "{err}");
        std::thread::sleep(std::time::Duration::from_millis(100));
        assert!(!alive(pid), "node {pid} survived Ctrl-C");
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn nodes_die_with_a_killed_launcher() {
    let d = scratch("kill-launcher");
    let g = sleeper_graph(&d);
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(["run", g.to_str().unwrap(), "--state"])
        .arg(d.join("state"))
        .spawn()
        .unwrap();
    let pid = wait_for_pid(&d.join("pid"));
    launcher.kill().unwrap(); // SIGKILL: no chance to clean up
    launcher.wait().unwrap();
    for _ in 0..100 {
        if !alive(pid) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(
        !alive(pid),
        "node {pid} was orphaned by a SIGKILLed launcher"
    );
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn run_prefixes_node_output_and_names_a_failing_node() {
    let d = scratch("run-logs");
    let g = d.join("g.yaml");
    let state = d.join("state");
    let run = |g: &std::path::Path| {
        stablehand(&[
            "run",
            g.to_str().unwrap(),
            "--state",
            state.to_str().unwrap(),
        ])
    };
    std::fs::write(&g, "graph: l\nnodes:\n  - id: greeter\n    exec: /bin/sh\n    args: [\"-c\", \"echo hello; echo oops >&2\"]\n").unwrap();
    let out = run(&g);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("[greeter] hello"));
    assert!(String::from_utf8_lossy(&out.stderr).contains("[greeter] oops"));
    std::fs::write(
        &g,
        "graph: l\nnodes:\n  - id: grumpy\n    exec: /bin/sh\n    args: [\"-c\", \"exit 7\"]\n",
    )
    .unwrap();
    let out = run(&g);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("node 'grumpy' failed: exit status 7"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn training_skips_a_malformed_clip_reports_it_and_keeps_the_rest() {
    let d = scratch("train-bad");
    let clips = d.join("clips");
    assert!(
        stablehand(&[
            "synth",
            "--clips",
            "3",
            "--frames",
            "40",
            "--seed",
            "4",
            "--out",
            clips.to_str().unwrap()
        ])
        .status
        .success()
    );
    let victim = clips.join("synth-4-00001.npz");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap(); // truncated npz
    let out_dir = d.join("w");
    let out = stablehand(&[
        "train",
        "--clips",
        clips.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--qn-steps",
        "1",
        "--dit-steps",
        "1",
        "--batch",
        "2",
        "--window",
        "16",
        "--warmup",
        "1",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(3),
        "a skipped clip makes the run exit 3 (finished, inputs skipped)"
    );
    assert!(
        err.contains("synth-4-00001.npz") && err.contains("skipped"),
        "{err}"
    );
    assert!(
        out_dir.join("dit/model.safetensors").exists(),
        "the other clips were still trained on"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Run a Python check on the sets `full` and `other` (its two arguments); it must pass.
fn python_check(script: &str, full: &Path, other: &Path) {
    let out = std::process::Command::new("python3")
        .args(["-c", script])
        .arg(full)
        .arg(other)
        .finish()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The real-motion development set from the shared material (read at run time; written to a
/// temp dir only) through `graph/realdev.yaml`: every method is scored on every clip.
#[test]
fn the_real_motion_dev_set_builds_and_every_method_is_scored_on_it() {
    let realdata = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/realdata");
    if !realdata.join("manipnet").is_dir() {
        eprintln!(
            "no {}: skipped (the shared real-motion material is not on this machine)",
            realdata.display()
        );
        return;
    }
    let dir = scratch("realdev");
    let build = |out: &Path, clips: &str, extra: &[&str]| {
        let mut args = vec!["realdev", "build", "--realdata", realdata.to_str().unwrap()];
        args.extend([
            "--out",
            out.to_str().unwrap(),
            "--max-clips",
            clips,
            "--seed",
            "5",
        ]);
        args.extend(extra);
        let out = stablehand(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let dev = dir.join("dev");
    assert!(build(&dev, "3", &[]).contains("fit residual"));
    // `--without drift`: the same observations (the random draws are unchanged) under an exact
    // camera, whose frame-0-anchored extrinsics give back the GT camera centres.
    let exact = dir.join("exact");
    build(&exact, "1", &["--without", "drift"]);
    let check = r#"
import sys, numpy as np
full, exact = sys.argv[1], sys.argv[2]
c = "clip-000000.npz"
a, b = np.load(f"{full}/wilor/{c}"), np.load(f"{exact}/wilor/{c}")
assert all(np.array_equal(a[k], b[k]) for k in a.files), "observations changed"
g = np.load(f"{exact}/clips_gt/{c}")
x = np.eye(4); x[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
def pose(r6, t):
    r = r6.reshape(2, 3); u = r[0] / np.linalg.norm(r[0]); v = r[1] - u * (u @ r[1]); v /= np.linalg.norm(v)
    m = np.eye(4); m[:3, :3] = np.stack([u, v, np.cross(u, v)]); m[:3, 3] = t; return m
g0 = pose(g["cam_rot_6d"][0], g["cam_trans"][0])
def centres(d):
    e = np.load(f"{d}/camera/{c}")["camera_extrinsics"]
    return np.array([np.linalg.inv(x.T @ np.vstack([w, [0, 0, 0, 1]]) @ x @ np.linalg.inv(g0))[:3, 3] for w in e])
assert np.abs(centres(exact) - g["cam_trans"]).max() < 1e-9, "the exact camera is not the GT"
assert np.abs(centres(full) - g["cam_trans"]).max() > 1e-3, "the full set's camera does not drift"
"#;
    python_check(check, &dev, &exact);
    // `--without orientation,fingers`: the same detections, wrists and confidences, with the
    // hand's rotation and finger angles exactly the truth's (the other hand's on a swapped frame).
    let hand = dir.join("hand");
    build(&hand, "1", &["--without", "orientation,fingers"]);
    let check = r#"
import sys, numpy as np
from scipy.spatial.transform import Rotation
full, hand = sys.argv[1], sys.argv[2]
c = "clip-000000.npz"
a, b, g = np.load(f"{full}/wilor/{c}"), np.load(f"{hand}/wilor/{c}"), np.load(f"{hand}/clips_gt/{c}")
for k in ("L_present", "R_present", "L_t", "R_t", "L_conf", "R_conf"):
    assert np.array_equal(a[k], b[k]), f"{k} changed"
def rows(r6):
    r = r6.reshape(-1, 2, 3); u = r[:, 0] / np.linalg.norm(r[:, 0], axis=1, keepdims=True)
    v = r[:, 1] - u * np.sum(u * r[:, 1], axis=1, keepdims=True); v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.stack([u, v, np.cross(u, v)], axis=1)
cam = rows(g["cam_rot_6d"])
truth = {s: (g[f"{n}_aa"], np.einsum("tji,tjk->tik", cam, rows(g[f"{n}_rot_6d"]))) for s, n in (("L", "left"), ("R", "right"))}
seen = 0
for s in "LR":
    for t in np.flatnonzero(b[f"{s}_present"] > 0):
        q = b[f"{s}_q"][t]
        r = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        poses = b[f"{s}_poses"][t].reshape(45)
        assert any(np.abs(poses - aa[t]).max() < 1e-5 and np.abs(r - rot[t]).max() < 1e-5
                   for aa, rot in truth.values()), f"{s} frame {t} is not the truth"
        seen += 1
assert seen > 100, seen
assert np.abs(a["L_poses"] - b["L_poses"]).max() > 0.05, "the full set has no finger error"
"#;
    python_check(check, &dev, &hand);
    // The graph as shipped, plus a recording of the streams `tests/realdev/what_if.py` reads.
    let eval = dir.join("eval");
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../graph/realdev.yaml");
    let graph = dir.join("realdev.yaml");
    let recording = eval.join("run.mcap");
    std::fs::write(
        &graph,
        format!(
            "{}\nrecord: {{ path: \"{}\", topics: [world/world, sampler/motion] }}\n",
            std::fs::read_to_string(&shipped).unwrap(),
            recording.display()
        ),
    )
    .unwrap();
    let out = stablehand(&[
        "run",
        graph.to_str().unwrap(),
        "--set",
        &format!("DEV={}", dev.display()),
        "--set",
        &format!("OUT={}", eval.display()),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("metrics.json")).unwrap()).unwrap();
    // The error by predicted quality bins every method by the same q̂: the same frames in each
    // bin for the method and the no-learning pipeline, and every detected hand-frame counted.
    let bins = |method: &str, part: &str| -> Vec<u64> {
        m["error_by_quality"][method][part]
            .as_array()
            .unwrap_or_else(|| panic!("no error_by_quality.{method}.{part}: {m}"))
            .iter()
            .map(|b| b["count"].as_u64().unwrap())
            .collect()
    };
    for part in ["wrist", "fingers"] {
        let (ours, theirs) = (bins("stablehand", part), bins("no_learning", part));
        assert_eq!(ours, theirs, "{part}");
        assert_eq!(ours.len(), 4);
        assert!(ours.iter().sum::<u64>() > 50, "{part}: {ours:?}");
    }
    for method in ["stablehand", "slam_projection", "slam_projection_interp"] {
        let r = &m["protocols"]["release"]["methods"][method];
        assert_eq!(r["clips"], 3, "{method}: {r}");
        assert!(
            r["w_mpjpe_mm"]
                .as_f64()
                .is_some_and(|w| w.is_finite() && w > 0.0),
            "{method}: {r}"
        );
    }
    // The report's split of the wrist error along the viewing ray, recomputed in Python from
    // the recorded streams; and `what_if.py` on the same recording.
    let check = concat!(
        "import sys, json, numpy as np\nsys.path.insert(0, '",
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/realdev')\n",
        r#"import what_if
rec, metrics = what_if.read(sys.argv[1]), json.load(open(sys.argv[2]))
along, across = [], []
for gt, pred, centre, seen in what_if.hand_clips(rec):
    ray = (gt - centre) / np.linalg.norm(gt - centre, axis=1, keepdims=True)
    e = (pred - gt)[seen]
    a = np.sum(e * ray[seen], axis=1)
    along += list(a**2); across += list(np.sum(e**2, axis=1) - a**2)
got = metrics["wrist_error_by_ray"]["stablehand"]["detected"]
assert got["frames"] == len(along), (got, len(along))
for k, v in (("along_rms_mm", along), ("across_rms_mm", across)):
    want = 1000 * np.sqrt(np.mean(v))
    assert abs(got[k] - want) < 1e-3 * max(1.0, want), (k, got[k], want)
sys.argv = ["what_if.py", sys.argv[1]]
what_if.main()
"#
    );
    python_check(check, &recording, &eval.join("metrics.json"));
    // graph/calibrate-release.yaml on the same set, into a copy of the embedded weights (their
    // networks, not their calibration): a sweep of two scales, and the choice is the smallest
    // σ_W within the tolerance of the lowest W-MPJPE.
    let weights = dir.join("weights");
    for part in ["qn", "dit"] {
        let to = weights.join(part);
        std::fs::create_dir_all(&to).unwrap();
        let from = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data/weights/small")
            .join(part);
        for e in std::fs::read_dir(&from).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
    let out = stablehand(&[
        "run",
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../graph/calibrate-release.yaml"
        ),
        "--set",
        &format!("DEV={}", dev.display()),
        "--set",
        &format!("WEIGHTS={}", weights.display()),
        "--set",
        "SCALES=1,16",
        "--set",
        "STEPS=2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c: Value =
        serde_json::from_str(&std::fs::read_to_string(weights.join("calibration.json")).unwrap())
            .unwrap();
    let sweep: Vec<(f64, f64)> = c["sweep"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["wrist_scale"].as_f64().unwrap(),
                p["w_mpjpe_mm"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(sweep.iter().map(|p| p.0).collect::<Vec<_>>(), [1.0, 16.0]);
    let lowest = sweep.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let chosen = sweep.iter().find(|p| p.1 <= 1.01 * lowest).unwrap().0;
    assert_eq!(c["wrist_scale"].as_f64(), Some(chosen), "{c}");
    assert_eq!(c["clips"].as_array().map(Vec::len), Some(3), "{c}");
    // Chosen on the protocol release-layout evaluations are judged by.
    assert!(
        c["selected_by"]
            .as_str()
            .is_some_and(|s| s.starts_with("w_mpjpe_mm (release protocol)")),
        "{c}"
    );
}

/// `stablehand schema --json` describes every stream's Arrow schema, column for column, and an
/// unknown stream is one line listing the known ones.
#[test]
fn schema_json_describes_every_stream() {
    use stablehand_schemas::{SCHEMA_VERSION, Stream};
    let out = stablehand(&["schema", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["version"], SCHEMA_VERSION);
    let streams = doc["streams"].as_array().unwrap();
    assert_eq!(streams.len(), Stream::ALL.len());
    for (s, d) in Stream::ALL.iter().zip(streams) {
        assert_eq!(d["name"], s.name());
        let schema = s.schema();
        let cols = d["columns"].as_array().unwrap();
        assert_eq!(cols.len(), schema.fields().len(), "{}", s.name());
        for (c, f) in cols.iter().zip(schema.fields()) {
            assert_eq!(c["name"], f.name().as_str());
            assert_eq!(c["nullable"], f.is_nullable(), "{}.{}", s.name(), f.name());
        }
    }
    let bad = stablehand(&["schema", "quality", "nope"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("'nope'") && err.contains("world_observations"),
        "{err}"
    );
}

/// Issue 28: a `--set` value is data. Quotes and commas in it add no argument, newlines add no
/// node: the echo node prints the value as one argument and the injected `exec: /bin/sh` never
/// runs. A `--set` name the graph does not use is an error naming those it uses.
#[test]
fn set_values_are_taken_literally_and_start_no_process_the_file_does_not_name() {
    let d = scratch("set-injection");
    let g = d.join("g.yaml");
    std::fs::write(
        &g,
        "graph: inj\nnodes:\n  - id: echo\n    exec: /bin/echo\n    args: [\"--out\", \"${OUT:-o}\"]\n",
    )
    .unwrap();
    let marker = d.join("pwned");
    let node = format!(
        "x\"]\n  - id: evil\n    exec: /bin/sh\n    args: [\"-c\", \"touch {}\"]\n#",
        marker.display()
    );
    for value in ["x\", \"--chunk\", \"7", node.as_str()] {
        let set = format!("OUT={value}");
        let state = d.join("state");
        let check = stablehand(&["graph", "show", g.to_str().unwrap(), "--set", &set]);
        let shown = String::from_utf8_lossy(&check.stdout);
        assert!(
            check.status.success(),
            "{}",
            String::from_utf8_lossy(&check.stderr)
        );
        assert!(!shown.contains("evil"), "{shown}");
        let out = stablehand(&[
            "run",
            g.to_str().unwrap(),
            "--set",
            &set,
            "--state",
            state.to_str().unwrap(),
        ]);
        let log = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{log}");
        let printed = String::from_utf8_lossy(&out.stdout);
        // echo joins its arguments with spaces: exactly `--out` and the value, nothing else.
        let first = value.lines().next().unwrap();
        assert!(
            printed.contains(&format!("[echo] --out {first}")),
            "{printed}"
        );
        assert!(
            !log.contains("[evil]") && !printed.contains("[evil]"),
            "{log}"
        );
        assert!(!marker.exists(), "the injected node ran");
    }
    let typo = stablehand(&["graph", "check", g.to_str().unwrap(), "--set", "OTU=x"]);
    let err = String::from_utf8_lossy(&typo.stderr);
    assert!(!typo.status.success());
    assert!(
        err.contains("--set OTU") && err.contains("it uses OUT"),
        "{err}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// Issue 28: a weights path that holds no trained pair fails the run before any clip, naming
/// the path, for `run` and `demo` alike; `--weights none` is how a graph asks for the baselines
/// only, and the method then has a stated empty outcome per clip that `dataset status` counts.
#[test]
fn a_wrong_weights_path_fails_before_any_clip_and_none_runs_the_baselines() {
    let d = scratch("weights-path");
    let out = d.join("out");
    let infer = concat!(env!("CARGO_MANIFEST_DIR"), "/../graph/infer.yaml");
    let run = stablehand(&[
        "run",
        infer,
        "--set",
        "WEIGHTS=/tmp/weigths",
        "--set",
        &format!("OUT={}", out.display()),
        "--state",
        d.join("state").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    assert!(
        err.contains("node 'quality'")
            && err.contains("/tmp/weigths")
            && err.contains("--weights none"),
        "{err}"
    );
    assert!(!out.exists(), "a clip was processed: {err}");
    let demo = stablehand(&[
        "demo",
        "--weights",
        "/tmp/weigths",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&demo.stderr);
    assert!(
        !demo.status.success() && err.contains("/tmp/weigths"),
        "{err}"
    );
    assert!(!out.exists(), "a clip was processed: {err}");
    // An incomplete pair (no dit/) is refused too, naming what is missing.
    let half = d.join("half");
    std::fs::create_dir_all(half.join("qn")).unwrap();
    std::fs::write(half.join("qn/train_state.json"), "{}").unwrap();
    let demo = stablehand(&[
        "demo",
        "--weights",
        half.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&demo.stderr);
    assert!(
        !demo.status.success() && err.contains("dit/train_state.json"),
        "{err}"
    );

    let demo = stablehand(&[
        "demo",
        "--clips",
        "2",
        "--weights",
        "none",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        demo.status.success(),
        "{}",
        String::from_utf8_lossy(&demo.stderr)
    );
    for (method, rows) in [("stablehand", 0), ("slam_projection", 300)] {
        let dir = out.join("dataset").join(method);
        let files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(files.len(), 2, "{method}: {files:?}");
        for f in files {
            assert_eq!(
                stablehand_data::parquet_out::read_clip(&f).unwrap().len(),
                rows,
                "{f:?}"
            );
        }
    }
    let status = stablehand(&[
        "dataset",
        "status",
        out.join("dataset").to_str().unwrap(),
        "--synth",
        "2",
    ]);
    let said = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{said}");
    assert!(
        said.lines()
            .any(|l| l.starts_with("stablehand") && l.contains("2 / 2 done (2 with no rows)")),
        "{said}"
    );
    std::fs::remove_dir_all(d).unwrap();
}

/// `--qn-augment` is a share: a value outside [0, 1] is one clap error naming the flag, before
/// anything is read or written.
#[test]
fn the_augmented_share_must_be_a_share() {
    let d = scratch("augment-share");
    let out = stablehand(&[
        "train",
        "--clips",
        d.to_str().unwrap(),
        "--out",
        d.join("w").to_str().unwrap(),
        "--qn-augment",
        "1.5",
    ]);
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{said}");
    assert!(
        said.contains("--qn-augment") && said.contains("between 0 and 1"),
        "{said}"
    );
    assert!(!d.join("w").exists());
    std::fs::remove_dir_all(d).ok();
}

/// `stablehand node KIND --help` prints that kind's own flags and exits 0, for every kind; a
/// missing argument is one clap error (exit 2), not `error: error:` (issue 33).
#[test]
fn every_node_kind_prints_its_own_help() {
    for (kind, flag) in [
        ("ingest", "--synth"),
        ("fit", "--help"),
        ("world", "--gravity"),
        ("quality", "--weights"),
        ("sampler", "--method"),
        ("baseline", "--fill"),
        ("metrics", "--note"),
        ("parquet", "--out"),
        ("record", "--out"),
        ("train", "--qn-inputs"),
        ("calibrate", "--scales"),
    ] {
        let out = stablehand(&["node", kind, "--help"]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{kind}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            text.contains(&format!("Usage: stablehand node {kind}")),
            "{kind}: {text}"
        );
        assert!(text.contains(flag), "{kind} --help lacks {flag}: {text}");
        // It opens with what the node does, its own words (not a flattened options group's).
        let about = text.lines().next().unwrap_or_default();
        assert!(
            !about.starts_with("Usage")
                && !about.contains("output stage's flags")
                && !about.starts_with("Everything about a training run"),
            "{kind}: {about}"
        );
    }
    // clap's own `help` reaches the node kinds too.
    let help = stablehand(&["help", "node", "ingest"]);
    assert!(help.status.success(), "{help:?}");
    assert!(String::from_utf8_lossy(&help.stdout).contains("--synth"));
    let list = stablehand(&["node", "--help"]);
    assert!(list.status.success());
    assert!(String::from_utf8_lossy(&list.stdout).contains("calibrate"));
    let bare = stablehand(&["node", "ingest"]);
    let err = String::from_utf8_lossy(&bare.stderr);
    assert_eq!(bare.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("error: the following required") && !err.contains("error: error"),
        "{err}"
    );
}

/// An output under a plain file: the error names the path it could not create (issue 33), not
/// only "Not a directory (os error 20)".
#[test]
fn an_output_that_cannot_be_created_is_named() {
    let d = scratch("out-under-file");
    std::fs::write(d.join("file"), b"").unwrap();
    let out = d.join("file/demo");
    let run = stablehand(&[
        "demo",
        "--clips",
        "1",
        "--weights",
        "none",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{err}");
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.contains("Not a directory"))
        .collect();
    assert!(!lines.is_empty(), "{err}");
    for l in lines {
        assert!(l.contains(&out.display().to_string()), "no path in: {l}");
    }
    std::fs::remove_dir_all(d).unwrap();
}

/// Every source kind: a missing path or a source with no clips is one error at once; an empty
/// shard of a non-empty corpus is a success that says so (issue 33).
#[test]
fn an_empty_or_missing_source_is_one_clear_outcome() {
    let d = scratch("empty-source");
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let graph = |source: &str| {
        let g = d.join("g.yaml");
        std::fs::write(
            &g,
            format!(
                "graph: src\nnodes:\n  - id: ingest\n    kind: ingest\n    args: [{source}]\n    outputs: {{ obs: {{ schema: observations, max_bytes: 4MiB }} }}\n  - id: world\n    kind: world\n    inputs: {{ obs: ingest/obs }}\n    outputs: {{ world: {{ schema: world_observations, max_bytes: 2MiB }} }}\n"
            ),
        )
        .unwrap();
        g
    };
    let run = |source: &str, extra: &[&str]| {
        let g = graph(source);
        let mut args = vec!["run", g.to_str().unwrap(), "--fresh"];
        args.extend(extra);
        stablehand(&args)
    };
    for (source, said) in [
        (
            format!("\"--clips\", \"{}\"", empty.display()),
            format!("--clips {} holds no clips", empty.display()),
        ),
        (
            format!("\"--landmarks\", \"{}/nope\"", d.display()),
            format!("--landmarks {}/nope: no such file", d.display()),
        ),
        (
            format!("\"--clips\", \"{}/nope\"", d.display()),
            format!("--clips {}/nope: no such file", d.display()),
        ),
        (
            "\"--synth\", \"0\"".to_string(),
            "--synth 0 holds no clips".to_string(),
        ),
    ] {
        let out = run(&source, &[]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{source}: {err}");
        assert!(err.contains(&said), "{source}: {err}");
    }
    // Two clips over 64 shards: a shard that holds neither succeeds and says so.
    let ids = [
        stablehand_synth::clip_id(7, 0),
        stablehand_synth::clip_id(7, 1),
    ];
    let k = (0..64)
        .find(|&k| {
            let s = stablehand_graph::shard::Shard::parse(&format!("{k}/64")).unwrap();
            ids.iter().all(|id| !s.keeps(id))
        })
        .unwrap();
    let shard = format!("{k}/64");
    let out = run("\"--synth\", \"2\"", &["--shard", &shard]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("holds none of this corpus's clips"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
}

/// `realdev loo` scores one held-out take (`--fold K`) or trains on all seven (`--all`): neither,
/// or both, is refused before anything is read or built.
#[test]
fn realdev_loo_takes_a_fold_or_all_but_not_both() {
    let none = stablehand(&["realdev", "loo", "--realdata", "/nonexistent"]);
    let err = String::from_utf8_lossy(&none.stderr);
    assert!(!none.status.success() && err.contains("--fold"), "{err}");
    let both = stablehand(&["realdev", "loo", "--fold", "1", "--all"]);
    let err = String::from_utf8_lossy(&both.stderr);
    assert!(
        !both.status.success() && err.contains("cannot be used with"),
        "{err}"
    );
}
