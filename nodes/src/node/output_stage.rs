//! The output stage's flags (`stablehand_nets::output_stage`), one set for the two nodes that
//! run it: the sampler, which gives it to `stablehand` by default, and the baseline, whose
//! `--output-stage true` is the no-learning pipeline (`OutputStage::filter`).

use anyhow::{Result, bail};
use stablehand_geometry::depth_prior::DepthPrior;
use stablehand_geometry::smooth::lambda_for_cutoff;
use stablehand_geometry::world::Carry;
use stablehand_nets::output_stage::OutputStage;
use stablehand_schemas::rows::WorldObservation;

/// `--carry` / `--gap-carry`: the frame a gap is held or interpolated in (`world::Carry`).
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum CarryArg {
    World,
    Translation,
    Camera,
    Walk,
}

impl CarryArg {
    /// The carry for one clip at `fps` frames per second, given its world rows: a clip the world
    /// node moved into its canonical frame has gravity along −y there, so its up is +y; any
    /// other's is left to `world::walking_body` to find from the cameras.
    pub fn for_clip(self, fps: f64, rows: &[WorldObservation]) -> Carry {
        match self {
            CarryArg::World => Carry::World,
            CarryArg::Translation => Carry::Translation,
            CarryArg::Camera => Carry::Camera,
            CarryArg::Walk => Carry::Walk {
                fps,
                up: rows
                    .first()
                    .and_then(|r| r.to_source)
                    .map(|_| stablehand_geometry::Vec3::y()),
            },
        }
    }
}

/// The output stage's flags. Each default was chosen on held-out synthetic clips (README,
/// Results on real motion); set the depth prior to your estimator's error.
#[derive(clap::Args, Clone)]
pub struct StageArgs {
    /// Give this method the output stage (`--unswap`, `--gap-tau`, `--trust`, `--depth-sd-mm`
    /// and its run offsets, `--smooth-hz`). The sampler gives it to `stablehand` by default
    /// (`--method oracle_q --output-stage true` is the true errors' q through the same stage);
    /// the baseline's `--output-stage true` is the no-learning pipeline: the interpolated
    /// observation through the same stage, method `no_learning`.
    #[arg(long, action = clap::ArgAction::Set)]
    pub output_stage: Option<bool>,
    /// Bridge detection gaps: start the solve from their interpolation with a quality that
    /// decays over this many frames from the nearer detection (`output_stage::bridge_gaps`);
    /// with `--trust`, the output stays within the error radius that quality states. 0 starts
    /// missing channels from the prior alone (the paper's sampler). The default is longer than
    /// a clip, so an interpolated gap keeps nearly its edges' quality (15, 30, 60, 200 and 10⁶
    /// frames tried).
    #[arg(long, default_value_t = 200.0)]
    gap_tau: f64,
    /// Smooth the output in time (`geometry::smooth`, a Whittaker smoother) with this cutoff in
    /// Hz, at which a sinusoid keeps half its amplitude; 0 keeps the output as it is. Default:
    /// 2 with the output stage (1, 1.5, 2, 3 and 5 Hz tried), 0 without.
    #[arg(long)]
    smooth_hz: Option<f64>,
    /// The frame a gap is held or interpolated in: `world` (the hand holds still: the paper's
    /// baseline), `translation` (it keeps its offset from the moving camera centre), `camera`
    /// (its pose relative to the camera), `walk` (as `translation`, and it turns with the
    /// heading of a wearer who walks: `world::walking_body`). Default: `walk` with the output
    /// stage — the body carries the hands and the head, a walker's torso turns with where it
    /// looks, and a head that turns at a standstill leaves the hands where they were — `world`
    /// without.
    #[arg(long, value_enum, visible_alias = "carry")]
    gap_carry: Option<CarryArg>,
    /// The depth prior (`depth_prior::DepthPrior`): the upstream estimator's depth error along
    /// the viewing ray, standard deviation in mm, by which each hand's distance to the camera
    /// is shrunk toward its 4-second running mean; 0 turns it off (0, 10 and 15 mm tried).
    #[arg(long, default_value_t = 10.0)]
    depth_sd_mm: f64,
    /// The depth prior's run offsets (`depth_prior::run_offsets`): how far a re-detected hand's
    /// depth re-locks from the last run's, standard deviation as a fraction of the distance; 0
    /// leaves each run where the estimator put it. Read off each gap's jump in distance.
    #[arg(long, default_value_t = 0.03)]
    depth_run_sd: f64,
    /// How fast a hand's distance to the camera may change across a gap (m/s), against which
    /// `--depth-run-sd` weighs each jump: longer gaps tell less about the offset.
    #[arg(long, default_value_t = 0.2)]
    depth_change: f64,
    /// Undo the estimator's left/right swaps (`handedness::swapped`): where both hands jump to
    /// each other's place and back, their labels are exchanged back on the frames between.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    unswap: bool,
    /// Keep the output within the error radius r = −σ ln q that each observation's quality
    /// states (`trust::trust_region`): where the observation is good the solve stays near it;
    /// with `--gap-tau`, the bridged gaps too.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    trust: bool,
    /// The clips' frame rate, for the smoother, the depth prior and the `walk` gap frame.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
}

impl StageArgs {
    /// Refuse values no stage can run with.
    pub fn check(&self) -> Result<()> {
        for (flag, v) in [
            ("--depth-sd-mm", self.depth_sd_mm),
            ("--depth-run-sd", self.depth_run_sd),
            ("--depth-change", self.depth_change),
            ("--gap-tau", self.gap_tau),
            ("--smooth-hz", self.smooth_hz.unwrap_or(0.0)),
        ] {
            if v.is_nan() || v < 0.0 {
                bail!("{flag} takes a value ≥ 0, got {v}");
            }
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            bail!("--fps takes a frame rate > 0, got {}", self.fps);
        }
        Ok(())
    }

    /// The smoother's cutoff (Hz) with the stage `on` or off.
    pub fn smooth_hz(&self, on: bool) -> f64 {
        self.smooth_hz.unwrap_or(if on { 2.0 } else { 0.0 })
    }

    /// The gap frame of one clip with the stage `on` or off.
    pub fn carry(&self, on: bool, rows: &[WorldObservation]) -> Carry {
        let default = if on { CarryArg::Walk } else { CarryArg::World };
        self.gap_carry.unwrap_or(default).for_clip(self.fps, rows)
    }

    /// The stage for one clip (its world rows): every step these flags turn on when `on`;
    /// without the stage, only an asked-for smoother.
    pub fn stage(&self, on: bool, rows: &[WorldObservation]) -> OutputStage {
        let smooth = lambda_for_cutoff(self.smooth_hz(on), self.fps);
        if !on {
            return OutputStage {
                smooth,
                ..OutputStage::OFF
            };
        }
        OutputStage {
            unswap: self.unswap,
            gap_tau: (self.gap_tau > 0.0).then_some(self.gap_tau),
            carry: self.carry(on, rows),
            trust: self.trust,
            depth_prior: (self.depth_sd_mm > 0.0).then(|| {
                DepthPrior::new(
                    self.depth_sd_mm / 1000.0,
                    self.depth_run_sd,
                    self.depth_change,
                    self.fps,
                )
            }),
            smooth,
        }
    }
}
