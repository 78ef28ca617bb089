//! `stablehand release` against dumps of the official PyTorch code (`tests/fixtures/release/`,
//! made by `make_fixtures.py` from the release itself): every module and a 20-step solve, and
//! the errors a porter meets. More dump directories of the same layout can be checked with
//! `STABLEHAND_RELEASE_FIXTURES=dir1:dir2 cargo test --test integration release`.

use crate::bounded::Bounded;
use stablehand_data::Npz;
use stablehand_data::array::{Array, Dtype};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn stablehand(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .args(args)
        .finish()
        .expect("run stablehand")
}

fn fixtures() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/release");
    let mut dirs = vec![root.join("scene"), root.join("plain")];
    if let Ok(extra) = std::env::var("STABLEHAND_RELEASE_FIXTURES") {
        dirs.extend(std::env::split_paths(&extra).filter(|p| p.join("dit").is_dir()));
    }
    dirs
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stablehand-release-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every array of `want` is in `got` with its shape, and |got − want| ≤ tol·max(1, max|want|).
fn assert_close(got: &Path, want: &Path, tol: f64) {
    let (got, want) = (Npz::read(got).unwrap(), Npz::read(want).unwrap());
    for (key, w) in &want.arrays {
        let g = got.get(key).unwrap();
        assert_eq!(g.shape, w.shape, "{}: {key}", want.file);
        assert_eq!(g.dtype, Dtype::F32, "{key}");
        let (g, w) = (g.as_f64().unwrap(), w.as_f64().unwrap());
        let scale = w.iter().fold(1f64, |m, x| m.max(x.abs()));
        let worst = g
            .iter()
            .zip(w)
            .map(|(a, b)| {
                if a.is_nan() && b.is_nan() {
                    0.0
                } else {
                    (a - b).abs()
                }
            })
            .fold(0f64, f64::max);
        assert!(
            worst <= tol * scale,
            "{}: {key} differs by {worst:e} (scale {scale:e}, tolerance {tol:e})",
            want.file
        );
    }
}

#[test]
fn the_harness_reproduces_the_official_modules_and_a_20_step_solve() {
    let out = scratch("parity");
    for dir in fixtures() {
        let name = dir.file_name().unwrap().to_string_lossy().to_string();
        let s = |p: &str| dir.join(p).to_string_lossy().to_string();
        for (cmd, model, flag, tol) in [
            ("qn", s("qn/model.pt"), "--qn", 1e-5),
            ("gate", s("dit"), "--dit", 1e-5),
            ("dit", s("dit"), "--dit", 1e-5),
            ("solve", s("dit"), "--dit", 1e-4),
        ] {
            let got = out.join(format!("{name}-{cmd}.npz"));
            ok(&stablehand(&[
                "release",
                cmd,
                flag,
                &model,
                "--inputs",
                &s(&format!("{cmd}_in.npz")),
                "--out",
                got.to_str().unwrap(),
            ]));
            assert_close(&got, &dir.join(format!("{cmd}_out.npz")), tol);
        }
    }
}

#[test]
fn info_derives_the_configuration_and_lists_what_it_ignores() {
    let dir = &fixtures()[0];
    let out = stablehand(&[
        "release",
        "info",
        "--dit",
        dir.join("dit").to_str().unwrap(),
        "--qn",
        dir.join("qn/model.pt").to_str().unwrap(),
        "--json",
    ]);
    ok(&out);
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap();
    let args: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("dit/args.json")).unwrap()).unwrap();
    let cfg = &info["dit"]["config"];
    assert_eq!(cfg["layers"], args["layers"]);
    assert_eq!(cfg["heads"], args["heads"]);
    assert_eq!(cfg["scene_dim"], args["scene_feat_dim"]);
    assert_eq!(info["dit"]["quality_gate"]["visual"], args["visual_dim"]);
    let ignored = info["dit"]["ignored"].to_string();
    assert!(
        ignored.contains("proj_in.weight") && ignored.contains("quality_net"),
        "{ignored}"
    );
    // Parameter counts as torch counted them when it made the fixture.
    let counts = meta.to_string();
    for n in [&info["dit"]["parameters"]["dit"], &info["qn"]["parameters"]] {
        assert!(counts.contains(&n.to_string()), "{n} not among {counts}");
    }
}

/// A copy of a fixture's DiT directory with `args.json` edited.
fn with_args(
    name: &str,
    edit: impl Fn(&mut serde_json::Map<String, serde_json::Value>),
) -> PathBuf {
    let src = fixtures()[0].join("dit");
    let dir = scratch(name);
    for f in ["model.pt", "mean.pt", "std.pt"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    let mut args: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(src.join("args.json")).unwrap()).unwrap();
    edit(&mut args);
    std::fs::write(dir.join("args.json"), serde_json::to_string(&args).unwrap()).unwrap();
    dir
}

