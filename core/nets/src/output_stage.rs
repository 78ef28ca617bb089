//! The output stage: this project's steps around the solve for a real estimator's output (not
//! paper equations). Before the solve the estimator's left/right swaps are undone and the
//! detection gaps bridged; after it the output is kept within each observation's trust region,
//! its distance to the camera given the depth prior, and the motion smoothed.
//!
//! [`OutputStage::filter`] runs the same steps with no network at all — the interpolated
//! observation through the gap frame, the depth prior and the smoother: the no-learning pipeline
//! every evaluation reports first, against which the learned prior has to earn its place.

use crate::clip::WorldClip;
use crate::trust::trust_region;
use stablehand_geometry::depth_prior::DepthPrior;
use stablehand_geometry::handedness::swapped;
use stablehand_geometry::smooth::smooth_hands;
use stablehand_geometry::world::{Carry, GapFill, fill_gaps, fill_gaps_carried};
use stablehand_geometry::{HandState, Vec3};
use stablehand_quality::Sigma;

/// Which output-stage steps run, and how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputStage {
    /// Undo the estimator's left/right swaps (`handedness::swapped`) before the solve.
    pub unswap: bool,
    /// Bridge detection gaps ([`bridge_gaps`]) with this decay length in frames; `None` starts
    /// every missing channel from the prior (the paper's sampler).
    pub gap_tau: Option<f64>,
    /// The frame in which a gap is bridged (`world::Carry`).
    pub carry: Carry,
    /// Keep the output within the error radius r = −σ ln q that each observation's quality
    /// states ([`trust_region`]); with `gap_tau`, a gap's bridged interpolation counts as an
    /// observation of its decayed quality.
    pub trust: bool,
    /// The depth prior (`DepthPrior::apply`: the runs' offsets, then the running mean's
    /// shrinkage) applied to each hand before the smoother; `None` leaves the distances to the
    /// camera as they are.
    pub depth_prior: Option<DepthPrior>,
    /// The temporal smoother's λ (`smooth::whittaker`, `smooth::lambda_for_cutoff`) applied to
    /// each hand's output last; 0 leaves it as solved.
    pub smooth: f64,
}

impl OutputStage {
    /// No output stage: the paper's sampler.
    pub const OFF: Self = Self {
        unswap: false,
        gap_tau: None,
        carry: Carry::World,
        trust: false,
        depth_prior: None,
        smooth: 0.0,
    };

    /// The clip with the estimator's swaps undone and its quality relabelled alike, when
    /// `unswap` is on.
    pub fn relabel(&self, clip: &WorldClip, quality: &[[f64; 4]]) -> Option<Relabelled> {
        self.unswap.then(|| {
            let wrists: Vec<[Option<Vec3>; 2]> = (0..clip.frames())
                .map(|f| [0, 1].map(|h| clip.detected[f][h].then(|| clip.obs[f][h].wrist())))
                .collect();
            clip.relabelled(&swapped(&wrists), quality)
        })
    }

    /// Observations and q bridged across gaps in the `carry` frame, when `gap_tau` is set.
    pub fn bridge(&self, clip: &WorldClip, quality: &[[f64; 4]]) -> Option<Bridged> {
        self.gap_tau.map(|tau| {
            bridge_gaps(
                &clip.obs,
                &clip.detected,
                quality,
                &clip.camera,
                self.carry,
                tau,
            )
        })
    }

    /// After the solve: the trust region around `anchor` (the bridged observations and their
    /// q, when `trust` is on), then the depth prior, then the smoother. A hand that is `None`
    /// on a frame (the filter's hand never detected) stays `None`.
    pub fn finish(
        &self,
        hands: &mut [[Option<HandState>; 2]],
        anchor: Option<&Bridged>,
        clip: &WorldClip,
        sigma: &Sigma,
    ) {
        if let Some((obs, q)) = anchor.filter(|_| self.trust) {
            let mut solved: Vec<[HandState; 2]> = hands
                .iter()
                .zip(obs)
                .map(|(f, o)| [0, 1].map(|h| f[h].unwrap_or(o[h])))
                .collect();
            trust_region(&mut solved, obs, q, sigma);
            for (f, s) in hands.iter_mut().zip(solved) {
                for h in 0..2 {
                    f[h] = f[h].map(|_| s[h]);
                }
            }
        }
        // Before the smoother, which then also smooths the camera's jitter that the shift along
        // each ray carries.
        if let Some(prior) = &self.depth_prior {
            for h in 0..2 {
                if hands.iter().any(|f| f[h].is_none()) {
                    continue;
                }
                let mut track: Vec<HandState> = hands.iter().flat_map(|f| f[h]).collect();
                let seen: Vec<bool> = clip.detected.iter().map(|d| d[h]).collect();
                prior.apply(&mut track, &clip.camera, &seen);
                hands
                    .iter_mut()
                    .zip(track)
                    .for_each(|(f, s)| f[h] = Some(s));
            }
        }
        if self.smooth > 0.0 {
            let smoothed = smooth_hands(hands, self.smooth);
            for (f, s) in hands.iter_mut().zip(smoothed) {
                for h in 0..2 {
                    f[h] = s[h].or(f[h]);
                }
            }
        }
    }

