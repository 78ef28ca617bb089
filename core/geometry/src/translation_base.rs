//! The residual translation base (official-release.md §7): a per-hand wrist track built from the
//! observations alone — accepted detections linearly interpolated over the frame index, constant
//! beyond the first and last, then median- and Savitzky–Golay-smoothed. The denoiser sees wrist
//! positions minus this base, so it learns corrections to the estimator's own track instead of
//! absolute positions in a room-sized world frame; the base is added back after sampling.

use crate::Vec3;
use nalgebra::{Matrix3, Vector3};

/// How the base is built.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseConfig {
    /// Savitzky–Golay window in frames (`trans_base_smooth_win`); ≤ 2 disables smoothing.
    pub smooth_win: usize,
    /// Reject likely handedness flips before interpolating (`anchor_flip_guard`).
    pub flip_guard: bool,
    /// Pad the median filter with zeros as the release does (scipy `medfilt`) instead of with
    /// the end values ([`median_filter`]); only to reproduce released checkpoints.
    #[serde(default)]
    pub zero_pad: bool,
}

impl Default for BaseConfig {
    /// Half a second at 30 fps, with the flip guard on.
    fn default() -> Self {
        Self {
            smooth_win: 15,
            flip_guard: true,
            zero_pad: false,
        }
    }
}

/// Closer than this, two detected wrists are one hand reported twice (m).
const SAME_HAND_M: f64 = 0.06;
/// A jump longer than this with the other hand unseen may be that hand (m).
const FLIP_JUMP_M: f64 = 0.10;
/// ... when it lands nearer the other hand's last position than this fraction of the jump.
const FLIP_RATIO: f64 = 0.5;
/// A hand rejected this many frames ago stays rejected while it sits nearer the rejected spot.
const REJECT_MEMORY: usize = 5;
/// A guard that rejects more than this fraction of a hand's detections is undone for that hand.
const UNDO_FRACTION: f64 = 0.5;

/// Per-hand wrist bases for a clip: `wrists[t][h]` is the observed wrist where hand `h` is
/// detected at frame `t`. A hand never detected gets a zero base.
pub fn translation_base(wrists: &[[Option<Vec3>; 2]], cfg: &BaseConfig) -> Vec<[Vec3; 2]> {
    base_of_accepted(&accepted(wrists, cfg), cfg)
}

/// The detections the base is built from: all of them, less those the flip guard rejects when
/// it leaves a hand at least one.
pub fn accepted(wrists: &[[Option<Vec3>; 2]], cfg: &BaseConfig) -> Vec<[Option<Vec3>; 2]> {
    let Some(guard) = cfg.flip_guard.then(|| flip_guard(wrists)) else {
        return wrists.to_vec();
    };
    let mut out = wrists.to_vec();
    for h in 0..2 {
        if guard
            .iter()
            .zip(wrists)
            .any(|(a, w)| a[h] && w[h].is_some())
        {
            for (o, a) in out.iter_mut().zip(&guard) {
                o[h] = o[h].filter(|_| a[h]);
            }
        }
    }
    out
}

/// Interpolate and smooth each hand's accepted wrists into its base.
pub fn base_of_accepted(accepted: &[[Option<Vec3>; 2]], cfg: &BaseConfig) -> Vec<[Vec3; 2]> {
    let per_hand = |h: usize| -> Vec<Vec3> {
        let known: Vec<Option<Vec3>> = accepted.iter().map(|w| w[h]).collect();
        smooth(&interpolate(&known), cfg.smooth_win, cfg.zero_pad)
    };
    let (l, r) = (per_hand(0), per_hand(1));
    l.into_iter().zip(r).map(|(a, b)| [a, b]).collect()
}

