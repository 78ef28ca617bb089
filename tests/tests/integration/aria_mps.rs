//! A Project Aria MPS folder written by Python in the real formats (hand tracking, closed-loop
//! trajectory, online calibration): the reader recovers what scipy computed independently — each
//! hand's wrist in the world through the RGB camera's frame and its track, the camera's pose,
//! which hands were tracked, a tracking dropout as frames with no hand — and a folder with a
//! missing file says which.

use stablehand_data::aria::read_mps;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::state::split_hands;
use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture(name: &str, extra: &[&str]) -> (PathBuf, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!("sh-aria-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/python/make_aria_mps.py"
        ))
        .arg(&dir)
        .args(extra)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (dir, serde_json::from_slice(&out.stdout).unwrap())
}

fn v3(v: &serde_json::Value) -> [f64; 3] {
    std::array::from_fn(|i| v[i].as_f64().unwrap())
}

/// Checks the clip against the expectation; returns the largest wrist error (m).
fn check(dir: &Path, e: &serde_json::Value) -> f64 {
    let c = read_mps(dir).unwrap();
    assert_eq!(
        c.frames(),
        e["frames"].as_u64().unwrap() as usize,
        "the dropout is filled"
    );
    assert!((c.fps - e["fps"].as_f64().unwrap()).abs() < 1e-6);
    let mut worst: f64 = 0.0;
    for f in 0..c.frames() {
        let cam = CameraPose::from_features(&c.cam_est[f]).unwrap();
        let want = v3(&e["camera_centre"][f]);
        assert!(
            (cam.centre - nalgebra::Vector3::from(want)).norm() < 1e-6,
            "frame {f}"
        );
        for r in 0..3 {
            for k in 0..3 {
                let w = e["camera_rotation"][f][r][k].as_f64().unwrap();
                assert!(
                    (cam.rotation[(r, k)] - w).abs() < 1e-6,
                    "frame {f} R[{r}{k}]"
                );
            }
        }
        let (l, rt) = split_hands(&c.obs_cam[f]);
        for (h, state) in [l, rt].iter().enumerate() {
            let seen = e["detected"][f][h].as_bool().unwrap();
            assert_eq!(c.detected[f][h], seen, "frame {f} hand {h}");
            if seen {
                let world = cam.camera_to_world(&state.wrist());
                let want = nalgebra::Vector3::from(v3(&e["wrists"][f][h]));
                worst = worst.max((world - want).norm());
                assert!(c.confidence[f][h] > 0.0 && c.confidence[f][h] <= 1.0);
            }
        }
    }
    worst
}

#[test]
fn an_mps_folder_reads_back_what_python_wrote() {
    let (dir, e) = fixture("full", &[]);
    let worst = check(&dir, &e);
    // The skeleton fit keeps the wrist where the landmarks put it.
    assert!(worst < 2e-3, "wrist off by {:.1} mm", worst * 1e3);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn wrists_and_palms_alone_place_the_wrists() {
    let (dir, e) = fixture("wrists", &["--wrists-only"]);
    let worst = check(&dir, &e);
    assert!(worst < 2e-3, "wrist off by {:.1} mm", worst * 1e3);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn an_mps_folder_with_a_missing_file_says_which() {
    let (dir, _) = fixture("missing", &[]);
    for (file, said) in [
        (
            "slam/online_calibration.jsonl",
            "slam/online_calibration.jsonl",
        ),
        (
            "slam/closed_loop_trajectory.csv",
            "slam/closed_loop_trajectory.csv",
        ),
        (
            "hand_tracking/hand_tracking_results.csv",
            "hand_tracking_results.csv",
        ),
    ] {
        std::fs::remove_file(dir.join(file)).unwrap();
        let err = read_mps(&dir).unwrap_err().to_string();
        assert!(err.contains(said), "{file}: {err}");
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_malformed_value_names_the_file_line_and_column() {
    let (dir, _) = fixture("bad", &[]);
    let path = dir.join("hand_tracking/hand_tracking_results.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[3].split(',').map(String::from).collect();
    cells[2] = "nan".into();
    lines[3] = cells.join(",");
    std::fs::write(&path, lines.join("\n")).unwrap();
    let err = read_mps(&dir).unwrap_err().to_string();
    assert!(
        err.contains("hand_tracking_results.csv")
            && err.contains("tx_left_landmark_0_device")
            && err.contains("line 4"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_dropout_of_hours_is_an_error_not_millions_of_empty_frames() {
    let (dir, _) = fixture("gap", &[]);
    let path = dir.join("hand_tracking/hand_tracking_results.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let last = lines.len() - 1;
    let mut cells: Vec<String> = lines[last].split(',').map(String::from).collect();
    let t: i64 = cells[0].parse().unwrap();
    cells[0] = (t + 3_600_000_000).to_string();
    lines[last] = cells.join(",");
    std::fs::write(&path, lines.join("\n")).unwrap();
    let err = read_mps(&dir).unwrap_err().to_string();
    assert!(
        err.contains("split the recording") && err.contains("3600 s"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}
