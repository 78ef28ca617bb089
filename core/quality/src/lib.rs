//! The adaptive quality signal of StableHand (paper Sec. 3.1, "Adaptive Quality Signal").
//!
//! Per frame t the signal is q_t = [q^L_W, q^L_F, q^R_W, q^R_F] ∈ [0,1]⁴ — wrist and fingers of
//! the left, then the right hand ([`Component`] gives the index). Errors are in **millimetres**;
//! joints and positions come in metres, as everywhere else.

pub mod augment;

use stablehand_geometry::kinematics::{HandModel, HandPose};
use stablehand_geometry::skeleton::{NUM_JOINTS, Side};
use stablehand_geometry::state::{HandState, STATE_DIM, is_wrist_channel};
use stablehand_geometry::{Mat3, Vec3, geodesic_angle};

/// Canonical MANO palm radius r₀ that converts wrist rotation error to millimetres (paper
/// eq. q_wrist).
pub const PALM_RADIUS_MM: f64 = 85.0;

/// Quality below which a component counts as low quality (the σ calibration target).
pub const LOW_QUALITY: f64 = 0.1;

/// Percentile of the error distribution that σ maps to q = 0.1 (paper eq. deploy_sigma).
pub const SIGMA_PERCENTILE: f64 = 80.0;

/// Index of each entry of the 4-vector q (and e).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Component {
    LeftWrist = 0,
    LeftFingers = 1,
    RightWrist = 2,
    RightFingers = 3,
}