/// The flip guard of official-release.md §7: `true` where a detection is accepted. Frames are
/// scanned in order keeping each hand's last accepted wrist; a detection is rejected when both
/// hands collapse onto one spot (the one that jumped further goes), when it stays near a spot
/// rejected in the last few frames, or when it jumps far while the other hand is unseen and lands
/// near that hand's last position. A hand that loses more than half its detections keeps them all.
pub fn flip_guard(wrists: &[[Option<Vec3>; 2]]) -> Vec<[bool; 2]> {
    let mut accepted: Vec<[bool; 2]> = wrists.iter().map(|w| w.map(|p| p.is_some())).collect();
    let mut last: [Option<Vec3>; 2] = [None, None];
    let mut rejected: [Option<(usize, Vec3)>; 2] = [None, None];
    let jump = |p: &Vec3, last: &Option<Vec3>| last.map(|l| (p - l).norm());
    for (t, w) in wrists.iter().enumerate() {
        if let ([Some(a), Some(b)], [Some(la), Some(lb)]) = (w, last)
            && (a - b).norm() < SAME_HAND_M
        {
            let h = usize::from((b - lb).norm() > (a - la).norm());
            accepted[t][h] = false;
            rejected[h] = Some((t, w[h].unwrap_or_default()));
        }
        for h in 0..2 {
            let Some(p) = w[h].filter(|_| accepted[t][h]) else {
                continue;
            };
            let recently_rejected = rejected[h].is_some_and(|(rt, rp)| {
                t - rt <= REJECT_MEMORY && jump(&p, &last[h]).is_none_or(|j| (p - rp).norm() < j)
            });
            let crossed = w[1 - h].is_none()
                && last[1 - h].is_some()
                && jump(&p, &last[h]).is_some_and(|j| {
                    j > FLIP_JUMP_M && jump(&p, &last[1 - h]).is_some_and(|o| o < FLIP_RATIO * j)
                });
            if recently_rejected || crossed {
                accepted[t][h] = false;
                rejected[h] = Some((t, p));
            } else {
                last[h] = Some(p);
            }
        }
    }
    for h in 0..2 {
        let detected = wrists.iter().filter(|w| w[h].is_some()).count();
        let lost = wrists
            .iter()
            .zip(&accepted)
            .filter(|(w, a)| w[h].is_some() && !a[h])
            .count();
        if lost as f64 > UNDO_FRACTION * detected as f64 {
            for (w, a) in wrists.iter().zip(accepted.iter_mut()) {
                a[h] = w[h].is_some();
            }
        }
    }
    accepted
}

/// Linear interpolation of the known positions over the frame index, constant beyond the first
/// and last known frame (numpy `interp`); all zero when nothing is known.
pub fn interpolate(p: &[Option<Vec3>]) -> Vec<Vec3> {
    let known: Vec<(usize, Vec3)> = p
        .iter()
        .enumerate()
        .filter_map(|(t, v)| v.map(|v| (t, v)))
        .collect();
    let (Some(&first), Some(&last)) = (known.first(), known.last()) else {
        return vec![Vec3::zeros(); p.len()];
    };
    let mut out = vec![first.1; p.len()];
    for pair in known.windows(2) {
        let ((t0, a), (t1, b)) = (pair[0], pair[1]);
        for (t, o) in out.iter_mut().enumerate().take(t1).skip(t0) {
            *o = a + (b - a) * ((t - t0) as f64 / (t1 - t0) as f64);
        }
    }
    out[last.0..].fill(last.1);
    out
}

/// Median filter (kernel ≤ 5) then Savitzky–Golay of order 2, per axis; the window is made odd and
/// at most the clip length, and ≤ 2 means no smoothing.
pub fn smooth(track: &[Vec3], win: usize, zero_pad: bool) -> Vec<Vec3> {
    let n = track.len();
    let win = (win | 1).min(if n % 2 == 1 { n } else { n.saturating_sub(1) });
    if win <= 2 {
        return track.to_vec();
    }
    let mut out = vec![Vec3::zeros(); n];
    for axis in 0..3 {
        let x: Vec<f64> = track.iter().map(|p| p[axis]).collect();
        let y = savitzky_golay2(&median_filter(&x, win.min(5), zero_pad), win);
        for (o, v) in out.iter_mut().zip(y) {
            o[axis] = v;
        }
    }
    out
}

