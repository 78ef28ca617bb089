//! The three protocols' per-hand and per-clip computations (metrics.md §2–4).

use crate::{ClipMetrics, HAWOR_MIN_RUN, HAWOR_WINDOW, HandMetrics, Protocol, Stat, Track};
use stablehand_geometry::Vec3;
use stablehand_geometry::sim3::{Fit, Sim3, umeyama};
use stablehand_geometry::world;

/// e(P, G) = (1/K) Σ_k ‖P_k − G_k‖ in mm (metrics.md §1.3), after mapping P through `sim`.
fn frame_error_mm(sim: Option<&Sim3>, pred: &[Vec3], gt: &[Vec3]) -> f64 {
    let sum: f64 = pred
        .iter()
        .zip(gt)
        .map(|(p, g)| match sim {
            Some(s) => (s.apply(p) - g).norm(),
            None => (p - g).norm(),
        })
        .sum();
    sum / pred.len() as f64 * 1000.0
}

/// Release WA: e(P − P₀, G − G₀), wrist-relative per frame; the wrist row adds 0 but counts.
pub fn wrist_relative_error_mm(pred: &[Vec3], gt: &[Vec3]) -> f64 {
    let sum: f64 = pred
        .iter()
        .zip(gt)
        .map(|(p, g)| ((p - pred[0]) - (g - gt[0])).norm())
        .sum();
    sum / pred.len() as f64 * 1000.0
}

/// Per-frame PA: a separate Sim(3) on the joints of frame t (frames with a degenerate fit are
/// not scored).
fn pa_frame_mm(track: &Track, t: usize) -> Option<f64> {
    procrustes_error_mm(track.pred_at(t), track.gt_at(t))
}

/// One frame's PA error: the joints' mean error (mm) after their own Sim(3), prediction → GT;
/// `None` where the fit is degenerate.
pub fn procrustes_error_mm(pred: &[Vec3], gt: &[Vec3]) -> Option<f64> {
    umeyama(pred, gt, Fit::Similarity).map(|s| frame_error_mm(Some(&s), pred, gt))
}

/// One Sim(3) fitted on all joints of `frames`, prediction → GT.
fn fit_frames(track: &Track, frames: &[usize]) -> Option<Sim3> {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for &t in frames {
        x.extend_from_slice(track.pred_at(t));
        y.extend_from_slice(track.gt_at(t));
    }
    umeyama(&x, &y, Fit::Similarity)
}

/// Acceleration error at frame t (t−1, t, t+1 all valid): (1/K) Σ_k ‖a_t(P)_k − a_t(G)_k‖ · f²,
/// m/s² (metrics.md §1.5).
fn accel_error(track: &Track, t: usize, fps: f64) -> f64 {
    let (p0, p1, p2) = (track.pred_at(t - 1), track.pred_at(t), track.pred_at(t + 1));
    let (g0, g1, g2) = (track.gt_at(t - 1), track.gt_at(t), track.gt_at(t + 1));
    let sum: f64 = (0..track.joints)
        .map(|k| ((p2[k] - 2.0 * p1[k] + p0[k]) - (g2[k] - 2.0 * g1[k] + g0[k])).norm())
        .sum();
    sum / track.joints as f64 * fps * fps
}

/// RTE over one run (the `hawor` formula, `compute_rte`): rigid Umeyama of predicted onto GT
/// `transl` over the run, then ‖G_t − (R P_t + t)‖ / D × 100 with D the GT path length. Returns
/// `false` when D ≈ 0 (static hand) and nothing was scored.
fn rte_run(pred: &[Vec3], gt: &[Vec3], out: &mut Stat) -> bool {
    let path: f64 = gt.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let Some(fit) = (path > 1e-9)
        .then(|| umeyama(pred, gt, Fit::Rigid))
        .flatten()
    else {
        return false;
    };
    for (p, g) in pred.iter().zip(gt) {
        out.push((g - fit.apply(p)).norm() / path * 100.0);
    }
    true
}