    /// The no-learning pipeline: the swaps undone, each hand's gaps interpolated in the `carry`
    /// frame (held beyond its first and last detection), then the depth prior and the smoother
    /// — the stage around the solve, with the observation in place of the solve. A hand never
    /// detected in the clip is `None` throughout. The trust region is moot (the output is the
    /// observation it is centred on), and so is `gap_tau` (no prior to hand a gap over to).
    pub fn filter(&self, clip: &WorldClip) -> Vec<[Option<HandState>; 2]> {
        let quality = vec![[1.0; 4]; clip.frames()];
        let relabelled = self.relabel(clip, &quality);
        let clip = relabelled.as_ref().map_or(clip, |(c, _)| c);
        let (obs, _) = bridge_gaps(
            &clip.obs,
            &clip.detected,
            &quality,
            &clip.camera,
            self.carry,
            f64::INFINITY,
        );
        let seen = [0, 1].map(|h| clip.detected.iter().any(|d| d[h]));
        let mut hands: Vec<[Option<HandState>; 2]> = obs
            .iter()
            .map(|f| [0, 1].map(|h| seen[h].then_some(f[h])))
            .collect();
        let sigma = Sigma {
            wrist_mm: 1.0,
            fingers_mm: 1.0,
        };
        Self {
            trust: false,
            ..*self
        }
        .finish(&mut hands, None, clip, &sigma);
        hands
    }
}

/// A clip with its swaps undone and its quality relabelled alike.
pub type Relabelled = (WorldClip, Vec<[f64; 4]>);

/// Observations and q with every detection gap bridged ([`bridge_gaps`]).
pub type Bridged = (Vec<[HandState; 2]>, Vec<[f64; 4]>);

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
    cams: &[stablehand_geometry::camera::CameraPose],
    carry: Carry,
    tau: f64,
) -> Bridged {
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

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::camera::CameraPose;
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

    /// A still camera; the left hand moves along x at 1 mm per frame with a gap on 30..36, its
    /// labels crossed with the right hand's (still, 0.4 m away) on 10..15; the right hand is
    /// never detected in the second clip.
    fn swapped_clip(right_seen: bool) -> WorldClip {
        let t = 60;
        let at = |x: f64| {
            let mut s = HandState([0.0; HAND_DIM]);
            s.0[..9].copy_from_slice(&[x, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
            s
        };
        let truth: Vec<[HandState; 2]> = (0..t)
            .map(|f| [at(-0.2 + 0.001 * f as f64), at(0.2)])
            .collect();
        let mut obs = truth.clone();
        let mut detected = vec![[true, right_seen]; t];
        if right_seen {
            obs[10..15].iter_mut().for_each(|f| f.swap(0, 1));
        }
        for f in 30..36 {
            detected[f][0] = false;
            obs[f][0] = HandState([0.0; HAND_DIM]);
        }
        if !right_seen {
            obs.iter_mut()
                .for_each(|f| f[1] = HandState([0.0; HAND_DIM]));
        }
        WorldClip {
            id: "c".into(),
            obs,
            detected,
            camera: vec![CameraPose::IDENTITY; t],
            gt: truth.clone(),
            gt_valid: vec![[true, true]; t],
            features: Default::default(),
            first_frame: 0,
            true_camera: None,
        }
    }

    #[test]
    fn the_filter_undoes_swaps_and_interpolates_gaps_without_a_network() {
        let c = swapped_clip(true);
        let stage = OutputStage {
            unswap: true,
            carry: Carry::Translation,
            ..OutputStage::OFF
        };
        let out = stage.filter(&c);
        // The swap undone, the gap interpolated: the truth on every frame (it is linear).
        for (f, (o, g)) in out.iter().zip(&c.gt).enumerate() {
            for (h, (o, g)) in o.iter().zip(g).enumerate() {
                let e = (o.unwrap().wrist() - g.wrist()).norm();
                assert!(e < 1e-12, "frame {f} hand {h}: {e}");
            }
        }
        // Without the swap step the crossed frames stay crossed.
        let kept = OutputStage::OFF.filter(&c);
        assert!((kept[12][0].unwrap().wrist().x - 0.2).abs() < 1e-12);
        // A hand never detected is not made up; the smoother keeps the line a line.
        let one = swapped_clip(false);
        let smooth = OutputStage {
            smooth: stablehand_geometry::smooth::lambda_for_cutoff(2.0, 30.0),
            ..stage
        };
        let out = smooth.filter(&one);
        assert!(out.iter().all(|f| f[1].is_none()));
        for (f, o) in out.iter().enumerate() {
            let e = (o[0].unwrap().wrist() - one.gt[f][0].wrist()).norm();
            assert!(e < 1e-9, "frame {f}: {e}");
        }
    }
}
