//! Whole-clip inference: windows, the residual translation base and blending around a real
//! (randomly initialised) denoiser.

use candle_core::Device;
use candle_nn::VarMap;
use stablehand_geometry::Vec3;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::rotation::axis_angle_to_matrix;
use stablehand_geometry::state::{HandState, join_hands};
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_nets::clip::WorldClip;
use stablehand_nets::infer::Pipeline;
use stablehand_nets::normalization::Normalization;
use stablehand_nets::seeded::seeded_var_builder;
use stablehand_nets::{Denoiser, DenoiserConfig, QualityNet, QualityNetConfig};
use stablehand_quality::Sigma;

/// A 20-frame clip whose hands wander a metre from the origin, every hand detected.
fn clip() -> WorldClip {
    let hand = |t: usize, h: usize| {
        let s = t as f64 / 10.0;
        HandState::new(
            &Vec3::new(1.2 + 0.3 * s + 0.4 * h as f64, -0.8 + 0.1 * s * s, 0.9),
            &axis_angle_to_matrix(&Vec3::new(0.1 * s, 0.2, -0.3 * h as f64)),
            &std::array::from_fn(|k| 0.01 * (k + t) as f64),
        )
    };
    let gt: Vec<[HandState; 2]> = (0..20).map(|t| [hand(t, 0), hand(t, 1)]).collect();
    // Observations: the GT with a slow wrist offset, so the base is not the GT.
    let obs = gt
        .iter()
        .enumerate()
        .map(|(t, p)| {
            p.map(|mut s| {
                s.shift_wrist(&Vec3::new(0.002 * t as f64, 0.01, 0.0));
                s
            })
        })
        .collect();
    WorldClip {
        id: "c".into(),
        obs,
        detected: vec![[true, true]; 20],
        camera: vec![
            CameraPose {
                rotation: axis_angle_to_matrix(&Vec3::new(0.0, 0.1, 0.0)),
                centre: Vec3::new(1.0, -0.5, 1.5),
            };
            20
        ],
        gt,
        gt_valid: vec![[true, true]; 20],
        features: Default::default(),
    }
}

#[test]
fn fully_trusted_channels_come_back_as_observed_with_and_without_the_base_and_padding() {
    let dev = Device::Cpu;
    let dcfg = DenoiserConfig {
        hidden: 32,
        depth: 1,
        time_embed_dim: 16,
        ..DenoiserConfig::small()
    };
    let qcfg = QualityNetConfig {
        hidden: 16,
        layers: 1,
        ffn: 32,
        head_hidden: 8,
        ..QualityNetConfig::small()
    };
    let (vd, vq) = (VarMap::new(), VarMap::new());
    let dit = Denoiser::new(&dcfg, seeded_var_builder(&vd, 3, &dev)).unwrap();
    let qn = QualityNet::new(&qcfg, seeded_var_builder(&vq, 4, &dev)).unwrap();
    let c = clip();
    let rows: Vec<[f64; 108]> = c.obs.iter().map(|p| join_hands(&p[0], &p[1])).collect();
    let norm = Normalization::fit(&rows);
    // Window 8: three overlapping windows blended; window 32: one padded, masked window.
    for (base, window) in [
        (Some(BaseConfig::default()), 8),
        (None, 8),
        (Some(BaseConfig::default()), 32),
    ] {
        let p = Pipeline {
            qn: &qn,
            dit: &dit,
            sigma: Sigma {
                wrist_mm: 50.0,
                fingers_mm: 5.0,
            },
            norm: &norm,
            window,
            base,
            steps: 4,
            temperature: 1.0,
            gap_tau: None,
            trust: false,
            smooth: 0.0,
            device: dev.clone(),
        };
        let out = p.solve(&c, &vec![[1.0; 4]; 20], 7).unwrap();
        assert_eq!(out.len(), 20);
        for (t, (o, want)) in out.iter().zip(&rows).enumerate() {
            for ch in 0..108 {
                assert!(
                    (o[ch] - want[ch]).abs() < 1e-5,
                    "{base:?}, window {window}: frame {t} channel {ch}: {} vs {}",
                    o[ch],
                    want[ch]
                );
            }
        }
    }
}

#[test]
fn the_residual_moves_only_wrists_and_adds_back_exactly() {
    let mut c = clip();
    c.detected[4][1] = false;
    c.obs[4][1] = HandState([0.0; 54]);
    let (r, base) = c.residual(&BaseConfig::default());
    for (t, b) in base.iter().enumerate() {
        for (h, b) in b.iter().enumerate() {
            let mut g = r.gt[t][h];
            g.shift_wrist(b);
            assert!((g.wrist() - c.gt[t][h].wrist()).norm() < 1e-12);
            assert_eq!(r.gt[t][h].0[3..], c.gt[t][h].0[3..], "only the wrist moves");
        }
    }
    assert!(
        r.obs[4][1].0.iter().all(|&v| v == 0.0),
        "undetected stays zero"
    );
    // The base follows the observations: their residual is small next to the positions.
    let worst = (0..20)
        .flat_map(|t| [0, 1].map(|h| r.obs[t][h].wrist().norm()))
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "{worst}");
}
