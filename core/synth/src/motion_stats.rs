//! Statistics of hand motion itself (not of its observations), to compare a corpus's ground truth
//! with real motion: how fast wrists and fingers move, how far fingers bend, and how coupled the
//! finger joints are (grasp synergies: real hands put most of their articulation variance in a
//! few principal components; Santello et al., J. Neurosci. 1998).

use stablehand_geometry::HandState;
use stablehand_quality::percentile;

/// One clip's ground truth: per frame both hands' state and whether it is valid.
pub type Track = (Vec<[HandState; 2]>, Vec<[bool; 2]>);

/// Motion statistics of a set of ground-truth tracks, both hands pooled.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct MotionStats {
    /// Hand-frames counted (valid frames of either hand).
    pub frames: usize,
    /// Wrist speed p50, p95 (m/s), between consecutive valid frames.
    pub wrist_speed_m_s: [f64; 2],
    /// Mean finger-joint angular speed p50, p95 (rad/s): ‖Δθ_j‖·fps averaged over the 15 joints.
    pub finger_speed_rad_s: [f64; 2],
    /// Finger-joint bend ‖θ_j‖ p50, p95 (rad), over every joint and frame.
    pub finger_bend_rad: [f64; 2],
    /// Fraction of the 45-d articulation variance in the first one and the first two principal
    /// components.
    pub synergy_pc1: f64,
    pub synergy_pc2: f64,
    /// Mean correlation, over the five fingers, of the bends of each finger's second and third
    /// joints (PIP–DIP coupling in real hands).
    pub distal_coupling: f64,
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa * sbb).sqrt().max(f64::MIN_POSITIVE)
}

/// ‖θ_j‖ of finger joint j (0..15) of a 45-d articulation.
fn joint_angle(theta: &[f64; 45], j: usize) -> f64 {
    theta[3 * j..3 * j + 3]
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
}

impl MotionStats {
    /// Statistics of `tracks` at `fps`. Empty input gives NaN statistics and 0 frames.
    pub fn compute(tracks: &[Track], fps: f64) -> Self {
        let (mut wrist, mut finger, mut bend) = (vec![], vec![], vec![]);
        let mut thetas: Vec<[f64; 45]> = vec![];
        for (states, valid) in tracks {
            for h in 0..2 {
                for t in 0..states.len() {
                    if !valid[t][h] {
                        continue;
                    }
                    let theta = states[t][h].theta();
                    thetas.push(theta);
                    bend.extend((0..15).map(|j| joint_angle(&theta, j)));
                    if t > 0 && valid[t - 1][h] {
                        let prev = &states[t - 1][h];
                        wrist.push((states[t][h].wrist() - prev.wrist()).norm() * fps);
                        let before = prev.theta();
                        let step: [f64; 45] = std::array::from_fn(|k| theta[k] - before[k]);
                        let mean = (0..15).map(|j| joint_angle(&step, j)).sum::<f64>() / 15.0;
                        finger.push(mean * fps);
                    }
                }
            }
        }
        let p = |v: &[f64]| [50.0, 95.0].map(|q| percentile(v, q).unwrap_or(f64::NAN));
        let (pc1, pc2) = synergies(&thetas);
        // MANO order: each finger's joints are consecutive triples (index, middle, pinky, ring, thumb).
        let coupling = (0..5)
            .map(|f| {
                let b =
                    |j: usize| -> Vec<f64> { thetas.iter().map(|th| joint_angle(th, j)).collect() };
                pearson(&b(3 * f + 1), &b(3 * f + 2))
            })
            .sum::<f64>()
            / 5.0;
        MotionStats {
            frames: thetas.len(),
            wrist_speed_m_s: p(&wrist),
            finger_speed_rad_s: p(&finger),
            finger_bend_rad: p(&bend),
            synergy_pc1: pc1,
            synergy_pc2: pc2,
            distal_coupling: coupling,
        }
    }
}

/// Fractions of the variance of `x` (rows are samples) in its first and first two principal
/// components; NaN with fewer than two samples or no variance.
fn synergies(x: &[[f64; 45]]) -> (f64, f64) {
    let n = x.len();
    if n < 2 {
        return (f64::NAN, f64::NAN);
    }
    let mean: [f64; 45] = std::array::from_fn(|k| x.iter().map(|r| r[k]).sum::<f64>() / n as f64);
    let mut cov = nalgebra::DMatrix::<f64>::zeros(45, 45);
    for r in x {
        let d = nalgebra::DVector::from_iterator(45, r.iter().zip(&mean).map(|(a, m)| a - m));
        cov += &d * d.transpose();
    }
    let mut ev: Vec<f64> = cov
        .symmetric_eigenvalues()
        .iter()
        .map(|v| v.max(0.0))
        .collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    let total: f64 = ev.iter().sum();
    if total <= 0.0 {
        return (f64::NAN, f64::NAN);
    }
    (ev[0] / total, (ev[0] + ev[1]) / total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::{Mat3, Vec3};

    fn hand(x: f64, theta: [f64; 45]) -> HandState {
        HandState::new(&Vec3::new(x, 0.0, 0.0), &Mat3::identity(), &theta)
    }

    #[test]
    fn one_synergy_moving_at_a_known_speed_is_measured_as_such() {
        // Every joint bends about its x axis by the same a(t) = 0.3 + 0.2 sin t: one principal
        // component, fully coupled joints; the wrist moves at 0.5 m/s.
        let fps = 30.0;
        let states: Vec<[HandState; 2]> = (0..300)
            .map(|t| {
                let a = 0.3 + 0.2 * (t as f64 / fps).sin();
                let theta = std::array::from_fn(|k| if k % 3 == 0 { a } else { 0.0 });
                [hand(0.5 * t as f64 / fps, theta), hand(0.0, theta)]
            })
            .collect();
        let mut valid = vec![[true, false]; 300];
        valid[100] = [false, false];
        let s = MotionStats::compute(&[(states, valid)], fps);
        assert_eq!(s.frames, 299);
        assert!(
            (s.wrist_speed_m_s[0] - 0.5).abs() < 1e-9 && (s.wrist_speed_m_s[1] - 0.5).abs() < 1e-9
        );
        assert!((s.synergy_pc1 - 1.0).abs() < 1e-9, "{s:?}");
        assert!((s.distal_coupling - 1.0).abs() < 1e-9, "{s:?}");
        // |da/dt| = 0.2 |cos t| ≤ 0.2 rad/s; its median over a uniform phase is 0.2·cos(π/4).
        assert!(
            s.finger_speed_rad_s[1] <= 0.2 + 1e-6
                && (s.finger_speed_rad_s[0] - 0.2 * std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01,
            "{s:?}"
        );
        assert!(s.finger_bend_rad[1] <= 0.5 + 1e-9);
    }

    #[test]
    fn independent_joints_spread_their_variance() {
        let mut rng = stablehand_rng::Rng::new(3);
        let states: Vec<[HandState; 2]> = (0..2000)
            .map(|_| {
                let theta = std::array::from_fn(|_| 0.3 * rng.normal());
                [hand(0.0, theta), hand(0.0, theta)]
            })
            .collect();
        let s = MotionStats::compute(&[(states, vec![[true, true]; 2000])], 30.0);
        // 45 independent channels of equal variance: ~1/45 each, well under a synergy's share.
        assert!(s.synergy_pc2 < 0.15, "{s:?}");
        assert!(s.distal_coupling.abs() < 0.1, "{s:?}");
    }
}
