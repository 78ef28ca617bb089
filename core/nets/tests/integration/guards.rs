//! Guard tests for both networks and the training core (shared/specs/candle.md §2, §5):
//! parameter budgets, gradients reach every parameter, train and inference paths agree,
//! adaLN-Zero starts at exactly zero, a tiny model overfits, checkpoints round-trip, runs are
//! reproducible and resume bit-identically.

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use stablehand_geometry::state::{STATE_DIM, is_wrist_channel};
use stablehand_nets::flow::PathStart;
use stablehand_nets::layers::frozen;
use stablehand_nets::seeded::{rand_uniform, randn};
use stablehand_nets::train::{
    AdamW, DenoiserBatch, OptimConfig, QualityBatch, count_params, denoiser_loss, load_params,
    param_tensors, quality_loss,
};
use stablehand_nets::{Conditioning, Denoiser, DenoiserConfig, QualityNet, QualityNetConfig};
use stablehand_rng::Rng;

const DEV: Device = Device::Cpu;

fn tiny_dit() -> DenoiserConfig {
    DenoiserConfig {
        hidden: 32,
        depth: 2,
        heads: 4,
        ffn_mult: 2,
        scene_dim: 6,
        visual_dim: 5,
        time_embed_dim: 16,
        ..DenoiserConfig::small()
    }
}

fn tiny_qn() -> QualityNetConfig {
    QualityNetConfig {
        hidden: 32,
        layers: 2,
        heads: 4,
        ffn: 64,
        head_hidden: 16,
        camera_cross_layers: vec![1],
        rope_base: 10000.0,
        inputs: Default::default(),
    }
}

fn build<M>(f: impl FnOnce(VarBuilder) -> Result<M>) -> (VarMap, M) {
    let vm = VarMap::new();
    // Seeded init: candle's CPU RNG cannot be seeded, and guard tests must be reproducible.
    let m = f(stablehand_nets::seeded::seeded_var_builder(&vm, 1, &DEV)).unwrap();
    (vm, m)
}

fn cond(rng: &mut Rng, b: usize, t: usize, cfg: &DenoiserConfig) -> Conditioning {
    Conditioning {
        camera: randn(rng, &[b, t, 9], &DEV).unwrap(),
        obs: randn(rng, &[b, t, 108], &DEV).unwrap(),
        scene: (cfg.scene_dim > 0).then(|| randn(rng, &[b, t, cfg.scene_dim], &DEV).unwrap()),
        visual: (cfg.visual_dim > 0).then(|| randn(rng, &[b, t, 2, cfg.visual_dim], &DEV).unwrap()),
    }
}

fn dit_batch(seed: u64, b: usize, t: usize, cfg: &DenoiserConfig) -> DenoiserBatch {
    let mut rng = Rng::new(seed);
    DenoiserBatch {
        x1: randn(&mut rng, &[b, t, 108], &DEV).unwrap(),
        quality: rand_uniform(&mut rng, &[b, t, 4], &DEV).unwrap(),
        cond: cond(&mut rng, b, t, cfg),
    }
}

fn qn_batch(seed: u64, b: usize, t: usize) -> QualityBatch {
    let mut rng = Rng::new(seed);
    let valid: Vec<f32> = (0..b * t * 2)
        .map(|i| if i % 7 == 3 { 0.0 } else { 1.0 })
        .collect();
    QualityBatch {
        obs: randn(&mut rng, &[b, t, 108], &DEV).unwrap(),
        detected: Tensor::from_vec(valid.clone(), (b, t, 2), &DEV).unwrap(),
        context: randn(&mut rng, &[b, t, 9], &DEV).unwrap(),
        target_log1p: (rand_uniform(&mut rng, &[b, t, 4], &DEV).unwrap() * 3.0).unwrap(),
        valid: Tensor::from_vec(valid, (b, t, 2), &DEV).unwrap(),
    }
}

/// Replace every parameter by small random values, so that adaLN-Zero's zeros do not make
/// comparisons trivially equal.
fn randomize(vm: &VarMap, seed: u64) {
    let mut rng = Rng::new(seed);
    let mut vars: Vec<_> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (_, v) in vars {
        let t = (randn(&mut rng, v.dims(), &DEV).unwrap() * 0.2).unwrap();
        v.set(&t).unwrap();
    }
}

fn max_abs(t: &Tensor) -> f32 {
    stablehand_nets::train::max_abs(t).unwrap()
}

