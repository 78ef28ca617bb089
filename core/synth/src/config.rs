//! Corpus size and difficulty knobs.

/// How hard the simulated upstream estimator and camera tracker are. Rates are expected events
/// per hand (or per clip for head turns) in a 150-frame clip; scales are standard deviations.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Difficulty {
    /// Per-hand depth-scale error of the monocular estimator (fraction of depth).
    pub depth_scale_sd: f64,
    /// Wrist-rotation jitter, radians.
    pub wrist_rot_jitter: f64,
    /// Finger axis-angle noise, radians per component.
    pub finger_noise: f64,
    /// Expected finger lock-in spans (estimator stuck on an old articulation) per hand.
    pub lock_in_rate: f64,
    /// Expected handedness flips (left/right observations swapped) per clip.
    pub flip_rate: f64,
    /// Expected detection dropouts per hand.
    pub dropout_rate: f64,
    /// Expected object occlusions per hand (fingers degraded).
    pub occlusion_rate: f64,
    /// Expected fast head turns per clip (hands leave the frustum).
    pub head_turn_rate: f64,
    /// Camera-tracker translation drift, m/√s.
    pub camera_drift: f64,
    /// Camera-tracker rotation drift, rad/√s.
    pub camera_rot_drift: f64,
    /// Walking speed of the wearer, m/s (upper bound).
    pub walk_speed: f64,
    /// Per detection run: an extra depth-scale bias of this standard deviation, drawn afresh
    /// each time a hand is re-detected (real estimators re-lock at a new depth).
    #[serde(default)]
    pub run_depth_sd: f64,
    /// Per detection run: fingers under-articulated, θ scaled by U(this, 1) (1 = never).
    #[serde(default = "one")]
    pub finger_scale_min: f64,
    /// Confidence tied to the error only loosely: this much uniform noise on it (0 = the
    /// event-based confidence alone).
    #[serde(default)]
    pub confidence_noise: f64,
    /// Scale every noise and rate of a clip by U(0.5, 1.5), so a corpus meets a family of
    /// estimators rather than one.
    #[serde(default)]
    pub randomise: bool,
    /// The share of clips seen by a second kind of estimator, whose wrist errors live per
    /// detection run (a fresh depth bias, AR(1) errors in depth, across the ray and in
    /// orientation restarted at each re-detection, all its parameters drawn per clip) and whose
    /// confidence follows its own position error (`observe::RunEstimator`).
    #[serde(default)]
    pub per_run_share: f64,
    /// The wearer's eye height, metres above the floor (the table is at 0.78 m): from U(lo, hi)
    /// per clip. A standing wearer (1.45–1.65) sees the hands at about 0.7–0.95 m; a seated one
    /// (down to 1.15) at 0.45–0.7 m, the reach of most egocentric rigs.
    #[serde(default = "standing")]
    pub eye_height: [f64; 2],
    /// Each finger hinge's own slow wander, radians per term (`motion::hand_motion`; 0: the
    /// fingers move only with the scripted grips). It draws from a stream of its own, so the
    /// rest of every clip is the same at any value.
    #[serde(default)]
    pub finger_wander: f64,
    /// Each digit's own slow closure, in units of a full grip per term (`motion::hand_motion`; 0:
    /// the digits close only together, with the scripted grips). Drawn from the same stream as
    /// `finger_wander`, after it, so either leaves the other's motion as it was.
    #[serde(default)]
    pub digit_wander: f64,
}

fn one() -> f64 {
    1.0
}

const fn standing() -> [f64; 2] {
    [1.45, 1.65]
}

impl Difficulty {
    /// The real-estimator knobs off (the easy/medium/hard presets predate them).
    const EXTRAS_OFF: Self = Self {
        depth_scale_sd: 0.0,
        wrist_rot_jitter: 0.0,
        finger_noise: 0.0,
        lock_in_rate: 0.0,
        flip_rate: 0.0,
        dropout_rate: 0.0,
        occlusion_rate: 0.0,
        head_turn_rate: 0.0,
        camera_drift: 0.0,
        camera_rot_drift: 0.0,
        walk_speed: 0.0,
        run_depth_sd: 0.0,
        finger_scale_min: 1.0,
        confidence_noise: 0.0,
        randomise: false,
        per_run_share: 0.0,
        eye_height: standing(),
        finger_wander: 0.0,
        digit_wander: 0.0,
    };

    /// A family of real-like estimators: `medium`'s failure modes plus per-run depth re-locks,
    /// finger under-articulation, loosely informative confidence, and every knob randomised per
    /// clip (not the model the real-motion development set is built with).
    pub fn real() -> Self {
        Self {
            run_depth_sd: 0.04,
            finger_scale_min: 0.6,
            confidence_noise: 0.3,
            randomise: true,
            eye_height: [1.15, 1.65],
            ..Self::medium()
        }
    }

    /// `real` with half its clips seen by the per-run kind of estimator: two kinds of
    /// estimator in one family.
    pub fn family() -> Self {
        Self {
            per_run_share: 0.5,
            ..Self::real()
        }
    }

    pub fn easy() -> Self {
        Self {
            depth_scale_sd: 0.04,
            wrist_rot_jitter: 0.03,
            finger_noise: 0.05,
            lock_in_rate: 0.2,
            flip_rate: 0.05,
            dropout_rate: 0.3,
            occlusion_rate: 0.3,
            head_turn_rate: 0.3,
            camera_drift: 0.01,
            camera_rot_drift: 0.005,
            walk_speed: 0.05,
            ..Self::EXTRAS_OFF
        }
    }

    pub fn medium() -> Self {
        Self {
            depth_scale_sd: 0.06,
            wrist_rot_jitter: 0.06,
            finger_noise: 0.08,
            lock_in_rate: 0.5,
            flip_rate: 0.2,
            dropout_rate: 0.8,
            occlusion_rate: 0.8,
            head_turn_rate: 0.8,
            camera_drift: 0.012,
            camera_rot_drift: 0.01,
            walk_speed: 0.15,
            ..Self::EXTRAS_OFF
        }
    }

    pub fn hard() -> Self {
        Self {
            depth_scale_sd: 0.14,
            wrist_rot_jitter: 0.10,
            finger_noise: 0.12,
            lock_in_rate: 1.0,
            flip_rate: 0.5,
            dropout_rate: 1.5,
            occlusion_rate: 1.5,
            head_turn_rate: 1.5,
            camera_drift: 0.04,
            camera_rot_drift: 0.02,
            walk_speed: 0.3,
            ..Self::EXTRAS_OFF
        }
    }

    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "easy" => Some(Self::easy()),
            "medium" => Some(Self::medium()),
            "hard" => Some(Self::hard()),
            "real" => Some(Self::real()),
            "family" => Some(Self::family()),
            _ => None,
        }
    }
}

/// What to generate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SynthConfig {
    pub seed: u64,
    /// Frames per clip (the paper's T = 150).
    pub frames: usize,
    pub fps: f64,
    pub difficulty: Difficulty,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            frames: 150,
            fps: 30.0,
            difficulty: Difficulty::medium(),
        }
    }
}
