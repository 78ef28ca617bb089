//! Closed-form checks of the release semantics, the released sizes against the parameter
//! counts of the official classes (`tests/fixtures/release/param_counts.json`, counted by the
//! release's own code), and strict loading.

use super::config::{Cross, DitConfig, GateConfig, QnConfig, ReleaseArgs};
use super::sampler::{per_channel, quality_from_output, t_start, time_grid};
use super::{HandDit, QualityGate, ReleaseQualityNet, StateDict};
use crate::train::{count_params, named_vars};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::state::HAND_DIM;

fn official_counts() -> serde_json::Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/fixtures/release/param_counts.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn count(build: impl Fn(VarBuilder) -> candle_core::Result<()>) -> usize {
    let vm = VarMap::new();
    build(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    count_params(&vm)
}

#[test]
fn the_released_sizes_have_the_official_parameter_counts() {
    let c = official_counts();
    let unused = c["dit"]["single_token_tensors_L8_H8"].as_u64().unwrap() as usize;
    for (s, key) in [
        (1024, "L8_H8_S1024_modality_qadaln4_efft"),
        (2048, "L8_H8_S2048_modality_qadaln4_efft"),
        (0, "L8_H8_S0_modality_qadaln4_efft"),
    ] {
        let cfg = DitConfig::released(s);
        let ours = count(|vb| HandDit::new(&cfg, vb).map(|_| ()));
        // The official count includes the single-token tensors a checkpoint stores and the
        // modality-token model never reads (we load and ignore them).
        assert_eq!(
            ours + unused,
            c["dit"][key].as_u64().unwrap() as usize,
            "{key}"
        );
    }
    let gate = count(|vb| QualityGate::new(&GateConfig::released(512, 1280, 256), vb).map(|_| ()));
    assert_eq!(
        gate as u64,
        c["quality_gate"]["D512_V1280_P256_missing1"]
            .as_u64()
            .unwrap()
    );
    let qn = count(|vb| ReleaseQualityNet::new(&QnConfig::released(), vb).map(|_| ()));
    assert_eq!(
        qn as u64,
        c["qn"]["d256_L4_H4_ffn1024_in67_percomp"].as_u64().unwrap()
    );
}

fn small() -> DitConfig {
    DitConfig {
        layers: 1,
        heads: 1,
        scene_dim: 3,
        q_adaln_dim: 4,
        eff_t: true,
        crop_embed: true,
        rope_offset: true,
        betas_ln: false,
        ff_inner: 256,
        cross: vec![Cross::Scene, Cross::Head, Cross::Obs],
    }
}

/// The tensors of a freshly built small DiT, as a loaded state_dict would hold them.
fn state_dict(cfg: &DitConfig) -> StateDict {
    let vm = VarMap::new();
    HandDit::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let tensors = named_vars(&vm)
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().clone()))
        .collect();
    StateDict::new("test.pt: 'model'", tensors)
}

fn load(sd: &StateDict) -> Result<Vec<String>, String> {
    let cfg = DitConfig::from_weights(sd, &ReleaseArgs::default()).map_err(|e| e.to_string())?;
    let (vb, used) = sd.builder(&Device::Cpu);
    HandDit::new(&cfg, vb).map_err(|e| e.to_string())?;
    sd.check_consumed(&used, super::dit::IGNORED)
        .map_err(|e| e.to_string())
}

#[test]
fn loading_is_strict_and_every_error_names_the_tensor() {
    let cfg = small();
    let sd = state_dict(&cfg);
    let derived = DitConfig::from_weights(&sd, &ReleaseArgs::default()).unwrap();
    assert_eq!(derived, cfg, "self-configuration from the shapes");
    assert_eq!(load(&sd).unwrap(), Vec::<String>::new());

    let mut missing = sd.clone();
    missing.tensors.remove("transformer_blocks.0.ff.w2.bias");
    let err = load(&missing).unwrap_err();
    assert!(
        err.contains("missing tensor 'transformer_blocks.0.ff.w2.bias'"),
        "{err}"
    );

    let mut extra = sd.clone();
    let t = Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap();
    extra.tensors.insert("final_norm.weight".into(), t.clone());
    let err = load(&extra).unwrap_err();
    assert!(
        err.contains("unexpected") && err.contains("final_norm.weight"),
        "{err}"
    );

    let mut ignored = sd.clone();
    ignored.tensors.insert("proj_in.weight".into(), t);
    assert_eq!(load(&ignored).unwrap(), vec!["proj_in.weight".to_string()]);

    let mut reshaped = sd.clone();
    reshaped.tensors.insert(
        "fingers_proj_out.weight".into(),
        Tensor::zeros((44, 64), DType::F32, &Device::Cpu).unwrap(),
    );
    let err = load(&reshaped).unwrap_err();
    assert!(
        err.contains("'fingers_proj_out.weight' has shape [44, 64]") && err.contains("[45, 64]"),
        "{err}"
    );
}

