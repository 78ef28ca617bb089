//! Inference over whole clips: overlapping windows of the training length, batched through the
//! quality network and the quality-aware sampler, blended back into one trajectory per clip.

use crate::batch::{
    broadcast_detected, feature_inputs, predicted_errors, quality_inputs, quality_tensor,
};
use crate::clip::{WorldClip, add_base};
use crate::normalization::Normalization;
use crate::seeded::randn;
use crate::trust::trust_region;
use crate::{Conditioning, Denoiser, QualityNet};
use candle_core::{Device, Result, Tensor};
use stablehand_geometry::camera::CameraPose;
use stablehand_geometry::depth_prior::DepthPrior;
use stablehand_geometry::handedness::swapped;
use stablehand_geometry::smooth::smooth_hands;
use stablehand_geometry::state::{STATE_DIM, join_hands, split_hands};
use stablehand_geometry::translation_base::BaseConfig;
use stablehand_geometry::world::{Carry, GapFill, fill_gaps, fill_gaps_carried};
use stablehand_geometry::{HandState, Vec3};
use stablehand_quality::{Sigma, predicted_quality};
use stablehand_rng::Rng;

/// Windows of `len` frames covering [0, frames) with at most `len − stride` overlap; the last
/// window is aligned to the end. One window when the clip is no longer than `len`.
pub fn windows(frames: usize, len: usize, stride: usize) -> Vec<std::ops::Range<usize>> {
    if len == 0 || frames <= len {
        return std::iter::once(0..frames).collect();
    }
    let mut out: Vec<_> = (0..)
        .map(|k| k * stride.max(1))
        .take_while(|&s| s + len < frames)
        .map(|s| s..s + len)
        .collect();
    out.push(frames - len..frames);
    out
}

/// Blend per-window rows back onto the clip axis with triangular weights (highest mid-window),
/// so frames near a window's edge defer to the neighbouring window.
pub fn blend<const N: usize>(
    frames: usize,
    parts: &[(std::ops::Range<usize>, Vec<[f64; N]>)],
) -> Vec<[f64; N]> {
    let mut acc = vec![[0.0; N]; frames];
    let mut wsum = vec![0.0; frames];
    for (r, rows) in parts {
        let len = r.len();
        // Rows past the range are a padded window's padding.
        for (i, row) in rows.iter().take(len).enumerate() {
            let w = (i + 1).min(len - i) as f64;
            let t = r.start + i;
            for (a, v) in acc[t].iter_mut().zip(row) {
                *a += w * v;
            }
            wsum[t] += w;
        }
    }
    for (a, w) in acc.iter_mut().zip(&wsum) {
        a.iter_mut().for_each(|v| *v /= w.max(1e-12));
    }
    acc
}

/// The trained pair and how to run it.
pub struct Pipeline<'a> {
    pub qn: &'a QualityNet,
    pub dit: &'a Denoiser,
    pub sigma: Sigma,
    pub norm: &'a Normalization,
    /// Window length (the training window); 0 = whole clip.
    pub window: usize,
    /// The residual translation base the denoiser was trained with, if any (per clip).
    pub base: Option<BaseConfig>,
    pub steps: usize,
    /// Scale of the noise ε at the ODE start: 1 is the paper's ε ~ N(0, I); below 1 the solve
    /// leans from a sample of the motion prior toward its most likely trajectory.
    pub temperature: f64,
    /// Bridge detection gaps ([`bridge_gaps`]) with this decay length in frames; `None` starts
    /// every missing channel from the prior (the paper's sampler).
    pub gap_tau: Option<f64>,
    /// Keep the output within the error radius r = −σ ln q that each observation's quality
    /// states ([`trust::trust_region`]); with `gap_tau`, a gap's bridged interpolation counts as
    /// an observation of its decayed quality.
    pub trust: bool,
    /// The frame in which `gap_tau` bridges a gap (`world::Carry`).
    pub carry: Carry,
    /// The temporal smoother's λ (`smooth::whittaker`, `smooth::lambda_for_cutoff`) applied to
    /// each hand's output last; 0 leaves it as solved.
    pub smooth: f64,
    /// The depth prior (`DepthPrior::apply`: the runs' offsets, then the running mean's
    /// shrinkage) applied to each hand before the smoother;
    /// `None` leaves the distances to the camera as they are.
    pub depth_prior: Option<DepthPrior>,
    /// Undo the estimator's left/right swaps (`handedness::swapped`) before the solve.
    pub unswap: bool,
    pub device: Device,
}