fn fails_with(args: &[String], needles: &[&str]) {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = stablehand(&args);
    assert!(!out.status.success(), "{args:?} should fail");
    let err = String::from_utf8_lossy(&out.stderr);
    for n in needles {
        assert!(err.contains(n), "{args:?}: {n:?} not in {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_checkpoints_and_inputs_get_errors_that_name_the_culprit() {
    let fx = &fixtures()[0];
    let inputs = fx.join("dit_in.npz");
    let out = scratch("errors");
    let o = out.join("o.npz");
    let run = |dit: &Path, inputs: &Path| -> Vec<String> {
        [
            "release",
            "dit",
            "--dit",
            dit.to_str().unwrap(),
            "--inputs",
            inputs.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };

    // Options the release refuses.
    let d = with_args("unsupported", |a| {
        a.insert("presence_head".into(), true.into());
    });
    fails_with(&run(&d, &inputs), &["presence_head"]);
    let d = with_args("order", |a| {
        a.insert("cross_attn_order".into(), "obs,head".into());
    });
    fails_with(&run(&d, &inputs), &["cross_attn_order"]);

    // Not a torch checkpoint: an .npz is a zip without data.pkl.
    let d = with_args("notpt", |_| {});
    std::fs::copy(&inputs, d.join("model.pt")).unwrap();
    fails_with(&run(&d, &inputs), &["model.pt", "data.pkl"]);
    std::fs::write(d.join("model.pt"), b"garbage").unwrap();
    fails_with(&run(&d, &inputs), &["model.pt", "not a PyTorch zip"]);

    // A QN file where the DiT is expected: no 'model' entry.
    let d = with_args("qn-as-dit", |_| {});
    std::fs::copy(fx.join("qn/model.pt"), d.join("model.pt")).unwrap();
    fails_with(&run(&d, &inputs), &["model.pt", "'model'"]);

    // Inputs: a missing key, a wrong shape, a non-f32 array.
    let dit = fx.join("dit");
    let original = Npz::read(&inputs).unwrap();
    for (what, edit, needles) in [
        (
            "missing",
            Box::new(|n: &mut Npz| {
                n.arrays.remove("betas");
            }) as Box<dyn Fn(&mut Npz)>,
            vec!["'betas'"],
        ),
        (
            "shape",
            Box::new(|n: &mut Npz| {
                n.insert("betas", Array::num(&[2, 10], Dtype::F32, vec![0.0; 20]));
            }),
            vec!["'betas'", "[2, 10]", "20"],
        ),
        (
            "dtype",
            Box::new(|n: &mut Npz| {
                let a = n.get("timestep").unwrap().clone();
                n.insert(
                    "timestep",
                    Array::f64(&a.shape, a.as_f64().unwrap().to_vec()),
                );
            }),
            vec!["'timestep'", "float32"],
        ),
    ] {
        let mut npz = original.clone();
        edit(&mut npz);
        let path = out.join(format!("{what}.npz"));
        npz.write(&path).unwrap();
        fails_with(&run(&dit, &path), &needles);
    }
    assert!(!o.exists(), "no output is written when a command fails");
}

/// A release cache of `clips` clips with scene width 12 and visual width 8 (the `scene`
/// fixture checkpoint's), written by `tests/python/make_release_clip.py`.
fn release_caches(name: &str, clips: usize, frames: usize) -> PathBuf {
    let dir = scratch(name);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/python/make_release_clip.py");
    for i in 0..clips {
        let out = Command::new("python3")
            .arg(&script)
            .arg(&dir)
            .args([
                &format!("clip-{i:06}"),
                &frames.to_string(),
                &(i + 3).to_string(),
                "12",
                "8",
            ])
            .finish()
            .expect("python3");
        ok(&out);
    }
    dir
}

fn run_release_graph(data: &Path, out: &Path) -> Output {
    let ckpt = fixtures()[0].join("dit");
    let graph = Path::new(env!("CARGO_MANIFEST_DIR")).join("../graph/release.yaml");
    let set = |k: &str, v: &Path| format!("{k}={}", v.display());
    Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .arg("run")
        .arg(&graph)
        .args(["--set", &set("DATA", data)])
        .args(["--set", &set("CAMERA", &data.join("camera"))])
        .args(["--set", &set("CKPT", &ckpt)])
        .args(["--set", &set("OUT", out)])
        .finish()
        .expect("run stablehand")
}

#[test]
fn graph_release_runs_a_release_checkpoint_from_the_caches_to_parquet_and_metrics() {
    let (clips, frames) = (3, 24);
    let data = release_caches("graph", clips, frames);
    // One clip without its GT shape: reported and skipped by the release nodes, the others go on.
    let broken = data.join("clips_gt/clip-000002.npz");
    let out = Command::new("python3")
        .args(["-c", "import numpy as np, sys; z = dict(np.load(sys.argv[1])); z.pop('left_betas'); z.pop('right_betas'); np.savez(sys.argv[1], **z)"])
        .arg(&broken)
        .finish()
        .unwrap();
    ok(&out);
    let dir = data.join("out");
    let run = run_release_graph(&data, &dir);
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(
        log.contains("clip-000002") && log.contains("betas"),
        "{log}"
    );

    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    let release = &m["protocols"]["release"]["methods"];
    for method in ["stablehand", "slam_projection_interp"] {
        let w = release[method]["w_mpjpe_mm"].as_f64();
        assert!(
            w.is_some_and(f64::is_finite),
            "{method}: {}",
            release[method]
        );
    }
    // The dataset: both hands of every frame of the two good clips for the released method, with
    // the released QN's q, read back by pyarrow.
    let check = r#"
import sys, pyarrow.parquet as pq, glob
rows = 0
for f in sorted(glob.glob(sys.argv[1] + "/stablehand/*.parquet")):
    t = pq.read_table(f).to_pydict()
    ours = [i for i, m in enumerate(t["method"]) if m == "stablehand"]
    rows += len(ours)
    assert all(0.0 <= t["quality_wrist"][i] <= 1.0 for i in ours)
print(rows)
"#;
    let out = Command::new("python3")
        .args(["-c", check])
        .arg(dir.join("dataset"))
        .finish()
        .unwrap();
    ok(&out);
    let rows: usize = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    assert_eq!(
        rows,
        2 * frames * 2,
        "two clips × {frames} frames × two hands"
    );
}