#[test]
fn paper_presets_meet_the_parameter_budget() {
    let (dit, _) = build(|vb| Denoiser::new(&DenoiserConfig::paper(), vb));
    let (qn, _) = build(|vb| QualityNet::new(&QualityNetConfig::paper(), vb));
    let (d, q) = (count_params(&dit), count_params(&qn));
    println!("paper preset: DiT {d} parameters, QN {q} parameters");
    assert!(
        (d as f64 / 66.8e6 - 1.0).abs() <= 0.03,
        "DiT {d} not within 3 % of 66.8 M"
    );
    assert!(
        (q as f64 / 3.6e6 - 1.0).abs() <= 0.10,
        "QN {q} not within 10 % of 3.6 M"
    );
}

#[test]
fn denoiser_outputs_exactly_zero_at_init() {
    let cfg = tiny_dit();
    let (_, dit) = build(|vb| Denoiser::new(&cfg, vb));
    let b = dit_batch(1, 2, 6, &cfg);
    let tau = Tensor::new(&[0.3f32, 0.9], &DEV).unwrap();
    let v = dit.forward(&b.x1, &tau, &b.quality, &b.cond, true).unwrap();
    assert_eq!(v.dims(), &[2, 6, 108]);
    assert_eq!(max_abs(&v), 0.0);
}

#[test]
fn every_parameter_gets_a_gradient() {
    let cfg = tiny_dit();
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 3);
    let loss = denoiser_loss(
        &dit,
        &dit_batch(2, 2, 6, &cfg),
        PathStart::Clean,
        &mut Rng::new(5),
    )
    .unwrap();
    let grads = loss.total.backward().unwrap();
    for (name, var) in vm.data().lock().unwrap().iter() {
        let g = grads
            .get(var)
            .unwrap_or_else(|| panic!("DiT parameter {name} has no gradient"));
        assert!(
            max_abs(g) > 0.0,
            "DiT parameter {name} has an all-zero gradient"
        );
    }
    let (vq, qn) = build(|vb| QualityNet::new(&tiny_qn(), vb));
    let grads = quality_loss(&qn, &qn_batch(4, 2, 10))
        .unwrap()
        .backward()
        .unwrap();
    for (name, var) in vq.data().lock().unwrap().iter() {
        let g = grads
            .get(var)
            .unwrap_or_else(|| panic!("QN parameter {name} has no gradient"));
        assert!(
            max_abs(g) > 0.0,
            "QN parameter {name} has an all-zero gradient"
        );
    }
}

#[test]
fn the_observation_start_is_the_papers_path_where_the_observation_is_exact() {
    let cfg = tiny_dit();
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 7);
    let loss = |b: &DenoiserBatch, start| {
        let l = denoiser_loss(&dit, b, start, &mut Rng::new(11)).unwrap();
        l.total.to_scalar::<f32>().unwrap()
    };
    let mut b = dit_batch(8, 2, 6, &cfg);
    b.cond.obs = b.x1.clone();
    let (clean, observed) = (loss(&b, PathStart::Clean), loss(&b, PathStart::Observation));
    assert!(
        (clean - observed).abs() <= 1e-5 * clean.abs(),
        "{clean} vs {observed}"
    );
    // An observation with an error: the path (and so the loss) is no longer the paper's.
    b.cond.obs = (&b.x1 + 0.5).unwrap();
    let (clean, observed) = (loss(&b, PathStart::Clean), loss(&b, PathStart::Observation));
    assert!(
        (clean - observed).abs() > 1e-2 * clean.abs(),
        "{clean} vs {observed}"
    );
}

#[test]
fn the_fingers_start_is_the_papers_path_on_wrists_and_the_samplers_on_fingers() {
    let cfg = tiny_dit();
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 8);
    let loss = |b: &DenoiserBatch, start| {
        let l = denoiser_loss(&dit, b, start, &mut Rng::new(12)).unwrap();
        l.total.to_scalar::<f32>().unwrap()
    };
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * a.abs();
    // An error of 0.5 on the wrist channels (p, r) only, or on the finger channels only.
    let error_on = |wrist: bool| {
        let m: Vec<f32> = (0..STATE_DIM)
            .map(|c| {
                if is_wrist_channel(c) == wrist {
                    0.5
                } else {
                    0.0
                }
            })
            .collect();
        Tensor::from_vec(m, STATE_DIM, &DEV).unwrap()
    };
    let mut b = dit_batch(8, 2, 6, &cfg);
    b.cond.obs = b.x1.broadcast_add(&error_on(true)).unwrap();
    let (clean, fingers) = (loss(&b, PathStart::Clean), loss(&b, PathStart::Fingers));
    assert!(close(clean, fingers), "wrist error: {clean} vs {fingers}");
    assert!(!close(loss(&b, PathStart::Observation), fingers));
    b.cond.obs = b.x1.broadcast_add(&error_on(false)).unwrap();
    let (observed, fingers) = (
        loss(&b, PathStart::Observation),
        loss(&b, PathStart::Fingers),
    );
    assert!(
        close(observed, fingers),
        "finger error: {observed} vs {fingers}"
    );
    assert!(!close(loss(&b, PathStart::Clean), fingers));
}