/// Start the solve from linear interpolation across each detection gap instead of from the
/// prior alone: inside a gap of hand h, ȳ is interpolated between the detections on either side
/// (held beyond the first and last) in the frame `carry` names (`world::fill_gaps_carried`, the
/// camera track `cams`), and its quality decays with the distance d (frames) to the nearer
/// detection, q = q_edge · exp(−d/τ), q_edge the smaller of the two edges' q. Near a detection
/// the interpolation is nearly kept (the velocity is gated by 1 − q̃); deep inside a long gap the
/// prior regenerates the motion. An inference-time use of the quality-aware start (not a paper
/// equation): a short gap's interpolation is itself an observation of known quality. The bridged
/// q drives the start, the velocity gate and the denoiser's quality embedding; its observation
/// tokens still see the gap as missing (zero). A hand never detected is left as it is.
pub fn bridge_gaps(
    obs: &[[HandState; 2]],
    detected: &[[bool; 2]],
    quality: &[[f64; 4]],
    cams: &[CameraPose],
    carry: Carry,
    tau: f64,
) -> (Vec<[HandState; 2]>, Vec<[f64; 4]>) {
    let t = obs.len();
    let (mut out, mut q) = (obs.to_vec(), quality.to_vec());
    for h in 0..2 {
        let track: Vec<Option<HandState>> = (0..t)
            .map(|f| detected[f][h].then_some(obs[f][h]))
            .collect();
        let Some(filled) = fill_gaps_carried(&track, cams, GapFill::Interpolate, carry)
            .or_else(|| fill_gaps(&track, GapFill::Interpolate))
        else {
            continue;
        };
        // The nearest detection at or before, and at or after, each frame (one pass each way).
        let nearest = |frames: &mut dyn Iterator<Item = usize>| -> Vec<Option<usize>> {
            frames
                .scan(None, |last, f| {
                    *last = if detected[f][h] { Some(f) } else { *last };
                    Some(*last)
                })
                .collect()
        };
        let prev = nearest(&mut (0..t));
        let mut next = nearest(&mut (0..t).rev());
        next.reverse();
        for f in (0..t).filter(|&f| !detected[f][h]) {
            let (a, b) = match (prev[f], next[f]) {
                (Some(a), Some(b)) => (a, b),
                (Some(a), None) => (a, a),
                (None, Some(b)) => (b, b),
                (None, None) => continue,
            };
            let d = (f.abs_diff(a)).min(f.abs_diff(b)) as f64;
            let decay = (-d / tau).exp();
            out[f][h] = filled[f];
            for c in 0..2 {
                let i = 2 * h + c;
                q[f][i] = quality[a][i].min(quality[b][i]) * decay;
            }
        }
    }
    (out, q)
}

/// `bridged` less the translation base (the start of a residual solve), on every frame of each
/// hand detected anywhere in the clip; a hand never detected stays zero, as the residual clip has
/// it.
fn minus_base(
    bridged: &[[HandState; 2]],
    detected: &[[bool; 2]],
    base: &[[Vec3; 2]],
) -> Vec<[HandState; 2]> {
    let seen = [0, 1].map(|h| detected.iter().any(|d| d[h]));
    bridged
        .iter()
        .zip(base)
        .map(|(f, b)| {
            std::array::from_fn(|h| {
                let mut s = f[h];
                if seen[h] {
                    s.shift_wrist(&-b[h]);
                }
                s
            })
        })
        .collect()
}

