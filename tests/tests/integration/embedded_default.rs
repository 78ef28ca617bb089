//! The embedded default in `data/`: the synthetic evaluation set is the corpus the demo streams
//! (`stablehand synth --clips 24 --seed 7`, regenerated here and compared value by value).

use stablehand_data::ClipFile;
use stablehand_synth::{SynthConfig, clip_id, generate_clip};
use std::path::Path;

const EVAL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/eval");

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-9 * (1.0 + y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

#[test]
fn the_evaluation_set_is_the_demo_corpus() {
    let cfg = SynthConfig {
        seed: 7,
        ..SynthConfig::default()
    };
    let files = std::fs::read_dir(EVAL)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "npz")
        })
        .count();
    assert_eq!(files, 24, "data/eval holds the demo's 24 clips");
    for i in 0..24 {
        let path = Path::new(EVAL).join(format!("{}.npz", clip_id(7, i)));
        let stored = ClipFile::read(&path).unwrap_or_else(|e| panic!("{e}"));
        let fresh = ClipFile::from_synth(&generate_clip(&cfg, i));
        assert_eq!(stored.clip_id, fresh.clip_id);
        assert_eq!(stored.detected, fresh.detected, "{}", stored.clip_id);
        assert_eq!(stored.gt_valid, fresh.gt_valid, "{}", stored.clip_id);
        for (what, a, b) in [
            ("gt_state", &stored.gt_state, &fresh.gt_state),
            ("obs_cam", &stored.obs_cam, &fresh.obs_cam),
        ] {
            close(a.as_flattened(), b.as_flattened(), what);
        }
        close(
            stored.cam_est.as_flattened(),
            fresh.cam_est.as_flattened(),
            "cam_est",
        );
    }
}

#[test]
fn the_embedded_weights_are_small_finished_and_say_how_they_were_trained() {
    let dir = Path::new(EVAL).join("../weights/small");
    let mut bytes = 0;
    for part in ["qn", "dit"] {
        for file in ["model.safetensors", "train_state.json"] {
            let p = dir.join(part).join(file);
            bytes += std::fs::metadata(&p)
                .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
                .len();
        }
    }
    assert!(bytes < 20 << 20, "{bytes} bytes");
    let state = |part: &str| -> serde_json::Value {
        let p = dir.join(part).join("train_state.json");
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    for part in ["qn", "dit"] {
        let s = state(part);
        assert_eq!(
            s["step"], s["optim"]["total_steps"],
            "{part}: the schedule ran to its end"
        );
        assert!(
            s["sigma"]["wrist_mm"].as_f64().is_some_and(|v| v > 0.0),
            "{part}"
        );
    }
    let dit = state("dit");
    assert_eq!(dit["config"]["denoiser"]["hidden"], 96, "the small preset");
    assert!(dit["config"]["translation_base"].is_object());
    assert_eq!(
        dit["normalization"]["mean"].as_array().map(Vec::len),
        Some(108)
    );
}

/// `calibration.json` (graph/calibrate.yaml) chose the wrist bandwidth on clips that are not the
/// evaluation set, by its own rule: the smallest swept σ_W within the tolerance of the lowest
/// W-MPJPE, as a multiple of the weights' σ̂.
#[test]
fn the_embedded_calibration_is_held_out_and_follows_its_rule() {
    let dir = Path::new(EVAL).join("../weights/small");
    let read = |p: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let cal = read(&dir.join("calibration.json"));
    let dit = read(&dir.join("dit/train_state.json"));
    assert_eq!(cal["sigma_hat"], dit["sigma"]);
    let clips = cal["clips"].as_array().unwrap();
    assert!(!clips.is_empty());
    for c in clips {
        let id = c.as_str().unwrap();
        assert!(
            !Path::new(EVAL).join(format!("{id}.npz")).exists(),
            "{id} is in the evaluation set"
        );
    }
    let sweep = cal["sweep"].as_array().unwrap();
    let w = |p: &serde_json::Value| p["w_mpjpe_mm"].as_f64().unwrap();
    let lowest = sweep.iter().map(w).fold(f64::INFINITY, f64::min);
    let chosen = sweep
        .iter()
        .filter(|p| w(p) <= lowest * 1.01)
        .map(|p| p["wrist_scale"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    assert_eq!(cal["wrist_scale"].as_f64(), Some(chosen));
    let hat = dit["sigma"]["wrist_mm"].as_f64().unwrap();
    let sigma = cal["sigma"]["wrist_mm"].as_f64().unwrap();
    assert!(
        (sigma - chosen * hat).abs() < 1e-9 * hat,
        "{sigma} vs {chosen}·{hat}"
    );
}
