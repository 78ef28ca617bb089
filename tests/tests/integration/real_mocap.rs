//! The real two-hand mocap of `../shared/realdata/manipnet` (CC BY-NC: read at run time, nothing
//! derived is written into the repository) through the BVH reader and the open-skeleton fit.

use stablehand_data::bvh::{Frame, read_take};
use std::path::Path;

/// ManipNet's BVH: decimetres in Unity's left-handed frame.
const MANIPNET: Frame = Frame {
    scale: 0.1,
    flip_z: true,
};

#[test]
fn the_real_mocap_takes_fit_the_open_skeleton_within_a_few_millimetres() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/realdata/manipnet");
    let Ok(entries) = std::fs::read_dir(&root) else {
        eprintln!(
            "no {}: skipped (the shared real-motion material is not on this machine)",
            root.display()
        );
        return;
    };
    let mut takes = 0;
    for take in entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()) {
        let (clip, fits) = read_take(&take, MANIPNET, 30.0).unwrap();
        takes += 1;
        assert!(
            (clip.fps - 30.0).abs() < 0.1,
            "{}: {} fps",
            clip.clip_id,
            clip.fps
        );
        assert!(
            clip.frames() > 500,
            "{}: {} frames",
            clip.clip_id,
            clip.frames()
        );
        for (side, fit) in ["left", "right"].iter().zip(&fits) {
            let mut r = fit.residual_m.clone();
            r.sort_by(f64::total_cmp);
            let (median, p95) = (r[r.len() / 2], r[r.len() * 95 / 100]);
            eprintln!(
                "{} {side}: scale {:.3}, residual median {:.1} mm, p95 {:.1} mm",
                clip.clip_id,
                fit.scale,
                median * 1e3,
                p95 * 1e3
            );
            assert!(
                median < 0.010 && p95 < 0.015,
                "{} {side}: residual {median} / {p95} m",
                clip.clip_id
            );
            assert!(
                (0.7..1.6).contains(&fit.scale),
                "{} {side}: scale {}",
                clip.clip_id,
                fit.scale
            );
        }
        // Two real hands in one room: their wrists stay within a metre of each other.
        for s in &clip.gt_state {
            let gap =
                ((s[0] - s[54]).powi(2) + (s[1] - s[55]).powi(2) + (s[2] - s[56]).powi(2)).sqrt();
            assert!(gap < 1.0, "{}: wrists {gap} m apart", clip.clip_id);
        }
    }
    assert!(takes > 0, "no takes under {}", root.display());
}
