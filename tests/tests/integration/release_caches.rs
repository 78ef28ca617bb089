//! The StableHand release's per-clip caches, written by numpy with the exact keys of the spec
//! (GT clip NPZ + WiLoR proposals); the reader recovers what scipy computed independently: row-6D
//! rotations become state columns, quaternions used as stored, validity from absent rows and
//! `_valid`, camera features, detection and confidence. A malformed cache names its key.

use stablehand_data::official::{read_release_clip, read_release_features};
use stablehand_geometry::state::split_hands;
use std::path::PathBuf;
use std::process::Command;

fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < tol, "{what}: {a:?} vs {b:?}");
    }
}

fn fixture(name: &str, t: usize) -> (PathBuf, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!("sh-release-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/python/make_release_clip.py"
        ))
        .arg(&dir)
        .args(["clip-000007", &t.to_string(), "11"])
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (dir, serde_json::from_slice(&out.stdout).unwrap())
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_release_clip_reads_back_what_numpy_wrote() {
    let t = 20;
    let (dir, e) = fixture("ok", t);
    let c = read_release_clip(
        &dir.join("clips_gt/clip-000007.npz"),
        Some(&dir.join("wilor/clip-000007.npz")),
        None,
    )
    .unwrap();
    assert_eq!((c.clip_id.as_str(), c.frames()), ("clip-000007", t));
    for f in 0..t {
        let (gl, gr) = split_hands(&c.gt_state[f]);
        let (ol, or) = split_hands(&c.obs_cam[f]);
        for (h, side, gt, obs) in [(0, "left", gl, ol), (1, "right", gr, or)] {
            let x = &e[side];
            assert_eq!(
                c.gt_valid[f][h],
                x["valid"][f].as_bool().unwrap(),
                "{side} valid {f}"
            );
            if x["valid"][f].as_bool().unwrap() {
                close(&gt.r6(), &floats(&x["rot_columns"][f]), 1e-9, "gt rotation");
            }
            close(
                gt.wrist().as_slice(),
                &floats(&x["wrist"][f]),
                1e-12,
                "gt wrist",
            );
            close(&gt.theta(), &floats(&x["theta"][f]), 1e-12, "gt theta");
            assert_eq!(c.detected[f][h], x["detected"][f].as_bool().unwrap());
            close(
                &obs.r6(),
                &floats(&x["obs_rot_columns"][f]),
                1e-5,
                "obs rotation",
            );
            close(
                obs.wrist().as_slice(),
                &floats(&x["obs_t"][f]),
                1e-6,
                "obs t",
            );
            close(
                &[c.confidence[f][h]],
                &[x["conf"][f].as_f64().unwrap()],
                1e-7,
                "conf",
            );
        }
        close(&c.cam_gt[f], &floats(&e["camera"][f]), 1e-9, "camera");
        assert_eq!(c.cam_est[f], c.cam_gt[f]);
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn scene_visual_and_depth_features_and_betas_read_back_padded_and_per_hand() {
    let t = 10;
    let (dir, e) = fixture("features", t);
    let mut c = read_release_clip(&dir.join("clips_gt/clip-000007.npz"), None, None).unwrap();
    read_release_features(
        &mut c,
        Some((&dir.join("scene/clip-000007.npz"), "scene_pooled")),
        Some(&dir.join("visual/clip-000007.npz")),
        Some(&dir.join("depth_signal/clip-000007.npz")),
    )
    .unwrap();
    let depth = c.depth.as_ref().unwrap();
    for f in 0..t {
        for h in 0..2 {
            let got: Vec<f64> = depth[f][h].iter().map(|&x| f64::from(x)).collect();
            close(&got, &floats(&e["depth"][f][h]), 1e-12, "depth");
        }
    }
    let betas: Vec<f64> = c.betas.unwrap().iter().map(|&x| f64::from(x)).collect();
    close(&betas, &floats(&e["betas"]), 1e-6, "betas");
    let scene = c.scene.as_ref().unwrap();
    let visual = c.visual.as_ref().unwrap();
    assert_eq!((scene.len(), visual.len()), (t, t));
    for f in 0..t {
        let got: Vec<f64> = scene[f].iter().map(|&x| f64::from(x)).collect();
        close(&got, &floats(&e["scene"][f]), 1e-12, "scene");
        for h in 0..2 {
            let got: Vec<f64> = visual[f][h].iter().map(|&x| f64::from(x)).collect();
            close(&got, &floats(&e["visual"][f][h]), 1e-12, "visual");
        }
    }
    assert!(
        scene[t - 1].iter().all(|&x| x == 0.0),
        "padded frames are zeros"
    );
    // A wrong key, and a visual cache for another clip length, name what is wrong.
    let err = read_release_features(
        &mut c,
        Some((&dir.join("scene/clip-000007.npz"), "scene_tokens")),
        None,
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("scene_tokens"), "{err}");
    let mut short = read_release_clip(&dir.join("clips_gt/clip-000007.npz"), None, None).unwrap();
    short.gt_state.truncate(t - 1);
    let err = read_release_features(
        &mut short,
        None,
        Some(&dir.join("visual/clip-000007.npz")),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("L_visual"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_estimated_camera_is_rebased_rolled_and_anchored_at_the_gt_frame_0() {
    let t = 12;
    let (dir, e) = fixture("camera", t);
    let c = read_release_clip(
        &dir.join("clips_gt/clip-000007.npz"),
        None,
        Some(&dir.join("camera/clip-000007.npz")),
    )
    .unwrap();
    for f in 0..t {
        close(
            &c.cam_est[f],
            &floats(&e["camera_est"][f]),
            1e-9,
            "estimated camera",
        );
    }
    close(&c.cam_est[0], &c.cam_gt[0], 1e-9, "anchored at frame 0");
    assert!(
        c.cam_est[1] != c.cam_gt[1],
        "the track is the estimate's, not the GT"
    );
    // A cache of another clip length names its key.
    let other = fixture("camera-short", 5).0;
    let err = read_release_clip(
        &dir.join("clips_gt/clip-000007.npz"),
        None,
        Some(&other.join("camera/clip-000007.npz")),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("camera_extrinsics"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(other).unwrap();
}

#[test]
fn a_malformed_release_cache_names_its_key() {
    let (dir, _) = fixture("bad", 8);
    // Proposals with the wrong number of frames.
    let wilor = dir.join("wilor/clip-000007.npz");
    let short = fixture("short", 5).0;
    std::fs::copy(short.join("wilor/clip-000007.npz"), &wilor).unwrap();
    let e = read_release_clip(&dir.join("clips_gt/clip-000007.npz"), Some(&wilor), None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("clip-000007.npz") && e.contains("L_present"),
        "{e}"
    );
    // A truncated GT file.
    let gt = dir.join("clips_gt/clip-000007.npz");
    let bytes = std::fs::read(&gt).unwrap();
    std::fs::write(&gt, &bytes[..bytes.len() / 3]).unwrap();
    let e = read_release_clip(&gt, None, None).unwrap_err().to_string();
    assert!(e.contains("clip-000007.npz"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
    std::fs::remove_dir_all(short).unwrap();
}
