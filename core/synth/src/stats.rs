//! Corpus statistics: how much is missing and how wrong the observations are, per component.

use crate::Clip;
use stablehand_geometry::skeleton::{OpenSkeleton, Side};
use stablehand_quality::{Sigma, hand_errors, percentile};

/// Summary of a corpus, printed by `stablehand synth`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CorpusStats {
    pub clips: usize,
    pub frames: usize,
    /// Fraction of frames without a detection, per hand (left, right).
    pub missing_fraction: [f64; 2],
    /// Fraction of frames in view, per hand.
    pub in_view_fraction: [f64; 2],
    /// Fraction of frames with a degraded (occluded) or locked observation, per hand.
    pub occluded_fraction: [f64; 2],
    pub locked_fraction: [f64; 2],
    /// Fraction of frames with swapped handedness.
    pub flipped_fraction: f64,
    /// p50, p80, p95 of e_W and e_F (mm) over detected frames, observations lifted to the world
    /// with the *estimated* camera.
    pub wrist_error_mm: [f64; 3],
    pub finger_error_mm: [f64; 3],
    /// σ calibrated on this corpus (paper eq. deploy_sigma), when defined.
    pub sigma: Option<Sigma>,
}

/// Per-frame GT errors [e^L_W, e^L_F, e^R_W, e^R_F] of a clip's observations (mm), `None` where
/// the hand was not detected.
pub fn observation_errors(clip: &Clip) -> Vec<[Option<f64>; 4]> {
    let o = &clip.observations;
    (0..clip.frames())
        .map(|t| {
            let mut e = [None; 4];
            for side in Side::BOTH {
                let h = side.index();
                if !o.detected[t][h] {
                    continue;
                }
                let Ok(world) = o.cam_est[t].hand_to_world(&o.obs_cam[t][h]) else {
                    continue;
                };
                if let Some([w, f]) = hand_errors(&OpenSkeleton, side, &[], &world, &clip.gt[t][h])
                {
                    e[2 * h] = Some(w);
                    e[2 * h + 1] = Some(f);
                }
            }
            e
        })
        .collect()
}

impl CorpusStats {
    pub fn compute(clips: &[Clip]) -> Self {
        let mut s = CorpusStats {
            clips: clips.len(),
            ..Default::default()
        };
        let (mut wrist, mut finger, mut errors) = (Vec::new(), Vec::new(), Vec::new());
        let mut flipped = 0usize;
        for clip in clips {
            s.frames += clip.frames();
            let o = &clip.observations;
            for t in 0..clip.frames() {
                for h in 0..2 {
                    let ev = o.events[t][h];
                    s.missing_fraction[h] += f64::from(!o.detected[t][h]);
                    s.in_view_fraction[h] += f64::from(ev.in_view);
                    s.occluded_fraction[h] += f64::from(ev.occluded);
                    s.locked_fraction[h] += f64::from(ev.locked);
                }
                flipped += usize::from(o.flipped[t]);
            }
            for e in observation_errors(clip) {
                wrist.extend([e[0], e[2]].into_iter().flatten());
                finger.extend([e[1], e[3]].into_iter().flatten());
                errors.push(e);
            }
        }
        let n = s.frames.max(1) as f64;
        for v in [
            &mut s.missing_fraction,
            &mut s.in_view_fraction,
            &mut s.occluded_fraction,
            &mut s.locked_fraction,
        ] {
            v.iter_mut().for_each(|x| *x /= n);
        }
        s.flipped_fraction = flipped as f64 / n;
        let pct = |v: &[f64]| [50.0, 80.0, 95.0].map(|p| percentile(v, p).unwrap_or(f64::NAN));
        s.wrist_error_mm = pct(&wrist);
        s.finger_error_mm = pct(&finger);
        s.sigma = Sigma::calibrate(&errors).ok();
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{SynthConfig, generate_clip};

    #[test]
    fn the_corpus_exercises_both_failure_modes() {
        let cfg = SynthConfig {
            seed: 1,
            ..SynthConfig::default()
        };
        let clips: Vec<Clip> = (0..12).map(|i| generate_clip(&cfg, i)).collect();
        let s = CorpusStats::compute(&clips);
        for h in 0..2 {
            // Hands go missing (out of view, dropouts) but are mostly seen.
            assert!(
                s.missing_fraction[h] > 0.05 && s.missing_fraction[h] < 0.7,
                "{s:?}"
            );
            assert!(s.occluded_fraction[h] > 0.01, "{s:?}");
        }
        // Errors are in the range of a real estimator: tens of mm at the wrist, mm for fingers.
        assert!(
            s.wrist_error_mm[1] > 10.0 && s.wrist_error_mm[1] < 400.0,
            "{s:?}"
        );
        assert!(
            s.finger_error_mm[1] > 1.0 && s.finger_error_mm[1] < 60.0,
            "{s:?}"
        );
        assert!(
            s.wrist_error_mm[0] <= s.wrist_error_mm[1]
                && s.wrist_error_mm[1] <= s.wrist_error_mm[2]
        );
        assert!(s.sigma.is_some());
    }

    #[test]
    fn harder_corpora_have_larger_errors() {
        let stats = |d| {
            let cfg = SynthConfig {
                seed: 2,
                difficulty: d,
                ..SynthConfig::default()
            };
            CorpusStats::compute(&(0..8).map(|i| generate_clip(&cfg, i)).collect::<Vec<_>>())
        };
        let (easy, hard) = (
            stats(crate::Difficulty::easy()),
            stats(crate::Difficulty::hard()),
        );
        assert!(hard.wrist_error_mm[1] > easy.wrist_error_mm[1]);
        assert!(hard.finger_error_mm[1] > easy.finger_error_mm[1]);
    }
}