/// ê (mm) and q̂ per frame, [L_W, L_F, R_W, R_F].
pub type ClipQuality = (Vec<[f64; 4]>, Vec<[f64; 4]>);

/// What the pipeline produces for one clip, per frame.
pub struct ClipOutput {
    /// World-space state x (108), metres / 6D / axis-angle.
    pub states: Vec<[f64; STATE_DIM]>,
    /// ê (mm) and q̂ = [L_W, L_F, R_W, R_F].
    pub errors: Vec<[f64; 4]>,
    pub quality: Vec<[f64; 4]>,
}

fn rows<const N: usize>(t: &Tensor) -> Result<Vec<Vec<[f64; N]>>> {
    Ok(t.to_vec3::<f32>()?
        .into_iter()
        .map(|b| {
            b.into_iter()
                .map(|r| std::array::from_fn(|i| r[i] as f64))
                .collect()
        })
        .collect())
}

impl Pipeline<'_> {
    /// Half-overlapping windows of the training length, all equal in length so they batch
    /// together: a clip shorter than one window is padded and masked.
    fn split(&self, clip: &WorldClip) -> (Vec<std::ops::Range<usize>>, Vec<WorldClip>) {
        let ranges = windows(clip.frames(), self.window, (self.window / 2).max(1));
        let parts = ranges
            .iter()
            .map(|r| clip.window(r.start, r.len()).padded(self.window))
            .collect();
        (ranges, parts)
    }

    /// Quality network → ê (windows blended) → q̂ (with σ̂ and the δ override), per frame.
    pub fn quality(&self, clip: &WorldClip) -> Result<ClipQuality> {
        let (ranges, parts) = self.split(clip);
        let e = predicted_errors(self.qn, &parts.iter().collect::<Vec<_>>(), &self.device)?;
        let errors = blend(
            clip.frames(),
            &ranges.iter().cloned().zip(e).collect::<Vec<_>>(),
        );
        let quality = errors
            .iter()
            .zip(&clip.detected)
            .map(|(e, d)| predicted_quality(e, d, &self.sigma))
            .collect();
        Ok((errors, quality))
    }

    /// Quality network → q̂ → quality-aware solve, seeded per clip.
    pub fn run(&self, clip: &WorldClip, seed: u64) -> Result<ClipOutput> {
        let (errors, quality) = self.quality(clip)?;
        let states = self.solve(clip, &quality, seed)?;
        Ok(ClipOutput {
            states,
            errors,
            quality,
        })
    }

    /// The quality-aware solve alone, with a given per-frame q (ablations: binary detection
    /// mask, constant, oracle).
    pub fn solve(
        &self,
        clip: &WorldClip,
        quality: &[[f64; 4]],
        seed: u64,
    ) -> Result<Vec<[f64; STATE_DIM]>> {
        let t = clip.frames();
        let relabelled = self.unswap.then(|| {
            let wrists: Vec<[Option<Vec3>; 2]> = (0..t)
                .map(|f| [0, 1].map(|h| clip.detected[f][h].then(|| clip.obs[f][h].wrist())))
                .collect();
            clip.relabelled(&swapped(&wrists), quality)
        });
        let (clip, quality) = match &relabelled {
            Some((clip, quality)) => (clip, quality.as_slice()),
            None => (clip, quality),
        };
        // Observations and q bridged across gaps (in the world), or as observed: the trust
        // region's anchor, and (less the translation base) the start.
        let bridged = self.gap_tau.map(|tau| {
            bridge_gaps(
                &clip.obs,
                &clip.detected,
                quality,
                &clip.camera,
                self.carry,
                tau,
            )
        });
        let anchor = self.trust.then(|| {
            bridged
                .clone()
                .unwrap_or_else(|| (clip.obs.clone(), quality.to_vec()))
        });
        let (clip, base) = match &self.base {
            Some(cfg) => clip.residual(cfg),
            None => (clip.clone(), vec![[Vec3::zeros(); 2]; t]),
        };
        let (start_obs, quality) = match bridged {
            Some((obs, q)) => (minus_base(&obs, &clip.detected, &base), q),
            None => (clip.obs.clone(), quality.to_vec()),
        };
        let quality = quality.as_slice();
        let start_clip = WorldClip {
            obs: start_obs,
            ..clip.clone()
        };
        let (ranges, parts) = self.split(&clip);
        let refs: Vec<&WorldClip> = parts.iter().collect();

        // q = 0 on padding: those frames are generated, and then dropped by the blend.
        let q_windows: Vec<Vec<[f64; 4]>> = ranges
            .iter()
            .zip(&parts)
            .map(|(r, p)| {
                let mut q = quality[r.clone()].to_vec();
                q.resize(p.frames(), [0.0; 4]);
                q
            })
            .collect();
        let q = quality_tensor(&q_windows, &self.device)?;
        let (obs, det, camera) = quality_inputs(&refs, &self.device)?;
        let y_bar = (self.norm.normalize(&obs)? * broadcast_detected(&det)?)?;
        let (scene, visual) = feature_inputs(&refs, self.dit.config(), &self.device)?;
        let cond = Conditioning {
            camera,
            obs: y_bar.clone(),
            scene,
            visual,
        };
        let start = match self.gap_tau {
            Some(_) => {
                let (_, start_parts) = self.split(&start_clip);
                let refs: Vec<&WorldClip> = start_parts.iter().collect();
                let (obs, _, _) = quality_inputs(&refs, &self.device)?;
                self.norm.normalize(&obs)?
            }
            None => y_bar.clone(),
        };
        let mut rng = Rng::new(seed);
        let eps = (randn(&mut rng, y_bar.dims(), &self.device)? * self.temperature)?;
        let x = self.dit.sample(&start, &q, &cond, &eps, self.steps)?;
        let mut states = blend(
            t,
            &ranges
                .into_iter()
                .zip(rows::<108>(&self.norm.denormalize(&x)?)?)
                .collect::<Vec<_>>(),
        );
        add_base(&mut states, &base);
        if anchor.is_some() || self.smooth > 0.0 || self.depth_prior.is_some() {
            let mut hands: Vec<[HandState; 2]> = states
                .iter()
                .map(|x| {
                    let (l, r) = split_hands(x);
                    [l, r]
                })
                .collect();
            if let Some((anchor, q)) = anchor {
                trust_region(&mut hands, &anchor, &q, &self.sigma);
            }
            // Before the smoother, which then also smooths the camera's jitter that the
            // shift along each ray carries.
            if let Some(prior) = &self.depth_prior {
                for h in 0..2 {
                    let mut track: Vec<HandState> = hands.iter().map(|f| f[h]).collect();
                    let seen: Vec<bool> = clip.detected.iter().map(|d| d[h]).collect();
                    prior.apply(&mut track, &clip.camera, &seen);
                    hands.iter_mut().zip(track).for_each(|(f, s)| f[h] = s);
                }
            }
            if self.smooth > 0.0 {
                let track: Vec<[Option<HandState>; 2]> =
                    hands.iter().map(|f| f.map(Some)).collect();
                for (f, s) in hands.iter_mut().zip(smooth_hands(&track, self.smooth)) {
                    for h in 0..2 {
                        f[h] = s[h].unwrap_or(f[h]);
                    }
                }
            }
            states = hands.iter().map(|[l, r]| join_hands(l, r)).collect();
        }
        Ok(states)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::state::HAND_DIM;

    #[test]
    fn gaps_are_bridged_linearly_with_a_quality_that_decays_from_the_nearer_detection() {
        let tau = 2.0;
        let state = |v: f64| HandState([v; HAND_DIM]);
        // Left hand seen at frames 0 and 4 (values 0 and 4), and at 4 only through frame 5;
        // the right hand never.
        let obs: Vec<[HandState; 2]> = (0..6)
            .map(|f| {
                [
                    state(if f == 0 || f == 4 { f as f64 } else { 0.0 }),
                    state(0.0),
                ]
            })
            .collect();
        let detected: Vec<[bool; 2]> = (0..6).map(|f| [f == 0 || f == 4, false]).collect();
        let mut q = vec![[0.0; 4]; 6];
        q[0] = [0.8, 0.5, 0.0, 0.0];
        q[4] = [0.6, 0.9, 0.0, 0.0];
        let still = vec![CameraPose::IDENTITY; 6];
        let (b, bq) = bridge_gaps(&obs, &detected, &q, &still, Carry::World, tau);
        for f in 1..4 {
            assert!(
                (b[f][0].0[7] - f as f64).abs() < 1e-12,
                "frame {f} interpolates"
            );
            let d = f.min(4 - f) as f64;
            assert!(
                (bq[f][0] - 0.6 * (-d / tau).exp()).abs() < 1e-12,
                "wrist q at {f}"
            );
            assert!(
                (bq[f][1] - 0.5 * (-d / tau).exp()).abs() < 1e-12,
                "finger q at {f}"
            );
        }
        // Beyond the last detection: held, decaying from it.
        assert_eq!(b[5][0].0[0], 4.0);
        assert!((bq[5][0] - 0.6 * (-0.5f64).exp()).abs() < 1e-12);
        // Detected frames and the never-seen hand are untouched.
        assert_eq!((bq[0], bq[4]), (q[0], q[4]));
        assert!(b.iter().all(|f| f[1].0 == [0.0; HAND_DIM]) && bq.iter().all(|f| f[2] == 0.0));
        // Carried by the head's translation (centre x = 0.1 f²): the wrist keeps its offset
        // from the head, interpolated between the edges and held beyond them; the rest as before.
        let moving: Vec<CameraPose> = (0..6)
            .map(|f| CameraPose {
                centre: Vec3::new(0.1 * (f * f) as f64, 0.0, 0.0),
                ..CameraPose::IDENTITY
            })
            .collect();
        let (c, cq) = bridge_gaps(&obs, &detected, &q, &moving, Carry::Translation, tau);
        for (f, c) in c.iter().enumerate().take(4).skip(1) {
            let x = f as f64;
            assert!(
                (c[0].0[0] - (0.6 * x + 0.1 * x * x)).abs() < 1e-12,
                "frame {f}"
            );
            assert!((c[0].0[7] - x).abs() < 1e-12);
        }
        assert!((c[5][0].0[0] - 4.9).abs() < 1e-12);
        assert_eq!(cq, bq);
    }

    #[test]
    fn windows_cover_the_clip() {
        assert_eq!(windows(150, 64, 32), vec![0..64, 32..96, 64..128, 86..150]);
        assert_eq!(windows(50, 64, 32), vec![0..50]);
        assert_eq!(windows(64, 64, 32), vec![0..64]);
    }

    #[test]
    fn blending_constant_windows_is_exact_and_weights_the_middle() {
        let r = windows(10, 6, 3);
        let parts: Vec<_> = r
            .iter()
            .map(|w| (w.clone(), vec![[2.0]; w.len()]))
            .collect();
        assert!(blend(10, &parts).iter().all(|v| (v[0] - 2.0).abs() < 1e-12));
        // Two windows disagreeing: a frame in the middle of window A leans to A.
        let parts = vec![(0..6, vec![[0.0]; 6]), (4..10, vec![[1.0]; 6])];
        let b = blend(10, &parts);
        assert_eq!(b[0][0], 0.0);
        assert!(b[4][0] < 0.5 && b[5][0] > 0.0);
        assert_eq!(b[9][0], 1.0);
    }
}
