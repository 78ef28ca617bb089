//! Similarity transforms and the Umeyama least-squares fit (metrics.md §1.4).

use crate::{Mat3, Vec3};

/// x ↦ s·R·x + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Sim3 {
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: Mat3::identity(),
            translation: Vec3::zeros(),
        }
    }

    pub fn apply(&self, x: &Vec3) -> Vec3 {
        self.rotation * x * self.scale + self.translation
    }
}

/// Whether the fit may scale (Sim(3)) or must stay rigid (SE(3), s = 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fit {
    Similarity,
    Rigid,
}

/// Umeyama (1991) fit of `source → target` minimising Σ‖yᵢ − (s R xᵢ + t)‖² (metrics.md §1.4).
///
/// C = (1/N) Σ (yᵢ − μ_y)(xᵢ − μ_x)ᵀ = U D Vᵀ; S = diag(1, 1, −1) when det(U)·det(V) < 0 (the
/// reflection fix); R = U S Vᵀ; s = tr(D S)/σ_x²; t = μ_y − s R μ_x. Always fit prediction →
/// GT: the fit is not symmetric.
///
/// Returns `None` when the problem is degenerate — fewer than 3 points, mismatched lengths,
/// σ_x² = 0, all points collinear (rank(C) < 2), or non-finite input — so callers can mark a
/// metric undefined instead of propagating NaN.
pub fn umeyama(source: &[Vec3], target: &[Vec3], fit: Fit) -> Option<Sim3> {
    let n = source.len();
    if n < 3 || n != target.len() {
        return None;
    }
    let inv_n = 1.0 / n as f64;
    let mu_x = source.iter().sum::<Vec3>() * inv_n;
    let mu_y = target.iter().sum::<Vec3>() * inv_n;
    let mut cov = Mat3::zeros();
    let mut var_x = 0.0;
    for (x, y) in source.iter().zip(target) {
        let (dx, dy) = (x - mu_x, y - mu_y);
        cov += dy * dx.transpose();
        var_x += dx.norm_squared();
    }
    cov *= inv_n;
    var_x *= inv_n;
    if var_x.is_nan() || var_x <= 1e-18 || !cov.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = svd.singular_values;
    // Collinear sources (or targets) leave the rotation about their common line undetermined.
    if d[1] <= 1e-12 * d[0].max(1e-300) {
        return None;
    }
    let mut s_diag = Vec3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s_diag[2] = -1.0;
    }
    let rotation = u * Mat3::from_diagonal(&s_diag) * v_t;
    let scale = match fit {
        Fit::Similarity => d.component_mul(&s_diag).sum() / var_x,
        Fit::Rigid => 1.0,
    };
    let translation = mu_y - rotation * mu_x * scale;
    Some(Sim3 {
        scale,
        rotation,
        translation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;
    use proptest::prelude::*;

    fn cloud(seed: u64, n: usize) -> Vec<Vec3> {
        // Small deterministic LCG; the test only needs a spread-out, non-collinear set.
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut next = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        (0..n).map(|_| Vec3::new(next(), next(), next())).collect()
    }

    proptest! {
        #[test]
        fn recovers_a_known_similarity(
            seed in 0u64..1000,
            w in proptest::array::uniform3(-2.0..2.0f64),
            s in 0.2..5.0f64,
            t in proptest::array::uniform3(-3.0..3.0f64),
        ) {
            let truth = Sim3 { scale: s, rotation: axis_angle_to_matrix(&Vec3::from(w)), translation: Vec3::from(t) };
            let x = cloud(seed, 16);
            let y: Vec<Vec3> = x.iter().map(|p| truth.apply(p)).collect();
            let fit = umeyama(&x, &y, Fit::Similarity).unwrap();
            prop_assert!((fit.scale - s).abs() < 1e-9 * s.max(1.0));
            prop_assert!((fit.rotation - truth.rotation).abs().max() < 1e-9);
            prop_assert!((fit.translation - truth.translation).norm() < 1e-8);
            prop_assert!((fit.rotation.determinant() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn reflection_is_never_returned() {
        // Target is a mirror image of the source: the best *rotation* is still proper.
        let x = cloud(7, 20);
        let y: Vec<Vec3> = x.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        let fit = umeyama(&x, &y, Fit::Similarity).unwrap();
        assert!((fit.rotation.determinant() - 1.0).abs() < 1e-12);
        // And the residual is worse than zero, as a reflection cannot be matched.
        let res: f64 = x
            .iter()
            .zip(&y)
            .map(|(a, b)| (fit.apply(a) - b).norm())
            .sum();
        assert!(res > 1e-3);
    }

    #[test]
    fn rigid_fit_keeps_unit_scale() {
        let x = cloud(3, 10);
        let y: Vec<Vec3> = x.iter().map(|p| p * 2.0).collect();
        assert_eq!(umeyama(&x, &y, Fit::Rigid).unwrap().scale, 1.0);
        assert!((umeyama(&x, &y, Fit::Similarity).unwrap().scale - 2.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_inputs_are_none() {
        let p = Vec3::new(1.0, 2.0, 3.0);
        assert!(umeyama(&[p, p], &[p, p], Fit::Similarity).is_none());
        assert!(umeyama(&[p; 5], &[p; 5], Fit::Similarity).is_none());
        let line: Vec<Vec3> = (0..5).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(umeyama(&line, &line, Fit::Similarity).is_none());
        let mut bad = cloud(1, 4);
        bad[0].x = f64::NAN;
        assert!(umeyama(&bad, &cloud(2, 4), Fit::Similarity).is_none());
    }
}
