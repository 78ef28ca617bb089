//! Rotation representations: continuous 6D (Zhou et al. 2019), axis-angle, quaternions, and the
//! geodesic angle between two rotations.
//!
//! All functions take and return plain `Mat3` rotation matrices so that callers never have to
//! care which nalgebra wrapper a value came from.

use crate::{GeomError, Mat3, Vec3};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};

/// Norm below which a 6D column (or the residual after Gram–Schmidt) counts as degenerate.
pub const DEGENERATE_EPS: f64 = 1e-8;

/// Which two 3-vectors of the rotation matrix a 6D vector holds.
///
/// Zhou et al. and WiLoR/HaMeR use the first two **columns**; the official StableHand GT caches
/// (`*_rot_6d`, `cam_rot_6d`) store the first two **rows** (datasets.md §3.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Rot6Convention {
    /// `[R00, R10, R20, R01, R11, R21]`: first two columns (the stablehand state convention).
    Columns,
    /// `[R00, R01, R02, R10, R11, R12]`: first two rows (official release caches).
    Rows,
}

/// Encode a rotation as 6D under `convention`.
pub fn matrix_to_6d(r: &Mat3, convention: Rot6Convention) -> [f64; 6] {
    match convention {
        Rot6Convention::Columns => [
            r[(0, 0)],
            r[(1, 0)],
            r[(2, 0)],
            r[(0, 1)],
            r[(1, 1)],
            r[(2, 1)],
        ],
        Rot6Convention::Rows => [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
        ],
    }
}

/// Decode 6D by Gram–Schmidt: b₁ = a₁/‖a₁‖, b₂ = normalise(a₂ − (b₁·a₂)b₁), b₃ = b₁ × b₂.
///
/// Any 6-vector whose halves are non-zero and not parallel maps to a proper rotation; the
/// encoding of a rotation decodes back to exactly that rotation. A zero 6D (the caches' marker for
/// an absent frame) or parallel halves give [`GeomError::Degenerate6d`] rather than NaN.
pub fn matrix_from_6d(v: &[f64; 6], convention: Rot6Convention) -> Result<Mat3, GeomError> {
    let a1 = Vec3::new(v[0], v[1], v[2]);
    let a2 = Vec3::new(v[3], v[4], v[5]);
    let n1 = a1.norm();
    if n1.is_nan() || n1 <= DEGENERATE_EPS {
        return Err(GeomError::Degenerate6d {
            eps: DEGENERATE_EPS,
        });
    }
    let b1 = a1 / n1;
    let r2 = a2 - b1 * b1.dot(&a2);
    let n2 = r2.norm();
    if n2.is_nan() || n2 <= DEGENERATE_EPS {
        return Err(GeomError::Degenerate6d {
            eps: DEGENERATE_EPS,
        });
    }
    let b2 = r2 / n2;
    let b3 = b1.cross(&b2);
    let m = Mat3::from_columns(&[b1, b2, b3]);
    Ok(match convention {
        Rot6Convention::Columns => m,
        // Rows hold b₁, b₂ as the matrix's first two rows: the same construction, transposed.
        Rot6Convention::Rows => m.transpose(),
    })
}

/// Rodrigues: axis-angle ω (angle = ‖ω‖, radians) → rotation matrix. ω = 0 gives the identity.
pub fn axis_angle_to_matrix(omega: &Vec3) -> Mat3 {
    Rotation3::new(*omega).into_inner()
}

/// Rotation matrix → axis-angle with angle in [0, π]. Robust near 0 and near π.
pub fn matrix_to_axis_angle(r: &Mat3) -> Vec3 {
    unit_quaternion(r).scaled_axis()
}

/// (w, x, y, z) quaternion → rotation matrix. The quaternion is normalised first; a zero
/// quaternion is degenerate.
pub fn quaternion_wxyz_to_matrix(q: &[f64; 4]) -> Result<Mat3, GeomError> {
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    if quat.norm().is_nan() || quat.norm() <= DEGENERATE_EPS {
        return Err(GeomError::Model("zero quaternion".into()));
    }
    Ok(UnitQuaternion::from_quaternion(quat)
        .to_rotation_matrix()
        .into_inner())
}

/// Rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0.
pub fn matrix_to_quaternion_wxyz(r: &Mat3) -> [f64; 4] {
    let q = unit_quaternion(r);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Whether two stored columns of a rotation are one — unit length and perpendicular, to 1e-3 —
/// or why not: a scaled or sheared camera is a file written wrong, not a rotation to be fixed.
pub fn check_columns(a: &[f64], b: &[f64]) -> Result<(), String> {
    let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
    let (na, nb, ab) = (dot(a, a).sqrt(), dot(b, b).sqrt(), dot(a, b));
    if (na - 1.0).abs() > 1e-3 || (nb - 1.0).abs() > 1e-3 {
        return Err(format!(
            "the rotation's columns have lengths {na:.4} and {nb:.4} (a rotation's are 1)"
        ));
    }
    if ab.abs() > 1e-3 {
        return Err(format!(
            "the rotation's columns are not perpendicular (dot product {ab:.4})"
        ));
    }
    Ok(())
}

/// Geodesic angle between two rotations, arccos((tr(AᵀB) − 1)/2) ∈ [0, π] (paper eq. q_wrist).
///
/// Computed as 2·atan2(‖v‖, |w|) of the relative quaternion AᵀB, which equals the arccos form
/// exactly but keeps full precision for small angles where arccos is ill-conditioned.
pub fn geodesic_angle(a: &Mat3, b: &Mat3) -> f64 {
    let q = unit_quaternion(&(a.transpose() * b));
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// Nearest proper rotation (via SVD): tolerates slightly non-orthonormal input such as a
/// rotation assembled from f32 data.
pub fn orthonormalize(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
    let d = (u * vt).determinant().signum();
    u * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * vt
}

/// The rotation nearest to `r` as a unit quaternion. nalgebra's `from_matrix` iterates until it
/// converges, which a non-finite or degenerate matrix never does (a hang found by fuzzing the
/// landmarks reader): the iterations are bounded here. A rotation converges in a handful, so
/// for valid input the result is the same.
pub fn unit_quaternion(r: &Mat3) -> UnitQuaternion<f64> {
    if !r.iter().all(|x| x.is_finite()) {
        return UnitQuaternion::identity();
    }
    UnitQuaternion::from_matrix_eps(r, f64::EPSILON, 100, UnitQuaternion::identity())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rot_strategy() -> impl Strategy<Value = Mat3> {
        (
            -3.0..3.0f64,
            -3.0..3.0f64,
            -3.0..3.0f64,
            0.0..std::f64::consts::PI,
        )
            .prop_filter_map("axis", |(x, y, z, a)| {
                let v = Vec3::new(x, y, z);
                (v.norm() > 1e-3).then(|| axis_angle_to_matrix(&(v.normalize() * a)))
            })
    }

    fn close(a: &Mat3, b: &Mat3, tol: f64) -> bool {
        (a - b).abs().max() < tol
    }

    proptest! {
        #[test]
        fn six_d_round_trip_both_conventions(r in rot_strategy()) {
            for c in [Rot6Convention::Columns, Rot6Convention::Rows] {
                let back = matrix_from_6d(&matrix_to_6d(&r, c), c).unwrap();
                prop_assert!(close(&back, &r, 1e-12));
            }
        }

        #[test]
        fn rows_of_r_are_columns_of_r_transpose(r in rot_strategy()) {
            let rows = matrix_to_6d(&r, Rot6Convention::Rows);
            let cols = matrix_to_6d(&r.transpose(), Rot6Convention::Columns);
            prop_assert_eq!(rows, cols);
        }

        #[test]
        fn any_non_degenerate_6d_decodes_to_a_rotation(v in proptest::array::uniform6(-5.0..5.0f64)) {
            if let Ok(m) = matrix_from_6d(&v, Rot6Convention::Columns) {
                prop_assert!(close(&(m.transpose() * m), &Mat3::identity(), 1e-10));
                prop_assert!((m.determinant() - 1.0).abs() < 1e-10);
            }
        }

        #[test]
        fn six_d_is_scale_invariant_in_each_half(r in rot_strategy(), s1 in 0.1..10.0f64, s2 in 0.1..10.0f64) {
            let v = matrix_to_6d(&r, Rot6Convention::Columns);
            let scaled = [v[0]*s1, v[1]*s1, v[2]*s1, v[3]*s2, v[4]*s2, v[5]*s2];
            prop_assert!(close(&matrix_from_6d(&scaled, Rot6Convention::Columns).unwrap(), &r, 1e-10));
        }

        #[test]
        fn axis_angle_round_trip(r in rot_strategy()) {
            let w = matrix_to_axis_angle(&r);
            prop_assert!(w.norm() <= std::f64::consts::PI + 1e-12);
            prop_assert!(close(&axis_angle_to_matrix(&w), &r, 1e-9));
        }

        #[test]
        fn quaternion_round_trip(r in rot_strategy()) {
            let q = matrix_to_quaternion_wxyz(&r);
            prop_assert!(q[0] >= 0.0);
            prop_assert!(close(&quaternion_wxyz_to_matrix(&q).unwrap(), &r, 1e-12));
        }

        #[test]
        fn geodesic_matches_arccos_form_and_is_symmetric(a in rot_strategy(), b in rot_strategy()) {
            let g = geodesic_angle(&a, &b);
            let arccos = (((a.transpose() * b).trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
            prop_assert!((g - arccos).abs() < 1e-6);
            prop_assert!((g - geodesic_angle(&b, &a)).abs() < 1e-12);
        }

        #[test]
        fn six_d_is_continuous(r in rot_strategy(), w in proptest::array::uniform3(-1.0..1.0f64)) {
            // A small rotation changes the 6D code by at most a proportional amount.
            let d = Vec3::from(w) * 1e-4;
            let r2 = axis_angle_to_matrix(&d) * r;
            let (a, b) = (matrix_to_6d(&r, Rot6Convention::Columns), matrix_to_6d(&r2, Rot6Convention::Columns));
            let diff: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
            prop_assert!(diff <= 2.0 * d.norm() + 1e-12);
        }
    }

    #[test]
    fn degenerate_6d_is_an_error_not_nan() {
        let eps = DEGENERATE_EPS;
        assert_eq!(
            matrix_from_6d(&[0.0; 6], Rot6Convention::Rows),
            Err(GeomError::Degenerate6d { eps })
        );
        assert!(matrix_from_6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0], Rot6Convention::Columns).is_err());
        assert!(
            matrix_from_6d(
                &[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0],
                Rot6Convention::Columns
            )
            .is_err()
        );
    }

    #[test]
    fn axis_angle_near_pi_and_zero() {
        let half_turn = axis_angle_to_matrix(&Vec3::new(0.0, 0.0, std::f64::consts::PI));
        let w = matrix_to_axis_angle(&half_turn);
        assert!((w.norm() - std::f64::consts::PI).abs() < 1e-9);
        assert!(close(&axis_angle_to_matrix(&w), &half_turn, 1e-9));
        assert_eq!(matrix_to_axis_angle(&Mat3::identity()), Vec3::zeros());
    }

    #[test]
    fn geodesic_of_known_rotation() {
        let r = axis_angle_to_matrix(&Vec3::new(0.3, 0.0, 0.0));
        assert!((geodesic_angle(&Mat3::identity(), &r) - 0.3).abs() < 1e-14);
        assert!(geodesic_angle(&r, &r).abs() < 1e-12);
    }

    #[test]
    fn orthonormalize_fixes_perturbed_rotation() {
        let r = axis_angle_to_matrix(&Vec3::new(0.2, -0.5, 0.9));
        let noisy = r + Mat3::from_element(1e-4);
        let o = orthonormalize(&noisy);
        assert!(close(&(o.transpose() * o), &Mat3::identity(), 1e-12));
        assert!(close(&o, &r, 1e-3));
    }
}
