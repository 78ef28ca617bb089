//! Issue 31: a real estimator on real pixels. `graph/video.yaml` runs MediaPipe Hands in a Python
//! node on the three real egocentric Aria clips of `../shared/realvideo` (read at run time, never
//! copied into the repository), beside a zero-length and a garbage video; `tests/video/check.py`
//! then checks the output against MediaPipe run on its own. MediaPipe 0.10.21 pins numpy < 2, so
//! it lives in an environment of its own (`nodes/python/requirements-video.txt`), made here once
//! under `~/.cache/stablehand` when it is missing.

use crate::bounded::Bounded;
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The estimator's Python, its environment made from the requirements file when missing.
fn video_python() -> PathBuf {
    let home = std::env::var_os("HOME").map_or_else(std::env::temp_dir, PathBuf::from);
    let venv = home.join(".cache/stablehand/venv-video");
    let python = venv.join("bin/python");
    let ready = |p: &Path| {
        Command::new(p)
            .args(["-c", "import mediapipe, pyarrow, rerun, zenoh"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !ready(&python) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .unwrap();
        assert!(made.success(), "python3 -m venv {}", venv.display());
        let pip = Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "-r",
            ])
            .arg(format!("{ROOT}/nodes/python/requirements-video.txt"))
            .status()
            .unwrap();
        assert!(
            pip.success() && ready(&python),
            "installing the video estimator's environment"
        );
    }
    python
}

#[test]
fn real_video_goes_through_a_real_estimator_to_the_dataset_and_bad_videos_are_skipped() {
    let shared = Path::new(ROOT).join("../shared/realvideo");
    if !shared.join("clip-001852.mp4").is_file() {
        eprintln!(
            "no {}: skipped (the shared real video is not on this machine)",
            shared.display()
        );
        return;
    }
    let python = video_python();
    let d = std::env::temp_dir().join(format!("stablehand-video-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let videos = d.join("videos");
    std::fs::create_dir_all(&videos).unwrap();
    let clips = ["clip-001852", "clip-001856", "clip-001868"];
    for c in clips {
        std::os::unix::fs::symlink(
            shared.join(format!("{c}.mp4")),
            videos.join(format!("{c}.mp4")),
        )
        .unwrap();
    }
    std::fs::write(videos.join("empty.mp4"), b"").unwrap();
    std::fs::write(
        videos.join("garbage.mp4"),
        b"not a video at all\n".repeat(100),
    )
    .unwrap();
    let out = d.join("out");
    let run = Command::new(env!("CARGO_BIN_EXE_stablehand"))
        .current_dir(ROOT)
        .args(["run", "graph/video.yaml", "--state"])
        .arg(d.join("state"))
        .args(["--set", &format!("VIDEO={}", videos.display())])
        .args(["--set", &format!("PYTHON={}", python.display())])
        .args(["--set", &format!("OUT={}", out.display())])
        .finish()
        .unwrap();
    let log = String::from_utf8_lossy(&run.stderr);
    // The two bad videos: one clear report each, and the run fails naming the node at the end.
    assert!(!run.status.success(), "{log}");
    assert!(
        log.contains("node(s) estimator skipped some clips"),
        "{log}"
    );
    for bad in ["empty", "garbage"] {
        assert!(
            log.lines()
                .any(|l| l.contains("skipping: clip") && l.contains(bad)),
            "no report for {bad}:\n{log}"
        );
    }
    // The good ones: every clip in the dataset for both methods, and its Rerun recording.
    for c in clips {
        let mut files: Vec<PathBuf> = ["stablehand", "no_learning"]
            .map(|m| out.join(format!("dataset/{m}/{c}.parquet")))
            .into();
        files.push(out.join(format!("rerun/{c}.rrd")));
        for f in files {
            assert!(f.is_file(), "{} missing\n{log}", f.display());
        }
    }
    // The report of data without ground truth: what the run produced per method.
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("No ground truth") && report.contains("| no_learning |"),
        "{report}"
    );
    // Checked against MediaPipe on its own: detections kept, a row per frame, the lifted 3D
    // reprojecting onto the 2D, plausible wrist distances; the recordings read back by Rerun.
    let check = Command::new(&python)
        .arg(format!("{ROOT}/tests/video/check.py"))
        .arg(&out)
        .args(clips.map(|c| videos.join(format!("{c}.mp4"))))
        .finish()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "{report}\n{}",
        String::from_utf8_lossy(&check.stderr)
    );
    assert_eq!(report.lines().count(), 3, "{report}");
    eprintln!("{report}");
    std::fs::remove_dir_all(d).unwrap();
}