/// Median of each odd `k`-window, the signal extended by its end values — or by zeros with
/// `zero_pad`, as the release does (scipy `medfilt`), which pulls the last two frames of any
/// track moving away from the origin back by up to two frames of motion.
fn median_filter(x: &[f64], k: usize, zero_pad: bool) -> Vec<f64> {
    let (half, n) = (k / 2, x.len() as isize);
    (0..x.len())
        .map(|t| {
            let mut w: Vec<f64> = (0..k)
                .map(|i| {
                    let j = t as isize + i as isize - half as isize;
                    match (j < 0 || j >= n, zero_pad) {
                        (true, true) => 0.0,
                        _ => x[j.clamp(0, n - 1) as usize],
                    }
                })
                .collect();
            w.sort_by(f64::total_cmp);
            w[half]
        })
        .collect()
}

/// Savitzky–Golay smoothing with a quadratic over odd windows of `win` samples (`win` ≤ len):
/// interior points take the local fit at the window centre; the first and last (win − 1)/2 take
/// the quadratic fitted to the first / last `win` samples (scipy `mode="interp"`).
fn savitzky_golay2(x: &[f64], win: usize) -> Vec<f64> {
    let (n, half) = (x.len(), win / 2);
    let mut out = vec![0.0; n];
    for t in half..n - half {
        out[t] = quadratic_fit(&x[t - half..=t + half]).eval(half as f64);
    }
    let head = quadratic_fit(&x[..win]);
    let tail = quadratic_fit(&x[n - win..]);
    for i in 0..half {
        out[i] = head.eval(i as f64);
        out[n - half + i] = tail.eval((win - half + i) as f64);
    }
    out
}

/// y ≈ c₀ + c₁·s + c₂·s² over s = 0, 1, …
struct Quadratic(Vector3<f64>);

impl Quadratic {
    fn eval(&self, s: f64) -> f64 {
        self.0[0] + self.0[1] * s + self.0[2] * s * s
    }
}

