//! The Rust metrics agree with independent numpy transcriptions of the reference evaluation code
//! (`tests/python/reference_metrics.py`) on randomised cases with gaps and short runs.

use serde_json::{Value, json};
use stablehand_geometry::Vec3;
use stablehand_metrics::{Protocol, Track, evaluate_hand};
use stablehand_tests::{python, scratch};

/// A deterministic random case: GT on a moving, deforming hand-sized cloud; a prediction with
/// a drifting similarity transform plus noise; a validity mask with gaps and short runs.
fn case(
    seed: u64,
    frames: usize,
    joints: usize,
    periodic_gaps: bool,
) -> (Vec<Vec3>, Vec<Vec3>, Vec<bool>) {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut u = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let base: Vec<Vec3> = (0..joints)
        .map(|_| Vec3::new(u(), u(), u()) * 0.15)
        .collect();
    let (mut p, mut g) = (Vec::new(), Vec::new());
    for t in 0..frames {
        let tf = t as f64 / 30.0;
        let rot =
            nalgebra::Rotation3::new(Vec3::new(0.3 * tf, 0.1 * tf.sin(), 0.05 * tf)).into_inner();
        for b in &base {
            let gt =
                Vec3::new(0.4 * tf.sin(), 0.2 * tf, 1.0) + b + Vec3::new(u(), u(), u()) * 0.004;
            g.push(gt);
            p.push(
                rot * gt * (1.0 + 0.05 * tf)
                    + Vec3::new(0.02 * tf, -0.01, 0.03)
                    + Vec3::new(u(), u(), u()) * 0.01,
            );
        }
    }
    let mut valid = vec![true; frames];
    for (t, v) in valid.iter_mut().enumerate() {
        // Gaps of assorted lengths; a 10-frame run that `hawor` must drop; without periodic gaps
        // the last run is long enough for two 100-frame `hawor` windows.
        if (periodic_gaps && (t % 53 < 2 || u() < -0.47))
            || (60..64).contains(&t)
            || (74..78).contains(&t)
        {
            *v = false;
        }
    }
    (p, g, valid)
}

fn to_case_json(p: &[Vec3], g: &[Vec3], valid: &[bool], joints: usize) -> Value {
    let frames = |v: &[Vec3]| -> Value {
        v.chunks(joints)
            .map(|f| {
                f.iter()
                    .map(|x| json!([x.x * 1000.0, x.y * 1000.0, x.z * 1000.0]))
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
            .into()
    };
    json!({"pred_joints_mm": frames(p), "gt_joints_mm": frames(g), "valid": valid, "fps": 30})
}

#[test]
fn rust_metrics_match_numpy_transcriptions() {
    let dir = scratch("metrics-ref");
    for (seed, frames, joints, gaps) in [
        (1, 150, 16, true),
        (2, 230, 16, true),
        (3, 150, 21, true),
        (4, 40, 16, true),
        (5, 300, 16, false),
    ] {
        let (p, g, valid) = case(seed, frames, joints, gaps);
        let path = dir.join(format!("case{seed}.json"));
        std::fs::write(&path, to_case_json(&p, &g, &valid, joints).to_string()).unwrap();
        for protocol in Protocol::ALL {
            let reference: Value = serde_json::from_str(&python(
                "reference_metrics.py",
                &[protocol.name(), path.to_str().unwrap()],
            ))
            .unwrap();
            // Round-trip through mm like the CLI does, so both sides see identical inputs.
            let rt = |v: &[Vec3]| v.iter().map(|x| (x * 1000.0) / 1000.0).collect::<Vec<_>>();
            let (p2, g2) = (rt(&p), rt(&g));
            let track = Track {
                pred: &p2,
                gt: &g2,
                valid: &valid,
                joints,
                transl: None,
            };
            let ours = evaluate_hand(protocol, &track, 30.0);
            let get = |key: &str, h: Option<f64>| {
                let r = reference[key].as_f64();
                match (r, h) {
                    (Some(r), Some(h)) => assert!(
                        (r - h).abs() < 1e-6 * r.abs().max(1.0),
                        "{protocol:?} seed {seed} {key}: ref {r} vs ours {h}"
                    ),
                    (None, None) => {}
                    other => {
                        panic!("{protocol:?} seed {seed} {key}: defined-ness differs {other:?}")
                    }
                }
            };
            let m = ours.unwrap_or_default();
            let defined = ours.is_some();
            let mean = |s: stablehand_metrics::Stat| if defined { s.mean() } else { None };
            get("pa_mpjpe_mm", mean(m.pa_mpjpe_mm));
            get("w_mpjpe_mm", mean(m.w_mpjpe_mm));
            get("wa_mpjpe_mm", mean(m.wa_mpjpe_mm));
            get("accel_err_m_s2", mean(m.accel_err_m_s2));
            assert_eq!(
                reference["n_frames_scored"].as_u64().unwrap() as usize,
                m.n_frames,
                "{protocol:?} seed {seed}"
            );
        }
    }
    std::fs::remove_dir_all(dir).unwrap();
}