#[test]
fn train_and_inference_paths_agree() {
    let cfg = tiny_dit();
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 7);
    let b = dit_batch(8, 2, 7, &cfg);
    let tau = Tensor::new(&[0.1f32, 0.6], &DEV).unwrap();
    let a = dit.forward(&b.x1, &tau, &b.quality, &b.cond, true).unwrap();
    let c = dit
        .forward(&b.x1, &tau, &b.quality, &b.cond, false)
        .unwrap();
    assert!(max_abs(&a) > 1e-3, "outputs are not trivially zero");
    assert!(max_abs(&(&a - c).unwrap()) < 1e-5);
    // Built on frozen weights (stored transposed, read in place by the gemm), both paths.
    let dit_frozen = Denoiser::new(&cfg, frozen(&vm, &DEV).unwrap()).unwrap();
    for train in [false, true] {
        let f = dit_frozen
            .forward(&b.x1, &tau, &b.quality, &b.cond, train)
            .unwrap();
        assert!(
            max_abs(&(&a - f).unwrap()) < 1e-5,
            "frozen DiT, train {train}"
        );
    }

    let (vq, qn) = build(|vb| QualityNet::new(&tiny_qn(), vb));
    randomize(&vq, 9);
    let qb = qn_batch(10, 2, 9);
    let input = stablehand_nets::QualityInput {
        obs: &qb.obs,
        detected: &qb.detected,
        context: &qb.context,
    };
    let composed = qn.forward(&input, true).unwrap();
    let d = (&composed - qn.forward(&input, false).unwrap()).unwrap();
    assert!(max_abs(&d) < 1e-5);
    let qn_frozen = QualityNet::new(&tiny_qn(), frozen(&vq, &DEV).unwrap()).unwrap();
    for train in [false, true] {
        let d = (&composed - qn_frozen.forward(&input, train).unwrap()).unwrap();
        assert!(max_abs(&d) < 1e-5, "frozen QN, train {train}");
    }
}

#[test]
fn the_inference_forward_split_over_cores_matches_the_training_path() {
    // On 2 and 3 cores the fused path splits each forward's rows into one part per core:
    // tokens at batch 1 (the parts meet at self-attention; 800 tokens, so uneven on 3 cores),
    // whole sequences at batch 2 and 9 (as 4 and 5) on 2 cores, none at batch 2 on 3 (too
    // uneven) or on 1 core. Every split gives the same velocity.
    let cfg = tiny_dit();
    let (vm, _) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 11);
    let dit = Denoiser::new(&cfg, frozen(&vm, &DEV).unwrap()).unwrap();
    for (batch, threads, axis) in [
        (1, 1, None),
        (1, 2, Some(1)),
        (1, 3, Some(1)),
        (2, 2, Some(0)),
        (9, 2, Some(0)),
        (2, 3, None),
    ] {
        let b = dit_batch(12, batch, if batch == 1 { 200 } else { 48 }, &cfg);
        let tau = Tensor::full(0.4f32, batch, &DEV).unwrap();
        let expected = dit.forward(&b.x1, &tau, &b.quality, &b.cond, true).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let (got, parts) = pool.install(|| {
            let p = dit.prepare(&b.quality, &b.cond, false).unwrap();
            let v = dit.forward_prepared(&b.x1, &tau, &p, false).unwrap();
            // Prepared for inference, a training forward is refused, split or not.
            assert!(dit.forward_prepared(&b.x1, &tau, &p, true).is_err());
            (v, p.parts().map(|p| (p.axis, p.ranges.len())))
        });
        assert_eq!(
            parts,
            axis.map(|a| (a, threads)),
            "batch {batch}, {threads} cores"
        );
        let d = max_abs(&(&expected - got).unwrap());
        assert!(d < 1e-5, "batch {batch}, {threads} cores: {d}");
    }
}

