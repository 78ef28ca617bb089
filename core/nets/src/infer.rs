//! Inference over whole clips: overlapping windows of the training length, batched through the
//! quality network and the quality-aware sampler, blended back into one trajectory per clip.

use crate::batch::{
    broadcast_detected, feature_inputs, predicted_errors, quality_inputs, quality_tensor,
};
use crate::clip::{WorldClip, add_base};
use crate::normalization::Normalization;
use crate::output_stage::OutputStage;
use crate::seeded::randn;
use crate::{Conditioning, Denoiser, QualityNet};
use candle_core::{Device, Result, Tensor};
use stablehand_geometry::state::{STATE_DIM, join_hands, split_hands};
use stablehand_geometry::translation_base::BaseConfig;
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
    /// The steps around the solve (`output_stage`); [`OutputStage::OFF`] is the paper's
    /// sampler.
    pub stage: OutputStage,
    pub device: Device,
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
        let stage = &self.stage;
        let relabelled = stage.relabel(clip, quality);
        let (clip, quality) = match &relabelled {
            Some((clip, quality)) => (clip, quality.as_slice()),
            None => (clip, quality),
        };
        // Observations and q bridged across gaps (in the world), or as observed: the trust
        // region's anchor, and (less the translation base) the start.
        let bridged = stage.bridge(clip, quality);
        let anchor = stage.trust.then(|| {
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
        let start = match stage.gap_tau {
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
        if *stage != OutputStage::OFF {
            let mut hands: Vec<[Option<HandState>; 2]> = states
                .iter()
                .map(|x| {
                    let (l, r) = split_hands(x);
                    [Some(l), Some(r)]
                })
                .collect();
            stage.finish(&mut hands, anchor.as_ref(), &clip, &self.sigma);
            // Every hand is solved, so every hand comes back.
            for (x, h) in states.iter_mut().zip(hands) {
                if let [Some(l), Some(r)] = h {
                    *x = join_hands(&l, &r);
                }
            }
        }
        Ok(states)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
