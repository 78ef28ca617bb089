//! Whole-clip inference: windows, the residual translation base and blending around a real
//! (randomly initialised) denoiser.

use candle_core::Device;
use candle_nn::VarMap;
use stablehand_geometry::Vec3;
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::rotation::axis_angle_to_matrix;
use stablehand_geometry::state::{HandState, join_hands};
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_geometry::world::Carry;
use stablehand_nets::clip::WorldClip;
use stablehand_nets::infer::Pipeline;
use stablehand_nets::normalization::Normalization;
use stablehand_nets::output_stage::OutputStage;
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
        first_frame: 0,
        true_camera: None,
    }
}

/// A small, randomly initialised denoiser and quality network, seeded.
fn tiny_networks(dit_seed: u64, qn_seed: u64) -> (Denoiser, QualityNet) {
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
    (
        Denoiser::new(&dcfg, seeded_var_builder(&vd, dit_seed, &dev)).unwrap(),
        QualityNet::new(&qcfg, seeded_var_builder(&vq, qn_seed, &dev)).unwrap(),
    )
}

#[test]
fn fully_trusted_channels_come_back_as_observed_with_and_without_the_base_and_padding() {
    let dev = Device::Cpu;
    let (dit, qn) = tiny_networks(3, 4);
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
            stage: OutputStage::OFF,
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

/// The "never worse than the observation where it is good": a randomly initialised
/// denoiser (the worst prior there is) is held within the error radius r = −σ ln q each
/// detection's quality states, and inside a gap within the bridged interpolation's radius; the
/// smoother then leaves a track smoother than the jittered proposals.
#[test]
fn the_trust_region_holds_a_poor_prior_near_good_observations_and_the_smoother_smooths() {
    use stablehand_geometry::skeleton::{OpenSkeleton, Side};
    use stablehand_geometry::smooth::lambda_for_cutoff;
    use stablehand_nets::output_stage::bridge_gaps;
    use stablehand_nets::trust::radius_mm;
    use stablehand_quality::hand_errors;
    let dev = Device::Cpu;
    let (dit, qn) = tiny_networks(5, 6);
    let mut c = clip();
    // Jittered proposals, and a gap in the left hand.
    for (t, f) in c.obs.iter_mut().enumerate() {
        for s in f.iter_mut() {
            let j = if t % 2 == 0 { 0.004 } else { -0.004 };
            s.shift_wrist(&Vec3::new(j, -j, j));
        }
    }
    for t in 8..12 {
        c.detected[t][0] = false;
        c.obs[t][0] = HandState([0.0; 54]);
    }
    let rows: Vec<[f64; 108]> = c.obs.iter().map(|p| join_hands(&p[0], &p[1])).collect();
    let norm = Normalization::fit(&rows);
    let sigma = Sigma {
        wrist_mm: 50.0,
        fingers_mm: 5.0,
    };
    // Wrists trusted to 10 mm, fingers to 2 mm; nothing in the gap.
    let q: Vec<[f64; 4]> = c
        .detected
        .iter()
        .map(|d| {
            let (w, f) = ((-10.0f64 / 50.0).exp(), (-2.0f64 / 5.0).exp());
            [0, 1]
                .map(|h| if d[h] { [w, f] } else { [0.0; 2] })
                .concat()
                .try_into()
                .unwrap()
        })
        .collect();
    let tau = 6.0;
    let (anchor, bridged_q) = bridge_gaps(&c.obs, &c.detected, &q, &c.camera, Carry::World, tau);
    let pipeline = |trust: bool, smooth: f64| Pipeline {
        qn: &qn,
        dit: &dit,
        sigma,
        norm: &norm,
        window: 8,
        base: Some(BaseConfig::default()),
        steps: 4,
        temperature: 1.0,
        stage: OutputStage {
            gap_tau: Some(tau),
            trust,
            smooth,
            ..OutputStage::OFF
        },
        device: dev.clone(),
    };
    let worst_excess = |out: &[[f64; 108]]| {
        let mut worst = f64::NEG_INFINITY;
        for (t, x) in out.iter().enumerate() {
            let (l, r) = stablehand_geometry::state::split_hands(x);
            for (h, (side, s)) in [(Side::Left, l), (Side::Right, r)].into_iter().enumerate() {
                let e = hand_errors(&OpenSkeleton, side, &[], &s, &anchor[t][h]).unwrap();
                let rw = radius_mm(bridged_q[t][2 * h], sigma.wrist_mm);
                let rf = radius_mm(bridged_q[t][2 * h + 1], sigma.fingers_mm);
                // Wrists land on the radius exactly; fingers to first order (FK is not linear).
                worst = worst.max(e[0] - rw - 1e-6).max(e[1] - 1.1 * rf);
            }
        }
        worst
    };
    let free = pipeline(false, 0.0).solve(&c, &q, 7).unwrap();
    assert!(
        worst_excess(&free) > 1.0,
        "the random prior strays past the radius when nothing holds it"
    );
    let held = pipeline(true, 0.0).solve(&c, &q, 7).unwrap();
    assert!(worst_excess(&held) <= 0.0, "{}", worst_excess(&held));
    // Smoothed: the wrists' second differences shrink below the proposals'.
    let rough = |wrist: &dyn Fn(usize) -> Vec3| -> f64 {
        (1..19)
            .map(|t| (wrist(t - 1) - 2.0 * wrist(t) + wrist(t + 1)).norm_squared())
            .sum()
    };
    let smoothed = pipeline(true, lambda_for_cutoff(2.0, 30.0))
        .solve(&c, &q, 7)
        .unwrap();
    let right = |x: &[[f64; 108]]| {
        let x = x.to_vec();
        move |t: usize| Vec3::new(x[t][54], x[t][55], x[t][56])
    };
    let proposals: Vec<[f64; 108]> = rows.clone();
    assert!(rough(&right(&smoothed)) < 0.25 * rough(&right(&proposals)));
}