/// Score one hand of one clip. `None` when the protocol does not score the hand at all
/// (`paper`/`release`: fewer than 2 valid frames; `hawor`: no run of ≥ 16 frames).
pub fn evaluate_hand(protocol: Protocol, track: &Track, fps: f64) -> Option<HandMetrics> {
    match protocol {
        Protocol::Paper | Protocol::Release => evaluate_clip_protocol(protocol, track, fps),
        Protocol::Hawor => evaluate_hawor(track, fps),
    }
}

fn evaluate_clip_protocol(protocol: Protocol, track: &Track, fps: f64) -> Option<HandMetrics> {
    let valid: Vec<usize> = (0..track.frames()).filter(|&t| track.valid[t]).collect();
    if valid.len() < 2 {
        return None;
    }
    let mut m = HandMetrics {
        n_frames: valid.len(),
        ..HandMetrics::default()
    };
    // `paper`: W on the first valid frame's K joints; WA on all valid frames jointly.
    let (w_fit, wa_fit) = match protocol {
        Protocol::Paper => (fit_frames(track, &valid[..1]), fit_frames(track, &valid)),
        _ => (None, None),
    };
    for &t in &valid {
        let (p, g) = (track.pred_at(t), track.gt_at(t));
        if let Some(e) = pa_frame_mm(track, t) {
            m.pa_mpjpe_mm.push(e);
        }
        match protocol {
            Protocol::Paper => {
                if let (Some(w), Some(wa)) = (&w_fit, &wa_fit) {
                    m.w_mpjpe_mm.push(frame_error_mm(Some(w), p, g));
                    m.wa_mpjpe_mm.push(frame_error_mm(Some(wa), p, g));
                }
            }
            _ => {
                m.w_mpjpe_mm.push(frame_error_mm(None, p, g));
                m.wa_mpjpe_mm.push(wrist_relative_error_mm(p, g));
            }
        }
    }
    // AccEr on valid triples of the uncompacted axis: never accelerate across a gap.
    for t in 1..track.frames().saturating_sub(1) {
        if track.valid[t - 1] && track.valid[t] && track.valid[t + 1] {
            m.accel_err_m_s2.push(accel_error(track, t, fps));
        }
    }
    m.n_triples = m.accel_err_m_s2.count;
    // `paper` has no RTE; we report the `hawor` formula on the compacted valid frames.
    if let (Protocol::Paper, Some((tp, tg))) = (protocol, track.transl) {
        let pick = |v: &[Vec3]| valid.iter().map(|&t| v[t]).collect::<Vec<_>>();
        if !rte_run(&pick(tp), &pick(tg), &mut m.rte_pct) {
            m.rte_static_runs += 1;
        }
    }
    Some(m)
}

fn evaluate_hawor(track: &Track, fps: f64) -> Option<HandMetrics> {
    let runs: Vec<_> = world::runs(track.valid)
        .into_iter()
        .filter(|r| r.len() >= HAWOR_MIN_RUN)
        .collect();
    if runs.is_empty() {
        return None;
    }
    let mut m = HandMetrics::default();
    for run in &runs {
        let frames: Vec<usize> = run.clone().collect();
        for &t in &frames {
            if let Some(e) = pa_frame_mm(track, t) {
                m.pa_mpjpe_mm.push(e);
            }
        }
        // W and WA: re-aligned per 100-frame window; W on the window's first two frames.
        for window in frames.chunks(HAWOR_WINDOW) {
            let w_fit = fit_frames(track, &window[..window.len().min(2)]);
            let wa_fit = fit_frames(track, window);
            for &t in window {
                let (p, g) = (track.pred_at(t), track.gt_at(t));
                if let (Some(w), Some(wa)) = (&w_fit, &wa_fit) {
                    m.w_mpjpe_mm.push(frame_error_mm(Some(w), p, g));
                    m.wa_mpjpe_mm.push(frame_error_mm(Some(wa), p, g));
                }
            }
            m.n_frames += window.len();
        }
        // AccEr: values at t = 1..L−2 of the run, minus the first and the last (L − 4 values).
        let interior: Vec<usize> = frames[1..frames.len() - 1].to_vec();
        if interior.len() > 2 {
            for &t in &interior[1..interior.len() - 1] {
                m.accel_err_m_s2.push(accel_error(track, t, fps));
            }
        }
        if let Some((tp, tg)) = track.transl
            && !rte_run(&tp[run.clone()], &tg[run.clone()], &mut m.rte_pct)
        {
            m.rte_static_runs += 1;
        }
    }
    m.n_triples = m.accel_err_m_s2.count;
    Some(m)
}