/// Least-squares quadratic through (s, y_s), s = 0..len, by the normal equations; the sample
/// positions are centred first so they stay well conditioned for any window length.
fn quadratic_fit(y: &[f64]) -> Quadratic {
    let c = (y.len() as f64 - 1.0) / 2.0;
    let (mut ata, mut aty) = (Matrix3::zeros(), Vector3::zeros());
    for (s, &v) in y.iter().enumerate() {
        let u = s as f64 - c;
        let row = Vector3::new(1.0, u, u * u);
        ata += row * row.transpose();
        aty += row * v;
    }
    let k = ata.lu().solve(&aty).unwrap_or_default();
    // Back from u = s − c to s: a + b(s − c) + d(s − c)².
    Quadratic(Vector3::new(
        k[0] - k[1] * c + k[2] * c * c,
        k[1] - 2.0 * k[2] * c,
        k[2],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64) -> Vec3 {
        Vec3::new(x, -2.0 * x, 0.5)
    }

    #[test]
    fn interpolation_is_linear_between_and_constant_outside() {
        let p = [None, Some(v(1.0)), None, None, Some(v(4.0)), None];
        let out = interpolate(&p);
        let want = [1.0, 1.0, 2.0, 3.0, 4.0, 4.0].map(v);
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).norm() < 1e-12, "{o} vs {w}");
        }
        assert!(interpolate(&[None, None]).iter().all(|p| p.norm() == 0.0));
    }

    #[test]
    fn smoothing_reproduces_a_quadratic_track_exactly() {
        // Monotone on every axis, so the median leaves it as it is; a quadratic is then the
        // Savitzky–Golay fit itself, in the interior and at both ends.
        let track: Vec<Vec3> = (0..40)
            .map(|t| {
                let s = t as f64 / 10.0;
                Vec3::new(1.0 + s * s, 2.0 + 0.3 * s, 5.0 + s + 0.1 * s * s)
            })
            .collect();
        let out = smooth(&track, 15, false);
        for (o, w) in out.iter().zip(&track) {
            assert!((o - w).norm() < 1e-9, "{o} vs {w}");
        }
    }

    #[test]
    fn smoothing_removes_a_single_frame_spike() {
        let mut track = vec![Vec3::new(1.0, 1.0, 1.0); 30];
        track[12] = Vec3::new(1.5, 1.0, 1.0);
        let out = smooth(&track, 9, false);
        assert!(
            out.iter()
                .all(|p| (p - Vec3::new(1.0, 1.0, 1.0)).norm() < 1e-12)
        );
    }

    #[test]
    fn windows_longer_than_the_clip_are_clamped_to_an_odd_length() {
        let track: Vec<Vec3> = (0..6).map(|t| v(t as f64)).collect();
        // 5 frames → window 5: a linear track survives both filters unchanged.
        let out = smooth(&track[1..], 99, false);
        for (o, w) in out.iter().zip(&track[1..]) {
            assert!((o - w).norm() < 1e-9);
        }
        assert_eq!(
            smooth(&track[..2], 15, false),
            track[..2].to_vec(),
            "too short to smooth"
        );
    }

    #[test]
    fn a_swapped_frame_is_rejected_and_bridged() {
        // Left near x = 0, right near x = 0.4; at frame 5 the right hand is missing and the left
        // observation lands on the right hand's spot (a handedness flip).
        let mut w: Vec<[Option<Vec3>; 2]> = (0..10)
            .map(|t| {
                let dx = 0.001 * t as f64;
                [
                    Some(Vec3::new(dx, 0.0, 0.5)),
                    Some(Vec3::new(0.4 + dx, 0.0, 0.5)),
                ]
            })
            .collect();
        w[5] = [Some(Vec3::new(0.404, 0.0, 0.5)), None];
        let g = flip_guard(&w);
        assert!(!g[5][0], "the flipped left detection is rejected");
        assert!(g.iter().enumerate().all(|(t, a)| t == 5 || a[0]));
        let base = translation_base(
            &w,
            &BaseConfig {
                smooth_win: 0,
                flip_guard: true,
                zero_pad: false,
            },
        );
        assert!((base[5][0] - Vec3::new(0.005, 0.0, 0.5)).norm() < 1e-12);
        // Without the guard the base follows the flip.
        let naive = translation_base(&w, &BaseConfig::default_unguarded());
        assert!((naive[5][0].x - 0.404).abs() < 1e-12);
    }

    #[test]
    fn two_detections_on_one_spot_keep_the_hand_that_moved_less() {
        let mut w: Vec<[Option<Vec3>; 2]> = (0..4)
            .map(|_| {
                [
                    Some(Vec3::new(0.0, 0.0, 0.5)),
                    Some(Vec3::new(0.3, 0.0, 0.5)),
                ]
            })
            .collect();
        w[2][1] = Some(Vec3::new(0.01, 0.0, 0.5));
        let g = flip_guard(&w);
        assert_eq!(g[2], [true, false]);
    }

    #[test]
    fn a_guard_that_would_reject_most_of_a_hand_is_undone() {
        // The right hand sits on the left one in every frame after the first.
        let w: Vec<[Option<Vec3>; 2]> = (0..6)
            .map(|t| {
                let r = if t == 0 { 0.3 } else { 0.02 };
                [Some(Vec3::new(0.0, 0.0, 0.5)), Some(Vec3::new(r, 0.0, 0.5))]
            })
            .collect();
        assert!(flip_guard(&w).iter().all(|a| a[1]));
    }

    #[test]
    fn the_median_pads_with_end_values_or_with_zeros_as_scipy_medfilt() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        // Edge padding: [1,1,1,2,3] → 1, …, [5,6,7,7,7] → 7.
        assert_eq!(
            median_filter(&x, 5, false),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
        );
        // Zero padding: [0,0,1,2,3] → 1, [0,1,2,3,4] → 2, [4,5,6,7,0] → 5, [5,6,7,0,0] → 5.
        assert_eq!(
            median_filter(&x, 5, true),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 5.0, 5.0]
        );
    }

    impl BaseConfig {
        fn default_unguarded() -> Self {
            Self {
                smooth_win: 0,
                flip_guard: false,
                zero_pad: false,
            }
        }
    }
}
