//! Raw ARCTIC sequences and HOT3D-Clips tars, written by numpy / Python's tarfile in the real
//! formats (pickled dicts through `np.save`; per-frame JSON members in a ustar archive): the
//! readers recover what scipy computed independently — wrists, rotation columns, cameras (world →
//! camera inverted for ARCTIC, quaternions w-first for HOT3D), validity and visibility, the
//! ARCTIC 10-frame trim — and a malformed file is reported with its file and key.

use stablehand_data::arctic::read_arctic_sequence;
use stablehand_data::hot3d::read_hot3d_clip;
use stablehand_geometry::state::split_hands;
use std::path::PathBuf;
use std::process::Command;

fn close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < tol, "{what}: {a:?} vs {b:?}");
    }
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn fixture(name: &str, extra: &[&str]) -> (PathBuf, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!("sh-raw-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/python/make_raw_datasets.py"
        ))
        .arg(&dir)
        .arg("5")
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

#[test]
fn an_arctic_sequence_reads_back_what_numpy_wrote() {
    let (dir, e) = fixture("arctic", &[]);
    let e = &e["arctic"];
    let path = dir.join("arctic/raw_seqs/s05/box_grab_01.mano.npy");
    let c = read_arctic_sequence(&path, None).unwrap();
    let t = e["frames"].as_u64().unwrap() as usize;
    assert_eq!(c.clip_id, e["clip_id"].as_str().unwrap());
    assert_eq!(c.frames(), t, "40 frames less 10 at each end");
    for f in 0..t {
        let (l, r) = split_hands(&c.gt_state[f]);
        for (side, h) in [("left", &l), ("right", &r)] {
            let x = &e[side];
            close(h.wrist().as_slice(), &floats(&x["wrist"][f]), 1e-6, "wrist");
            close(
                &h.r6(),
                &floats(&x["rot_cols"][f]),
                1e-5,
                "rotation columns",
            );
            close(&h.theta(), &floats(&x["theta"][f]), 1e-6, "articulation");
        }
        close(&c.cam_gt[f], &floats(&e["camera"][f]), 1e-5, "camera");
        let v: Vec<bool> = e["in_view"][f]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b.as_bool().unwrap())
            .collect();
        assert_eq!(c.in_view[f].to_vec(), v, "frame {f}");
        assert_eq!(c.gt_valid[f], [true; 2]);
        assert_eq!(c.detected[f], [false; 2], "raw ARCTIC has no proposals");
    }
    assert_eq!(c.cam_est, c.cam_gt);
    assert_eq!((c.intrinsics.fx, c.intrinsics.cy), (1500.0, 1000.0));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn malformed_arctic_files_name_the_file_and_key() {
    let (dir, _) = fixture("arctic-bad", &["--nan"]);
    let seq = dir.join("arctic/raw_seqs/s05");
    let err = read_arctic_sequence(&seq.join("box_grab_01.mano.npy"), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("box_grab_01.mano.npy") && err.contains("right.trans"),
        "{err}"
    );
    assert!(err.contains("frame 17"), "{err}");
    std::fs::remove_file(seq.join("box_grab_01.egocam.dist.npy")).unwrap();
    let err = read_arctic_sequence(&seq.join("box_grab_01.mano.npy"), None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("box_grab_01.egocam.dist.npy"), "{err}");
    // A plain (non-object) .npy where the dict belongs.
    std::fs::write(seq.join("x.mano.npy"), b"\x93NUMPY\x01\x00\x46\x00{'descr': '<f8', 'fortran_order': False, 'shape': (1,), }                         \n\0\0\0\0\0\0\0\0").unwrap();
    let err = read_arctic_sequence(&seq.join("x.mano.npy"), None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("x.mano.npy") && err.contains("not an object array"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_hot3d_clip_tar_reads_back_what_python_wrote() {
    let (dir, e) = fixture("hot3d", &[]);
    let e = &e["hot3d"];
    let c = read_hot3d_clip(&dir.join("hot3d/clip-000123.tar"), None).unwrap();
    assert_eq!(c.clip_id, "clip-000123");
    assert_eq!(c.frames(), e["frames"].as_u64().unwrap() as usize);
    assert_eq!((c.intrinsics.fx, c.intrinsics.cx), (608.9, 704.1));
    let mut seen = [0; 3];
    for (f, x) in e["frames_out"].as_array().unwrap().iter().enumerate() {
        close(&c.cam_gt[f], &floats(&x["camera"]), 1e-9, "camera");
        let (l, r) = split_hands(&c.gt_state[f]);
        for (i, side, h) in [(0, "left", &l), (1, "right", &r)] {
            let hx = &x["hands"][side];
            if hx.is_null() {
                assert!(
                    !c.gt_valid[f][i] && !c.in_view[f][i],
                    "frame {f} {side}: null"
                );
                seen[0] += 1;
            } else if hx.get("no_mano").is_some() {
                assert!(!c.gt_valid[f][i], "frame {f} {side}: no mano_pose");
                assert_eq!(c.in_view[f][i], hx["visible"].as_bool().unwrap());
                seen[1] += 1;
            } else {
                assert!(c.gt_valid[f][i], "frame {f} {side}");
                assert_eq!(c.in_view[f][i], hx["visible"].as_bool().unwrap());
                close(h.wrist().as_slice(), &floats(&hx["wrist"]), 1e-9, "wrist");
                close(&h.r6(), &floats(&hx["rot_cols"]), 1e-9, "rotation");
                seen[2] += 1;
            }
        }
    }
    assert!(seen[2] > 0, "fixture has annotated hands: {seen:?}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn malformed_hot3d_tars_name_the_member() {
    let (dir, _) = fixture("hot3d-bad", &[]);
    let tar = dir.join("hot3d/clip-000123.tar");
    let bytes = std::fs::read(&tar).unwrap();
    // Truncated mid-archive.
    let cut = dir.join("hot3d/clip-000124.tar");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let err = read_hot3d_clip(&cut, None).unwrap_err().to_string();
    assert!(
        err.contains("clip-000124.tar") && err.contains("truncated"),
        "{err}"
    );
    // A hands.json that is not JSON: same length, so the archive stays well-formed.
    let at = bytes
        .windows(b"\"umetrack_pose\"".len())
        .position(|w| w == b"\"umetrack_pose\"")
        .unwrap();
    let mut broken = bytes.clone();
    broken[at] = b'{';
    let bad = dir.join("hot3d/clip-000125.tar");
    std::fs::write(&bad, &broken).unwrap();
    let err = read_hot3d_clip(&bad, None).unwrap_err().to_string();
    assert!(
        err.contains("hands.json") && err.contains("not JSON"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).unwrap();
}