impl Component {
    pub const fn index(side: Side, wrist: bool) -> usize {
        2 * side.index() + if wrist { 0 } else { 1 }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum QualityError {
    #[error("cannot calibrate sigma for {component}: no valid errors in the calibration set")]
    EmptyCalibration { component: &'static str },
    #[error(
        "cannot calibrate sigma for {component}: the {SIGMA_PERCENTILE}th-percentile error is {p80} mm (must be > 0)"
    )]
    DegenerateCalibration { component: &'static str, p80: f64 },
}

/// Wrist error e^h_W = ‖j̄₀ − j₀‖ + r₀·arccos[(tr(R̄ᵀR) − 1)/2] in mm (paper eq. q_wrist).
///
/// `obs_wrist`, `gt_wrist` in metres; rotations are the global wrist rotations.
pub fn wrist_error_mm(obs_wrist: &Vec3, gt_wrist: &Vec3, obs_rot: &Mat3, gt_rot: &Mat3) -> f64 {
    (obs_wrist - gt_wrist).norm() * 1000.0 + PALM_RADIUS_MM * geodesic_angle(obs_rot, gt_rot)
}

/// Finger error e^h_F = (1/15) Σ_{k=1}^{15} ‖R R̄ᵀ (j̄_k − j̄₀) − (j_k − j₀)‖ in mm (paper eq.
/// q_finger): MPJPE in the GT wrist frame, so wrist-orientation error does not leak into it.
///
/// `obs`, `gt`: the 16 MANO joints in metres.
pub fn finger_error_mm(
    obs: &[Vec3; NUM_JOINTS],
    gt: &[Vec3; NUM_JOINTS],
    obs_rot: &Mat3,
    gt_rot: &Mat3,
) -> f64 {
    let align = gt_rot * obs_rot.transpose();
    let sum: f64 = (1..NUM_JOINTS)
        .map(|k| (align * (obs[k] - obs[0]) - (gt[k] - gt[0])).norm())
        .sum();
    sum / (NUM_JOINTS - 1) as f64 * 1000.0
}

/// RBF quality q = exp(−e/σ) (paper eqs. q_wrist, q_finger, e_to_q). Non-finite errors give 0.
pub fn rbf_quality(error_mm: f64, sigma_mm: f64) -> f64 {
    if !error_mm.is_finite() {
        return 0.0;
    }
    let q = (-error_mm.max(0.0) / sigma_mm).exp();
    if q.is_finite() { q } else { 0.0 }
}

/// Linear-interpolation percentile (numpy's default), `pct` in [0, 100]. `None` when empty.
pub fn percentile(values: &[f64], pct: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let pos = pct.clamp(0.0, 100.0) / 100.0 * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

/// σ⋆ = p₈₀(e⋆)/ln 10 (paper eq. deploy_sigma): the bandwidth that puts the worst 20 % of a
/// corpus below q = 0.1. Non-finite entries are ignored; an empty set, or one whose p80 is 0, is
/// an error rather than a NaN σ.
pub fn calibrate_sigma(errors_mm: &[f64], component: &'static str) -> Result<f64, QualityError> {
    let p80 = percentile(errors_mm, SIGMA_PERCENTILE)
        .ok_or(QualityError::EmptyCalibration { component })?;
    if p80 <= 0.0 {
        return Err(QualityError::DegenerateCalibration { component, p80 });
    }
    Ok(p80 / std::f64::consts::LN_10)
}

/// Per-component bandwidths (mm), shared by both hands.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sigma {
    pub wrist_mm: f64,
    pub fingers_mm: f64,
}

impl Sigma {
    /// The official release's fixed HOT3D bandwidths (datasets.md §3.7).
    pub const HOT3D_RELEASE: Sigma = Sigma {
        wrist_mm: 26.18328668456495,
        fingers_mm: 3.9939303136949373,
    };
    /// The official release's fixed ARCTIC bandwidths (datasets.md §3.7).
    pub const ARCTIC_RELEASE: Sigma = Sigma {
        wrist_mm: 29.102446586693446,
        fingers_mm: 11.377515771894934,
    };

    /// Calibrate from per-frame errors: for each component, pool both hands over frames whose
    /// error is present (`Some`), then σ = p80/ln 10.
    pub fn calibrate(errors: &[[Option<f64>; 4]]) -> Result<Self, QualityError> {
        let pool = |wrist: bool| -> Vec<f64> {
            errors
                .iter()
                .flat_map(|e| {
                    Side::BOTH
                        .into_iter()
                        .filter_map(move |s| e[Component::index(s, wrist)])
                })
                .collect()
        };
        Ok(Self {
            wrist_mm: calibrate_sigma(&pool(true), "wrist")?,
            fingers_mm: calibrate_sigma(&pool(false), "fingers")?,
        })
    }

    /// q for one frame: q = exp(−e/σ) per component, and 0 where the error is absent (no
    /// detection or no annotation).
    pub fn quality(&self, errors: &[Option<f64>; 4]) -> [f64; 4] {
        std::array::from_fn(|c| {
            let sigma = if c % 2 == 0 {
                self.wrist_mm
            } else {
                self.fingers_mm
            };
            errors[c].map_or(0.0, |e| rbf_quality(e, sigma))
        })
    }
}

/// Ground-truth errors of one hand at one frame: (e_W, e_F) in mm, via FK of both states
/// through `model` (with the given shape). `None` if either state's rotation is degenerate.
pub fn hand_errors(
    model: &dyn HandModel,
    side: Side,
    betas: &[f64],
    observed: &HandState,
    truth: &HandState,
) -> Option<[f64; 2]> {
    let (po, pg) = (
        HandPose::from_state(observed).ok()?,
        HandPose::from_state(truth).ok()?,
    );
    let (jo, jg) = (
        model.forward(side, betas, &po).keypoints,
        model.forward(side, betas, &pg).keypoints,
    );
    let first16 = |k: &[Vec3]| -> [Vec3; NUM_JOINTS] { std::array::from_fn(|i| k[i]) };
    Some([
        wrist_error_mm(&jo[0], &jg[0], &po.rotation, &pg.rotation),
        finger_error_mm(&first16(&jo), &first16(&jg), &po.rotation, &pg.rotation),
    ])
}

/// Predicted quality q̂ = exp(−ê/σ̂) (paper eq. e_to_q) with the hard override q̂^h = 0 where
/// the hand is undetected (δ^h = 0). `errors_mm` is the quality network's ê.
pub fn predicted_quality(errors_mm: &[f64; 4], detected: &[bool; 2], sigma: &Sigma) -> [f64; 4] {
    let e: [Option<f64>; 4] = std::array::from_fn(|c| detected[c / 2].then_some(errors_mm[c]));
    sigma.quality(&e)
}

/// The binary quality of the paper's "binary q" ablation, and of a graph without a quality
/// network: 1 on both channels of a detected hand, 0 on an undetected one.
pub fn binary_quality(detected: &[bool; 2]) -> [f64; 4] {
    std::array::from_fn(|c| f64::from(u8::from(detected[c / 2])))
}

/// Broadcast q (4 per frame) onto q̃ (108 per frame): q^h_W onto the (p, r) slots and q^h_F onto
/// the θ slots of each hand (paper Sec. 3.3, "Per-channel forward process").
pub fn broadcast(q: &[f64; 4]) -> [f64; STATE_DIM] {
    std::array::from_fn(|c| {
        let side = if c < STATE_DIM / 2 {
            Side::Left
        } else {
            Side::Right
        };
        q[Component::index(side, is_wrist_channel(c))]
    })
}

/// The bandwidth sweep's selection rule (supplement, "Sensitivity to the RBF bandwidth σ": select
/// σ on W-MPJPE): of `(wrist scale, W-MPJPE)` points, the index of the smallest scale whose
/// W-MPJPE is within `tolerance` (relative) of the lowest — where W is flat, the bandwidth
/// closest to σ̂, and the smoothest (AccEr grows with σ). `None` when no point has a W-MPJPE.
pub fn select_bandwidth(points: &[(f64, Option<f64>)], tolerance: f64) -> Option<usize> {
    let lowest = points.iter().filter_map(|p| p.1).min_by(f64::total_cmp)?;
    (0..points.len())
        .filter(|&i| points[i].1.is_some_and(|w| w <= lowest * (1.0 + tolerance)))
        .min_by(|&a, &b| points[a].0.total_cmp(&points[b].0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use stablehand_geometry::OpenSkeleton;
    use stablehand_geometry::rotation::axis_angle_to_matrix;
    use stablehand_geometry::state::HAND_DIM;

    #[test]
    fn binary_quality_is_the_detection_flags_per_channel() {
        assert_eq!(binary_quality(&[true, false]), [1.0, 1.0, 0.0, 0.0]);
        assert_eq!(binary_quality(&[false, true]), [0.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn wrist_error_closed_form() {
        // 3-4-5 translation (5 mm) plus a 0.1 rad rotation: 5 + 8.5 mm.
        let r = axis_angle_to_matrix(&Vec3::new(0.0, 0.1, 0.0));
        let e = wrist_error_mm(
            &Vec3::new(0.003, 0.004, 0.0),
            &Vec3::zeros(),
            &Mat3::identity(),
            &r,
        );
        assert!((e - 13.5).abs() < 1e-9, "{e}");
    }

    #[test]
    fn finger_error_ignores_global_rotation_and_translation() {
        let rest = OpenSkeleton::rest_keypoints(Side::Right);
        let gt: [Vec3; 16] = std::array::from_fn(|k| rest[k]);
        let r = axis_angle_to_matrix(&Vec3::new(0.7, -0.3, 1.2));
        let t = Vec3::new(0.5, 0.1, -0.2);
        let obs: [Vec3; 16] = std::array::from_fn(|k| r * gt[k] + t);
        assert!(finger_error_mm(&obs, &gt, &r, &Mat3::identity()) < 1e-9);
        // A 2 mm offset of every finger joint (not the wrist) is exactly 2 mm of error.
        let shifted: [Vec3; 16] = std::array::from_fn(|k| {
            if k == 0 {
                gt[0]
            } else {
                gt[k] + Vec3::new(0.0, 0.0, 0.002)
            }
        });
        let e = finger_error_mm(&shifted, &gt, &Mat3::identity(), &Mat3::identity());
        assert!((e - 2.0).abs() < 1e-9);
    }

    #[test]
    fn hand_errors_through_fk() {
        let mut theta = [0.0; 45];
        theta[0] = 0.5;
        let truth = HandState::new(&Vec3::new(0.1, 0.2, 0.3), &Mat3::identity(), &theta);
        let mut obs = truth;
        obs.0[0] += 0.01; // 10 mm wrist offset, fingers unchanged in the wrist frame
        let e = hand_errors(&OpenSkeleton, Side::Left, &[], &obs, &truth).unwrap();
        assert!((e[0] - 10.0).abs() < 1e-9 && e[1] < 1e-9, "{e:?}");
        let absent = HandState([0.0; HAND_DIM]);
        assert!(hand_errors(&OpenSkeleton, Side::Left, &[], &absent, &truth).is_none());
    }

    #[test]
    fn calibration_puts_twenty_percent_below_point_one() {
        // Errors 1..=1000 mm: by construction 20 % (± one sample) fall below q = 0.1.
        let errors: Vec<f64> = (1..=1000).map(|i| i as f64 * 0.37).collect();
        let sigma = calibrate_sigma(&errors, "wrist").unwrap();
        let low = errors
            .iter()
            .filter(|&&e| rbf_quality(e, sigma) < LOW_QUALITY)
            .count();
        assert!((199..=201).contains(&low), "{low}");
        // q at the p80 error is exactly 0.1.
        let p80 = percentile(&errors, 80.0).unwrap();
        assert!((rbf_quality(p80, sigma) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        // numpy.percentile([1, 2, 3, 4], 80) = 3.4
        assert!((percentile(&[4.0, 1.0, 3.0, 2.0], 80.0).unwrap() - 3.4).abs() < 1e-12);
        assert_eq!(percentile(&[5.0], 80.0), Some(5.0));
    }

    #[test]
    fn empty_or_invalid_calibration_is_an_error() {
        assert_eq!(
            calibrate_sigma(&[], "fingers"),
            Err(QualityError::EmptyCalibration {
                component: "fingers"
            })
        );
        assert!(calibrate_sigma(&[f64::NAN, f64::INFINITY], "wrist").is_err());
        assert!(calibrate_sigma(&[0.0, 0.0], "wrist").is_err());
        assert!(Sigma::calibrate(&[[None; 4]; 10]).is_err());
    }

    #[test]
    fn missing_frames_get_zero_quality() {
        let s = Sigma {
            wrist_mm: 20.0,
            fingers_mm: 5.0,
        };
        let q = s.quality(&[Some(0.0), None, Some(20.0), Some(f64::NAN)]);
        assert_eq!(q[0], 1.0);
        assert_eq!(q[1], 0.0);
        assert!((q[2] - (-1.0f64).exp()).abs() < 1e-15);
        assert_eq!(q[3], 0.0);
    }

    #[test]
    fn calibrate_pools_both_hands_per_component() {
        let frames: Vec<[Option<f64>; 4]> = (0..100)
            .map(|i| [Some(i as f64), Some(1.0), Some(100.0 + i as f64), None])
            .collect();
        let s = Sigma::calibrate(&frames).unwrap();
        let pooled: Vec<f64> = (0..100)
            .flat_map(|i| [i as f64, 100.0 + i as f64])
            .collect();
        assert!((s.wrist_mm - percentile(&pooled, 80.0).unwrap() / 10f64.ln()).abs() < 1e-12);
        assert!((s.fingers_mm - 1.0 / 10f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn undetected_hands_get_zero_predicted_quality() {
        let s = Sigma {
            wrist_mm: 10.0,
            fingers_mm: 2.0,
        };
        let q = predicted_quality(&[0.0, 2.0, 5.0, 0.0], &[true, false], &s);
        assert_eq!(q[0], 1.0);
        assert!((q[1] - (-1.0f64).exp()).abs() < 1e-15);
        assert_eq!(&q[2..], &[0.0, 0.0]);
    }

    #[test]
    fn broadcast_places_wrist_and_finger_quality() {
        let qt = broadcast(&[0.1, 0.2, 0.3, 0.4]);
        assert!(qt[..9].iter().all(|&v| v == 0.1));
        assert!(qt[9..54].iter().all(|&v| v == 0.2));
        assert!(qt[54..63].iter().all(|&v| v == 0.3));
        assert!(qt[63..].iter().all(|&v| v == 0.4));
    }

    proptest! {
        #[test]
        fn quality_is_monotone_decreasing_in_error(a in 0.0..500.0f64, b in 0.0..500.0f64, s in 0.1..100.0f64) {
            let (qa, qb) = (rbf_quality(a, s), rbf_quality(b, s));
            prop_assert!((0.0..=1.0).contains(&qa));
            if a < b { prop_assert!(qa >= qb); }
        }
    }

    #[test]
    fn bandwidth_selection_takes_the_smallest_scale_on_the_flat_part() {
        let sweep = [
            (4.0, Some(68.3)),
            (1.0, Some(81.1)),
            (3.0, Some(68.8)),
            (6.0, Some(68.2)),
            (2.0, None),
        ];
        assert_eq!(select_bandwidth(&sweep, 0.0), Some(3));
        // 68.2 · 1.01 = 68.88: scales 3, 4 and 6 qualify; 3 is the smallest.
        assert_eq!(select_bandwidth(&sweep, 0.01), Some(2));
        assert_eq!(select_bandwidth(&sweep, 1.0), Some(1));
        assert_eq!(select_bandwidth(&[(1.0, None)], 0.01), None);
    }
}
