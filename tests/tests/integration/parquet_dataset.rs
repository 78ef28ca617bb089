//! The Parquet motion dataset: written atomically per clip, read back by Rust and by real
//! pyarrow, and a re-run skips clips already written (no duplicate rows).

use serde_json::Value;
use stablehand_data::parquet_out::{Written, read_clip, write_clip};
use stablehand_data::store::Store;
use stablehand_schemas::rows::HandFrame;
use stablehand_tests::{python, scratch};

fn rows(clip: &str, frames: u32) -> Vec<HandFrame> {
    (0..frames)
        .flat_map(|t| {
            ["left", "right"].map(|h| HandFrame {
                clip_id: clip.into(),
                frame: t,
                hand: h.into(),
                method: "stablehand".into(),
                run_id: "run-1".into(),
                detected: t % 5 != 0,
                wrist_m: [0.1 * t as f32, 0.2, 0.9],
                rot6d: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                theta: [0.05; 45],
                joints_m: [0.3; 48],
                quality_wrist: 0.7,
                quality_fingers: 0.4,
            })
        })
        .collect()
}

#[test]
fn dataset_round_trips_through_pyarrow_and_reruns_skip_written_clips() {
    let dir = scratch("parquet");
    for clip in ["clip-000001", "clip-000002"] {
        assert!(matches!(
            write_clip(&Store::Local(dir.clone()), clip, &rows(clip, 10)).unwrap(),
            Written::New(_)
        ));
    }
    assert_eq!(
        read_clip(&dir.join("clip-000001.parquet")).unwrap(),
        rows("clip-000001", 10)
    );
    let summary: Value =
        serde_json::from_str(&python("read_dataset.py", &[dir.to_str().unwrap()])).unwrap();
    assert_eq!(summary["rows"], 40);
    assert_eq!(
        summary["clips"],
        serde_json::json!(["clip-000001", "clip-000002"])
    );
    assert_eq!(summary["hands"], serde_json::json!(["left", "right"]));
    assert_eq!(summary["stream"], "motion_dataset");
    assert_eq!(summary["version"], "1");
    assert_eq!(summary["theta_width"], 45);
    // A re-run with different rows for an existing clip writes nothing: no duplicates.
    assert!(matches!(
        write_clip(
            &Store::Local(dir.clone()),
            "clip-000001",
            &rows("clip-000001", 3)
        )
        .unwrap(),
        Written::Skipped(_)
    ));
    let again: Value =
        serde_json::from_str(&python("read_dataset.py", &[dir.to_str().unwrap()])).unwrap();
    assert_eq!(again["rows"], 40);
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        2,
        "no temporary files are left behind"
    );
    std::fs::remove_dir_all(dir).unwrap();
}
