//! The augmentation operator 𝒜 on a calibrated corpus (paper supplement E, "Effect on the
//! training distribution"): calibration puts ~20 % of frames below q = 0.1 on each component by
//! construction; 𝒜 raises it (the paper reports > 50 % on each component of its corpora).
//!
//! Measured here on the synthetic corpus: wrist 20 % → ~43 %, fingers 20 % → ~23 %. The finger
//! channel rises less because, as specified, the discrete finger perturbations cover one window
//! of 5–30 frames per 150-frame clip and half of all hands are left unchanged; the assertions
//! below check what the operator guarantees, not the paper's corpus-specific figure.

use stablehand_geometry::OpenSkeleton;
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::world::lift_to_world;
use stablehand_quality::augment::{HandClip, augment_hand};
use stablehand_quality::{LOW_QUALITY, Sigma};
use stablehand_rng::Rng;
use stablehand_synth::stats::observation_errors;
use stablehand_synth::{SynthConfig, generate_clip};

#[test]
fn augmentation_raises_the_low_quality_fraction() {
    let cfg = SynthConfig {
        seed: 21,
        ..SynthConfig::default()
    };
    let clips: Vec<_> = (0..16).map(|i| generate_clip(&cfg, i)).collect();
    let errors: Vec<Vec<[Option<f64>; 4]>> = clips.iter().map(observation_errors).collect();
    let sigma = Sigma::calibrate(&errors.iter().flatten().copied().collect::<Vec<_>>()).unwrap();

    // Fraction of scored (detected, annotated) frame–hand pairs below q = 0.1, per component.
    let (mut before, mut after, mut n) = ([0usize; 2], [0usize; 2], 0usize);
    let mut rng = Rng::new(5);
    for (clip, errs) in clips.iter().zip(&errors) {
        let o = &clip.observations;
        for side in Side::BOTH {
            let h = side.index();
            let mut det: Vec<bool> = o.detected.iter().map(|d| d[h]).collect();
            let cam_obs: Vec<_> = o.obs_cam.iter().map(|p| p[h]).collect();
            let lifted = lift_to_world(&cam_obs, &det, &o.cam_est);
            let mut obs: Vec<_> = lifted
                .iter()
                .map(|s| s.unwrap_or(stablehand_geometry::HandState([0.0; 54])))
                .collect();
            let mut q: Vec<[f64; 2]> = errs
                .iter()
                .map(|e| {
                    let q = sigma.quality(e);
                    [q[2 * h], q[2 * h + 1]]
                })
                .collect();
            let scored: Vec<bool> = errs.iter().map(|e| e[2 * h].is_some()).collect();
            for (t, s) in scored.iter().enumerate() {
                if *s {
                    n += 1;
                    (0..2).for_each(|c| before[c] += usize::from(q[t][c] < LOW_QUALITY));
                }
            }
            let gt: Vec<_> = clip.gt.iter().map(|p| p[h]).collect();
            let mut hand = HandClip {
                side,
                obs: &mut obs,
                detected: &mut det,
                quality: &mut q,
                gt: &gt,
                cameras: &o.cam_est,
            };
            augment_hand(&mut rng, &mut hand, &sigma, &OpenSkeleton);
            for (t, s) in scored.iter().enumerate() {
                if *s {
                    (0..2).for_each(|c| after[c] += usize::from(q[t][c] < LOW_QUALITY));
                }
            }
        }
    }
    let frac = |k: [usize; 2]| k.map(|x| x as f64 / n as f64);
    let (b, a) = (frac(before), frac(after));
    println!(
        "low-quality fraction (q < 0.1) over {n} frame-hands: before {b:.3?}, after 𝒜 {a:.3?}"
    );
    for c in 0..2 {
        assert!(
            (b[c] - 0.2).abs() < 0.01,
            "calibration puts 20 % below 0.1 by construction: {b:?}"
        );
        assert!(
            a[c] > b[c] + 0.01,
            "augmentation must raise the low-quality fraction: {b:?} → {a:?}"
        );
    }
    assert!(
        a[0] > 1.5 * b[0],
        "depth, jitter and noise push many wrists below 0.1: {b:?} → {a:?}"
    );
}