#[test]
fn frozen_channels_stay_at_the_observation_through_the_solve() {
    let cfg = tiny_dit();
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    randomize(&vm, 11);
    let mut rng = Rng::new(12);
    let c = cond(&mut rng, 1, 5, &cfg);
    let y = randn(&mut rng, &[1, 5, 108], &DEV).unwrap();
    let eps = randn(&mut rng, &[1, 5, 108], &DEV).unwrap();
    // Left wrist and right fingers fully trusted, the rest unknown.
    let q = Tensor::from_vec([1f32, 0.0, 0.3, 1.0].repeat(5), (1, 5, 4), &DEV).unwrap();
    let x = dit.sample(&y, &q, &c, &eps, 20).unwrap();
    let (xv, yv) = (
        x.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
    );
    for t in 0..5 {
        for ch in (0..9).chain(63..108) {
            assert_eq!(
                xv[t * 108 + ch],
                yv[t * 108 + ch],
                "frozen channel {ch} moved at frame {t}"
            );
        }
        assert!((9..63).any(|ch| xv[t * 108 + ch] != yv[t * 108 + ch]));
    }
}

/// Train `steps` steps on one fixed batch with fixed τ/ε (a deterministic regression).
fn overfit_dit(steps: usize) -> (f32, f32) {
    let cfg = DenoiserConfig {
        gate_velocity: false,
        ..tiny_dit()
    };
    let (vm, dit) = build(|vb| Denoiser::new(&cfg, vb));
    let mut batch = dit_batch(13, 2, 6, &cfg);
    // A smooth clean trajectory, so that L_smooth has a near-zero floor as real motion does.
    let smooth: Vec<f32> = (0..2 * 6 * 108)
        .map(|i| ((i / 108 % 6) as f32 * 0.3 + (i % 108) as f32).sin())
        .collect();
    batch.x1 = Tensor::from_vec(smooth, (2, 6, 108), &DEV).unwrap();
    let ocfg = OptimConfig {
        lr: 3e-3,
        warmup_steps: 10,
        total_steps: 100_000,
        ..OptimConfig::paper(1)
    };
    let mut opt = AdamW::new(&vm, ocfg).unwrap();
    let (mut first, mut last) = (0.0, 0.0);
    for s in 0..steps {
        let loss = denoiser_loss(&dit, &batch, PathStart::Clean, &mut Rng::new(99)).unwrap();
        let l = loss.total.to_scalar::<f32>().unwrap();
        if s == 0 {
            first = l;
        }
        last = l;
        opt.step(&vm, &loss.total.backward().unwrap()).unwrap();
    }
    (first, last)
}

#[test]
fn a_tiny_denoiser_overfits_a_fixed_batch() {
    let (first, last) = overfit_dit(400);
    assert!(first / last >= 100.0, "loss fell only {first} → {last}");
}

#[test]
fn a_tiny_quality_net_overfits_a_fixed_batch() {
    let (vm, qn) = build(|vb| QualityNet::new(&tiny_qn(), vb));
    let batch = qn_batch(14, 2, 8);
    let mut opt = AdamW::new(
        &vm,
        OptimConfig {
            lr: 3e-3,
            warmup_steps: 10,
            total_steps: 100_000,
            ..OptimConfig::paper(1)
        },
    )
    .unwrap();
    let first = quality_loss(&qn, &batch)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let mut last = first;
    for _ in 0..600 {
        let loss = quality_loss(&qn, &batch).unwrap();
        last = loss.to_scalar::<f32>().unwrap();
        opt.step(&vm, &loss.backward().unwrap()).unwrap();
    }
    assert!(first / last >= 100.0, "loss fell only {first} → {last}");
}

/// `n` training steps of the tiny DiT from seed-determined init, batches and noise.
fn run(
    vm: &VarMap,
    dit: &Denoiser,
    opt: &mut AdamW,
    cfg: &DenoiserConfig,
    from: usize,
    to: usize,
) -> f32 {
    let mut l = 0.0;
    for step in from..to {
        let batch = dit_batch(1000 + step as u64, 2, 6, cfg);
        let loss = denoiser_loss(
            dit,
            &batch,
            PathStart::Clean,
            &mut Rng::derive(42, step as u64),
        )
        .unwrap();
        l = loss.total.to_scalar::<f32>().unwrap();
        opt.step(vm, &loss.total.backward().unwrap()).unwrap();
    }
    l
}