#[test]
fn args_the_release_rejects_are_rejected_with_the_option_named() {
    let args = |json: &str| ReleaseArgs::parse(json).unwrap();
    let ok = r#"{"qn_arch": "transformer_cam_state", "q_granularity": 2}"#;
    args(ok).check_supported().unwrap();
    for (json, named) in [
        (r#"{"q_granularity": 2}"#, "qn_arch"),
        (
            r#"{"qn_arch": "transformer_cam_state", "trans_residual_frame": "camera"}"#,
            "trans_residual_frame",
        ),
        (
            r#"{"qn_arch": "transformer_cam_state", "trans_base_edge_mode": "reflect"}"#,
            "trans_base_edge_mode",
        ),
        (
            r#"{"qn_arch": "transformer_cam_state", "qn_da3_depth_layernorm": true}"#,
            "qn_da3_depth_layernorm",
        ),
        (
            r#"{"qn_arch": "transformer_cam_state", "fm_pred_type": "x0"}"#,
            "fm_pred_type",
        ),
        (
            r#"{"qn_arch": "transformer_cam_state", "q_granularity": 4}"#,
            "q_granularity",
        ),
        (
            r#"{"qn_arch": "transformer_cam_state", "presence_head": true, "qn_kpt2d_dim": 42}"#,
            "presence_head, qn_kpt2d_dim",
        ),
    ] {
        let err = args(json).check_supported().unwrap_err().to_string();
        assert!(err.contains(named), "{json}: {err}");
    }
    let order = |o: &str| args(&format!(r#"{{"cross_attn_order": "{o}"}}"#)).cross_order(true);
    assert_eq!(
        order(" head, action,scene ,obs").unwrap(),
        vec![Cross::Head, Cross::Scene, Cross::Obs]
    );
    assert!(
        order("obs,head")
            .unwrap_err()
            .to_string()
            .contains("exactly once")
    );
    assert_eq!(
        args(r#"{"cross_attn_order": "obs,scene,action,head"}"#)
            .cross_order(false)
            .unwrap(),
        vec![Cross::Obs, Cross::Head]
    );
}

#[test]
fn quality_follows_the_release_formulas() {
    let sigma = [8.0f32, 250.0, 10.0, 300.0];
    // o = ln(1 + e) gives e back; a negative o clamps to e = 0 (q = 1); NaN gives q = 0.
    let o = [(1.0f32 + 16.0).ln(), (1.0f32 + 500.0).ln(), -0.3, f32::NAN];
    let (e, q) = quality_from_output(&o, sigma);
    assert!(
        (e[0] - 16.0).abs() < 1e-4 && (e[1] - 500.0).abs() < 1e-3,
        "{e:?}"
    );
    assert!((q[0] - (-2.0f32).exp()).abs() < 1e-6 && (q[1] - (-2.0f32).exp()).abs() < 1e-6);
    assert_eq!((e[2], q[2]), (0.0, 1.0));
    assert!(e[3].is_nan() && q[3] == 0.0);

    // The 108-channel map: wrist channels 0–5 and 51–53 of each hand take its wrist q.
    let qv: Vec<f32> = vec![0.1, 0.2, 0.3, 0.4];
    let q = Tensor::from_vec(qv, (1, 1, 4), &Device::Cpu).unwrap();
    let map: Vec<f32> = per_channel(&q)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    for (c, &m) in map.iter().enumerate() {
        let (hand, k) = (c / 54, c % 54);
        let want = [0.1, 0.2, 0.3, 0.4][2 * hand + usize::from((6..51).contains(&k))];
        assert_eq!(m, want, "channel {c}");
    }
    assert!((t_start(&per_channel(&q).unwrap()).unwrap() - 0.1).abs() < 1e-7);
    let high = Tensor::full(0.99f32, (1, 108, 2), &Device::Cpu).unwrap();
    assert_eq!(t_start(&high).unwrap(), 0.95);
}

#[test]
fn the_time_grid_runs_from_t_start_to_one_in_equal_f32_steps() {
    for start in [0.0, 0.145_964_115_858_078, 0.5, 0.95] {
        let g = time_grid(start, 20);
        assert_eq!(g.len(), 21);
        assert_eq!((g[0], g[20]), (start as f32, 1.0));
        let dt = (1.0 - start) / 20.0;
        for (i, &t) in g.iter().enumerate() {
            assert!(
                (f64::from(t) - (start + dt * i as f64)).abs() < 1.2e-7,
                "{start} {i}"
            );
        }
    }
}

#[test]
fn head_features_compose_as_the_release_does() {
    use super::clip::head_features;
    // R_wc(t) = rotation by a_t about z, centre c_t: the release gives R_wc(0)·R_wc(t)ᵀ =
    // rot(a_0 − a_t) and R_wc(0)·(c_t − c_0) (not the textbook R_wc(0)ᵀ·R_wc(t)).
    let cam = |a: f32, c: [f32; 3]| {
        [
            a.cos(),
            a.sin(),
            0.0,
            -a.sin(),
            a.cos(),
            0.0,
            c[0],
            c[1],
            c[2],
        ]
    };
    let (a0, a1) = (0.3f32, 1.1f32);
    let f = head_features(&[cam(a0, [1.0, 2.0, 3.0]), cam(a1, [1.5, 2.0, 3.0])]);
    let d = a0 - a1;
    // Rows 0–1 of rot(d) = [[cos d, −sin d, 0], [sin d, cos d, 0]].
    let want_rot = [d.cos(), -d.sin(), 0.0, d.sin(), d.cos(), 0.0];
    let want_t = [0.5 * a0.cos(), 0.5 * a0.sin(), 0.0];
    for k in 0..6 {
        assert!(
            (f[1][k] - want_rot[k]).abs() < 1e-6,
            "rotation {k}: {:?}",
            f[1]
        );
    }
    for k in 0..3 {
        assert!(
            (f[1][6 + k] - want_t[k]).abs() < 1e-6,
            "translation {k}: {:?}",
            f[1]
        );
    }
    assert!(
        f[0][..6]
            .iter()
            .zip([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
            .all(|(a, b)| (a - b).abs() < 1e-6)
    );
}

#[test]
fn the_world_proposal_lifts_raw_camera_columns_and_rotates_the_translation_as_a_point() {
    use super::clip::{ClipInputs, world_proposal};
    // Camera turned 90° about z at centre (1, 0, 0); a hand with unnormalised columns (×2).
    let cam = [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0];
    let mut block = [0f32; HAND_DIM];
    block[..3].copy_from_slice(&[0.1, 0.2, 0.3]); // p = transl
    block[3..9].copy_from_slice(&[2.0, 0.0, 0.0, 0.0, 2.0, 0.0]);
    block[9] = 0.7;
    let c = ClipInputs {
        pose_cam: vec![[block, block]],
        detected: vec![[true, false]],
        confidence: vec![[0.9, 0.0]],
        cam_feats: vec![cam],
        depth: None,
        visual: None,
        scene: None,
        betas: [0.0; 20],
    };
    let x = world_proposal(&c)[0];
    // R_wc·(2,0,0) = (0,2,0); R_wc·(0,2,0) = (−2,0,0); R_wc·(0.1,0.2,0.3) + c = (0.8,0.1,0.3).
    let want = [0.0, 2.0, 0.0, -2.0, 0.0, 0.0];
    assert!(
        x[..6].iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
        "{:?}",
        &x[..6]
    );
    assert_eq!(x[6], 0.7);
    let t = [0.8, 0.1, 0.3];
    assert!(
        x[51..54].iter().zip(t).all(|(a, b)| (a - b).abs() < 1e-6),
        "{:?}",
        &x[51..54]
    );
    assert!(
        x[54..].iter().all(|&v| v == 0.0),
        "the undetected hand's block is zero"
    );
}

/// Checkpoint configurations are strict: a misspelt key is an error, never a default.
#[test]
fn a_misspelt_or_unknown_config_key_is_an_error() {
    let mut good = serde_json::to_value(crate::DenoiserConfig::small()).unwrap();
    assert!(serde_json::from_value::<crate::DenoiserConfig>(good.clone()).is_ok());
    let depth = good["depth"].clone();
    good.as_object_mut().unwrap().remove("depth");
    good["detph"] = depth;
    let err = serde_json::from_value::<crate::DenoiserConfig>(good)
        .unwrap_err()
        .to_string();
    assert!(err.contains("detph"), "{err}");
    let mut q = serde_json::to_value(crate::QualityNetConfig::small()).unwrap();
    q["heads_"] = 4.into();
    assert!(serde_json::from_value::<crate::QualityNetConfig>(q).is_err());
}