/// MRRPE over frames where both hands are valid: ‖(P^L₀ − P^R₀) − (G^L₀ − G^R₀)‖ in mm, no
/// alignment. `release` needs at least 2 such frames; `paper` and `hawor` at least 1.
pub fn mrrpe(protocol: Protocol, left: &Track, right: &Track) -> Stat {
    let mut s = Stat::default();
    let frames = left.frames().min(right.frames());
    for t in 0..frames {
        if left.valid[t] && right.valid[t] {
            let pred = left.pred_at(t)[0] - right.pred_at(t)[0];
            let gt = left.gt_at(t)[0] - right.gt_at(t)[0];
            s.push((pred - gt).norm() * 1000.0);
        }
    }
    if protocol == Protocol::Release && s.count < 2 {
        return Stat::default();
    }
    s
}

/// Score both hands of a clip (either may be absent) and MRRPE when both are present.
pub fn evaluate_clip(
    protocol: Protocol,
    clip_id: &str,
    left: Option<&Track>,
    right: Option<&Track>,
    fps: f64,
) -> ClipMetrics {
    let score = |t: Option<&Track>| t.and_then(|t| evaluate_hand(protocol, t, fps));
    ClipMetrics {
        clip_id: clip_id.to_string(),
        hands: [score(left), score(right)],
        mrrpe_mm: match (left, right) {
            (Some(l), Some(r)) => mrrpe(protocol, l, r),
            _ => Stat::default(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aggregate;
    use stablehand_geometry::rotation::axis_angle_to_matrix;

    const K: usize = 16;

    /// A moving, non-rigid GT track: joints on a wobbling spiral.
    fn gt_track(t_len: usize) -> Vec<Vec3> {
        (0..t_len)
            .flat_map(|t| {
                (0..K).map(move |k| {
                    let (tf, kf) = (t as f64, k as f64);
                    Vec3::new(
                        0.05 * (kf * 0.7 + 0.1 * tf).cos() + 0.002 * tf,
                        0.05 * (kf * 0.7).sin() + 0.01 * (0.2 * tf).sin(),
                        0.01 * kf + 0.003 * (0.3 * tf + kf).sin(),
                    )
                })
            })
            .collect()
    }

    fn track<'a>(pred: &'a [Vec3], gt: &'a [Vec3], valid: &'a [bool]) -> Track<'a> {
        Track {
            pred,
            gt,
            valid,
            joints: K,
            transl: None,
        }
    }

    fn sim(s: f64) -> Sim3 {
        Sim3 {
            scale: s,
            rotation: axis_angle_to_matrix(&Vec3::new(0.3, -0.5, 0.8)),
            translation: Vec3::new(0.4, -0.1, 0.2),
        }
    }

    #[test]
    fn global_similarity_is_invisible_to_aligned_metrics_but_not_release_w() {
        let gt = gt_track(150);
        let s = sim(1.3);
        let pred: Vec<Vec3> = gt.iter().map(|g| s.apply(g)).collect();
        let valid = vec![true; 150];
        let tr = track(&pred, &gt, &valid);
        for p in [Protocol::Paper, Protocol::Hawor] {
            let m = evaluate_hand(p, &tr, 30.0).unwrap();
            for v in [m.pa_mpjpe_mm, m.w_mpjpe_mm, m.wa_mpjpe_mm] {
                assert!(v.mean().unwrap() < 1e-6, "{p:?} {v:?}");
            }
        }
        let r = evaluate_hand(Protocol::Release, &tr, 30.0).unwrap();
        assert!(r.pa_mpjpe_mm.mean().unwrap() < 1e-6);
        assert!(r.w_mpjpe_mm.mean().unwrap() > 10.0);
    }

    #[test]
    fn per_frame_translation_leaves_release_wa_pa_and_constant_accel() {
        let gt = gt_track(60);
        let pred: Vec<Vec3> = gt
            .iter()
            .enumerate()
            .map(|(i, g)| g + Vec3::new(0.01 * (i / K) as f64, 0.0, 0.0))
            .collect();
        let valid = vec![true; 60];
        let m = evaluate_hand(Protocol::Release, &track(&pred, &gt, &valid), 30.0).unwrap();
        assert!(m.wa_mpjpe_mm.mean().unwrap() < 1e-9);
        assert!(m.pa_mpjpe_mm.mean().unwrap() < 1e-6);
        // The offset grows linearly in t: zero second difference.
        assert!(m.accel_err_m_s2.mean().unwrap() < 1e-9);
        assert!(m.w_mpjpe_mm.mean().unwrap() > 100.0);
    }

    #[test]
    fn one_invalid_frame_removes_three_triples() {
        let gt = gt_track(40);
        let valid_all = vec![true; 40];
        let mut valid_gap = valid_all.clone();
        valid_gap[20] = false;
        let a = evaluate_hand(Protocol::Paper, &track(&gt, &gt, &valid_all), 30.0).unwrap();
        let b = evaluate_hand(Protocol::Paper, &track(&gt, &gt, &valid_gap), 30.0).unwrap();
        assert_eq!(a.n_triples, 38);
        assert_eq!(b.n_triples, 35);
    }

    #[test]
    fn short_runs_and_single_frames_are_skipped() {
        let gt = gt_track(40);
        let mut valid = vec![false; 40];
        valid[5..20].fill(true); // 15 frames
        assert!(evaluate_hand(Protocol::Hawor, &track(&gt, &gt, &valid), 30.0).is_none());
        assert!(evaluate_hand(Protocol::Paper, &track(&gt, &gt, &valid), 30.0).is_some());
        let mut one = vec![false; 40];
        one[3] = true;
        assert!(evaluate_hand(Protocol::Paper, &track(&gt, &gt, &one), 30.0).is_none());
        assert!(evaluate_hand(Protocol::Release, &track(&gt, &gt, &one), 30.0).is_none());
    }

    #[test]
    fn hawor_refits_w_on_frames_0_1_and_100_101() {
        // Frames 0..100 use one similarity, 100..150 another: with per-window fits on the first
        // two frames of each window, W is zero; the paper's single first-frame fit is not.
        let gt = gt_track(150);
        let (a, b) = (sim(1.1), sim(0.8));
        let b = Sim3 {
            translation: Vec3::new(-0.3, 0.2, 0.0),
            ..b
        };
        let pred: Vec<Vec3> = gt
            .iter()
            .enumerate()
            .map(|(i, g)| if i / K < 100 { a.apply(g) } else { b.apply(g) })
            .collect();
        let valid = vec![true; 150];
        let tr = track(&pred, &gt, &valid);
        let h = evaluate_hand(Protocol::Hawor, &tr, 30.0).unwrap();
        assert!(h.w_mpjpe_mm.mean().unwrap() < 1e-6);
        assert!(h.wa_mpjpe_mm.mean().unwrap() < 1e-6);
        assert_eq!(h.n_frames, 150);
        let p = evaluate_hand(Protocol::Paper, &tr, 30.0).unwrap();
        assert!(p.w_mpjpe_mm.mean().unwrap() > 10.0);
        // AccEr: L − 4 values per run.
        assert_eq!(h.n_triples, 146);
    }

    #[test]
    fn acceleration_matches_a_closed_form() {
        // Pred = GT + ½·a·t² along x for every joint: constant second difference a (per frame²).
        let gt = gt_track(30);
        let acc = 0.001;
        let pred: Vec<Vec3> = gt
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let t = (i / K) as f64;
                g + Vec3::new(0.5 * acc * t * t, 0.0, 0.0)
            })
            .collect();
        let valid = vec![true; 30];
        let m = evaluate_hand(Protocol::Paper, &track(&pred, &gt, &valid), 30.0).unwrap();
        assert!((m.accel_err_m_s2.mean().unwrap() - acc * 900.0).abs() < 1e-9);
    }

    #[test]
    fn mrrpe_closed_form_and_release_minimum() {
        let gt_l = gt_track(10);
        let gt_r: Vec<Vec3> = gt_l.iter().map(|g| g + Vec3::new(0.3, 0.0, 0.0)).collect();
        // Predicted right hand 4 mm further away in y than GT, left exact.
        let pred_r: Vec<Vec3> = gt_r
            .iter()
            .map(|g| g + Vec3::new(0.0, 0.004, 0.0))
            .collect();
        let valid = vec![true; 10];
        let (l, r) = (track(&gt_l, &gt_l, &valid), track(&pred_r, &gt_r, &valid));
        assert!((mrrpe(Protocol::Paper, &l, &r).mean().unwrap() - 4.0).abs() < 1e-9);
        let mut one = vec![false; 10];
        one[2] = true;
        let r1 = track(&pred_r, &gt_r, &one);
        assert_eq!(mrrpe(Protocol::Paper, &l, &r1).count, 1);
        assert_eq!(mrrpe(Protocol::Release, &l, &r1).mean(), None);
    }

    #[test]
    fn aggregation_rules_differ_with_unequal_counts() {
        // Clip A: 150 valid frames with a 10 mm offset; clip B: 20 frames with 40 mm offset.
        let mk = |t: usize, off: f64| {
            let gt = gt_track(t);
            let pred: Vec<Vec3> = gt.iter().map(|g| g + Vec3::new(off, 0.0, 0.0)).collect();
            (pred, gt, vec![true; t])
        };
        let (pa, ga, va) = mk(150, 0.010);
        let (pb, gb, vb) = mk(20, 0.040);
        let clips = |p: Protocol| {
            vec![
                evaluate_clip(p, "a", None, Some(&track(&pa, &ga, &va)), 30.0),
                evaluate_clip(p, "b", None, Some(&track(&pb, &gb, &vb)), 30.0),
            ]
        };
        let rel = aggregate(Protocol::Release, &clips(Protocol::Release), &[0, 1]);
        assert!((rel.w_mpjpe_mm.unwrap() - 25.0).abs() < 1e-9);
        assert_eq!(rel.n, 2);
        // HaWoR-style pooling of the same per-frame values weights by frame count.
        let hw = aggregate(Protocol::Hawor, &clips(Protocol::Release), &[1]);
        let expect = (150.0 * 10.0 + 20.0 * 40.0) / 170.0;
        assert!((hw.w_mpjpe_mm.unwrap() - expect).abs() < 1e-9);
    }

    #[test]
    fn rte_of_a_rigidly_moved_trajectory_is_zero() {
        let gt: Vec<Vec3> = (0..50)
            .map(|t| Vec3::new(0.01 * t as f64, (0.1 * t as f64).sin() * 0.05, 0.0))
            .collect();
        let s = Sim3 {
            scale: 1.0,
            ..sim(1.0)
        };
        let pred: Vec<Vec3> = gt.iter().map(|g| s.apply(g)).collect();
        let mut st = Stat::default();
        assert!(rte_run(&pred, &gt, &mut st));
        assert!(st.mean().unwrap() < 1e-6);
        let still = vec![Vec3::zeros(); 20];
        assert!(!rte_run(&still, &still, &mut Stat::default()));
    }
}