fn fresh(cfg: &DenoiserConfig) -> (VarMap, Denoiser, AdamW) {
    let (vm, dit) = build(|vb| Denoiser::new(cfg, vb));
    randomize(&vm, 42); // the seed fixes the init
    let opt = AdamW::new(
        &vm,
        OptimConfig {
            lr: 1e-3,
            warmup_steps: 2,
            total_steps: 20,
            ..OptimConfig::paper(20)
        },
    )
    .unwrap();
    (vm, dit, opt)
}

fn snapshot(vm: &VarMap) -> Vec<(String, Vec<f32>)> {
    let mut p: Vec<_> = param_tensors(vm)
        .unwrap()
        .into_iter()
        .map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect();
    p.sort_by(|a, b| a.0.cmp(&b.0));
    p
}

#[test]
fn same_seed_same_result_and_resume_is_bit_identical() {
    let cfg = tiny_dit();
    let (vm_a, dit_a, mut opt_a) = fresh(&cfg);
    let la = run(&vm_a, &dit_a, &mut opt_a, &cfg, 0, 6);
    let (vm_b, dit_b, mut opt_b) = fresh(&cfg);
    let lb = run(&vm_b, &dit_b, &mut opt_b, &cfg, 0, 6);
    assert_eq!(la.to_bits(), lb.to_bits());
    assert_eq!(snapshot(&vm_a), snapshot(&vm_b));

    // Interrupted run: 3 steps, checkpoint (params + moments + step), restore into a fresh model.
    let (vm_c, dit_c, mut opt_c) = fresh(&cfg);
    run(&vm_c, &dit_c, &mut opt_c, &cfg, 0, 3);
    let (params, moments, step) = (
        param_tensors(&vm_c).unwrap(),
        opt_c.state_tensors(),
        opt_c.step,
    );
    let (vm_d, dit_d, mut opt_d) = fresh(&cfg);
    load_params(&vm_d, &params).unwrap();
    opt_d.load_state_tensors(&moments, step).unwrap();
    assert_eq!(snapshot(&vm_d), snapshot(&vm_c), "save → load is exact");
    run(&vm_d, &dit_d, &mut opt_d, &cfg, 3, 6);
    assert_eq!(
        snapshot(&vm_d),
        snapshot(&vm_a),
        "resumed run differs from the uninterrupted one"
    );
}

#[test]
fn loading_a_mismatched_checkpoint_is_an_error() {
    let (vm, _) = build(|vb| Denoiser::new(&tiny_dit(), vb));
    let mut params = param_tensors(&vm).unwrap();
    let key = params.keys().next().unwrap().clone();
    params.insert(key.clone(), Tensor::zeros(3, DType::F32, &DEV).unwrap());
    let err = load_params(&vm, &params).unwrap_err().to_string();
    assert!(err.contains(&key), "{err}");
    params.remove(&key);
    assert!(
        load_params(&vm, &params)
            .unwrap_err()
            .to_string()
            .contains("lacks")
    );
}

#[test]
fn bf16_compute_tracks_f32() {
    // The bf16 path (meant for CUDA) runs on any device; on CPU it only checks the casts.
    let cfg = tiny_dit();
    let vm = VarMap::new();
    let dit = Denoiser::new(
        &cfg,
        stablehand_nets::seeded::seeded_var_builder(&vm, 5, &DEV),
    )
    .unwrap();
    randomize(&vm, 17);
    let b = dit_batch(18, 2, 6, &cfg);
    let tau = Tensor::new(&[0.2f32, 0.7], &DEV).unwrap();
    let f32_out = dit
        .forward(&b.x1, &tau, &b.quality, &b.cond, false)
        .unwrap();
    let dit = dit.with_compute_dtype(DType::BF16);
    let bf16_out = dit
        .forward(&b.x1, &tau, &b.quality, &b.cond, false)
        .unwrap();
    assert_eq!(
        bf16_out.dtype(),
        DType::F32,
        "the velocity is returned in f32"
    );
    let rel = max_abs(&(&bf16_out - &f32_out).unwrap()) / max_abs(&f32_out);
    assert!(rel < 0.05, "bf16 deviates by {rel} relative");
    // Training through the bf16 path reaches every parameter.
    let loss = denoiser_loss(&dit, &b, PathStart::Clean, &mut Rng::new(3)).unwrap();
    let grads = loss.total.backward().unwrap();
    assert!(vm.all_vars().iter().all(|v| grads.get(v).is_some()));
}
