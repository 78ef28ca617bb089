//! The report for data without ground truth (your own video, landmarks or clips): no accuracy
//! metric can be computed, so the metrics node says so and reports, per method, what the run
//! produced — hand-frames output and how many of them the estimator observed (the rest are
//! bridged gaps) and the wrists' mean acceleration (jitter: what the smoother removes) — and
//! the mean predicted quality per channel on observed frames.

use crate::eval::Prediction;
use serde::{Deserialize, Serialize};
use stablehand_nets::clip::WorldClip;
use std::fmt::Write as _;

/// One method's output on one clip (or summed over clips).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// Hand-frames in the clip (frames × 2).
    pub hand_frames: usize,
    /// Hand-frames the method output.
    pub output: usize,
    /// Of those, the ones the estimator observed.
    pub observed: usize,
    /// Hand-frames with valid ground truth (0 on data without it).
    pub with_gt: usize,
    /// Σ ‖p_{t+1} − 2 p_t + p_{t−1}‖ · fps² over the wrists' output triples (m/s²), and their count.
    pub accel_sum: f64,
    pub accel_n: usize,
}

impl Motion {
    pub fn new(clip: &WorldClip, pred: &Prediction, fps: f64) -> Self {
        let mut m = Self {
            hand_frames: 2 * clip.frames(),
            ..Self::default()
        };
        for h in 0..2 {
            for (t, p) in pred.iter().enumerate() {
                if p[h].is_some() {
                    m.output += 1;
                    m.observed += usize::from(clip.detected.get(t).is_some_and(|d| d[h]));
                }
                m.with_gt += usize::from(clip.gt_valid.get(t).is_some_and(|v| v[h]));
            }
            for w in pred.windows(3) {
                if let (Some(a), Some(b), Some(c)) = (w[0][h], w[1][h], w[2][h]) {
                    let acc = c.wrist() - 2.0 * b.wrist() + a.wrist();
                    m.accel_sum += acc.norm() * fps * fps;
                    m.accel_n += 1;
                }
            }
        }
        m
    }

    pub fn add(&mut self, o: &Motion) {
        self.hand_frames += o.hand_frames;
        self.output += o.output;
        self.observed += o.observed;
        self.with_gt += o.with_gt;
        self.accel_sum += o.accel_sum;
        self.accel_n += o.accel_n;
    }

    /// The wrists' mean acceleration, m/s².
    pub fn accel(&self) -> Option<f64> {
        (self.accel_n > 0).then(|| self.accel_sum / self.accel_n as f64)
    }
}

/// Mean predicted quality per channel [LW, LF, RW, RF] on observed frames: sums and counts.
pub type QualitySums = [(f64, usize); 4];

/// `report.md` for data without ground truth.
pub fn markdown(
    title: &str,
    note: &str,
    methods: &[(String, Motion)],
    quality: Option<&QualitySums>,
) -> String {
    let mut s = format!(
        "# {title}\n\n{note}\n\n**No ground truth in these clips**: no accuracy metric can be \
         computed (PA-, W-, WA-MPJPE and AccEr need it). What the run produced, per method \
         (hand-frames: frames × 2 hands; observed: the estimator saw the hand, the rest are gaps \
         the method bridged; mean wrist acceleration: the jitter left in the output):\n\n\
         | method | hand-frames output | of the clips' | observed | bridged | mean wrist acceleration (m/s²) |\n\
         |---|---:|---:|---:|---:|---:|\n"
    );
    for (name, m) in methods {
        let pct = |n: usize| 100.0 * n as f64 / m.hand_frames.max(1) as f64;
        let _ = writeln!(
            s,
            "| {name} | {} | {:.0} % | {} | {} | {} |",
            m.output,
            pct(m.output),
            m.observed,
            m.output - m.observed,
            m.accel().map_or("—".into(), |a| format!("{a:.2}"))
        );
    }
    if let Some(q) = quality {
        let _ = writeln!(
            s,
            "\nMean predicted quality q̂ on observed frames (1: trusted as observed, 0: \
             regenerated): left wrist {}, left fingers {}, right wrist {}, right fingers {}.",
            mean(q[0]),
            mean(q[1]),
            mean(q[2]),
            mean(q[3])
        );
    }
    s.push_str(
        "\n[trajectory.svg](trajectory.svg) ([PNG](trajectory.png)): the first clip's left wrist, top-down in the world's x and y as the \
         source gives them (with no camera track, the camera is the world: x right, y down).\n",
    );
    s
}

fn mean((sum, n): (f64, usize)) -> String {
    if n == 0 {
        "—".into()
    } else {
        format!("{:.2}", sum / n as f64)
    }
}

/// `metrics.json` for data without ground truth.
pub fn json(
    note: &str,
    methods: &[(String, Motion)],
    quality: Option<&QualitySums>,
) -> serde_json::Value {
    let m: serde_json::Map<String, serde_json::Value> = methods
        .iter()
        .map(|(n, m)| {
            let v = serde_json::json!({
                "hand_frames_output": m.output,
                "hand_frames": m.hand_frames,
                "observed": m.observed,
                "bridged": m.output - m.observed,
                "mean_wrist_accel_m_s2": m.accel(),
            });
            (n.clone(), v)
        })
        .collect();
    let q = quality.map(|q| {
        let names = ["left_wrist", "left_fingers", "right_wrist", "right_fingers"];
        let v: serde_json::Map<String, serde_json::Value> = names
            .iter()
            .zip(q)
            .map(|(n, (sum, k))| {
                let mean = (*k > 0).then(|| sum / *k as f64);
                (n.to_string(), serde_json::json!(mean))
            })
            .collect();
        v
    });
    serde_json::json!({
        "note": note,
        "ground_truth": false,
        "methods": m,
        "mean_quality_observed": q,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::camera::CameraPose;
    use stablehand_geometry::rotation::axis_angle_to_matrix;
    use stablehand_geometry::{HandState, Vec3};

    #[test]
    fn output_observed_and_acceleration_are_counted_per_hand() {
        let at = |x: f64| {
            HandState::new(
                &Vec3::new(x, 0.0, 0.5),
                &axis_angle_to_matrix(&Vec3::zeros()),
                &[0.0; 45],
            )
        };
        let t = 5;
        // Left: x = t² mm (acceleration 2 mm/frame² = 1.8 m/s² at 30 fps), observed but frame 2;
        // right: never output.
        let pred: Prediction = (0..t)
            .map(|f| [Some(at(0.001 * (f * f) as f64)), None])
            .collect();
        let clip = WorldClip {
            id: "c".into(),
            obs: vec![[at(0.0), at(0.0)]; t],
            detected: (0..t).map(|f| [f != 2, false]).collect(),
            camera: vec![CameraPose::IDENTITY; t],
            gt: vec![[at(0.0), at(0.0)]; t],
            gt_valid: vec![[false, false]; t],
            features: Default::default(),
            first_frame: 0,
            true_camera: None,
        };
        let m = Motion::new(&clip, &pred, 30.0);
        assert_eq!(
            (m.hand_frames, m.output, m.observed, m.with_gt),
            (10, 5, 4, 0)
        );
        assert_eq!(m.accel_n, 3);
        assert!((m.accel().unwrap() - 0.002 * 900.0).abs() < 1e-9);
        let md = markdown("t", "n", &[("x".into(), m)], None);
        assert!(
            md.contains("No ground truth") && md.contains("| x | 5 | 50 % | 4 | 1 | 1.80 |"),
            "{md}"
        );
    }
}
