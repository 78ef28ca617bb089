//! Hand landmarks from any upstream estimator, as JSON: per frame, per detected hand, 21
//! camera-frame 3D keypoints (metres, OpenPose/MediaPipe order: wrist, thumb 1–4, index 1–4,
//! middle, ring, pinky), the handedness and a score. Each hand's track is fitted with the open
//! skeleton ([`fit_open_skeleton`]) into camera-frame proposals, with the score as confidence:
//! a clip of observations the rest of the graph takes as it takes WiLoR's.
//!
//! ```json
//! {"fps": 30,
//!  "camera": [[r00, r10, r20, r01, r11, r21, cx, cy, cz], …],   // optional: camera-to-world per frame
//!  "frames": [{"hands": [{"handedness": "left", "score": 0.93,
//!                         "keypoints": [[x, y, z], … 21]}]}, …]}
//! ```
//! Without `camera` the camera is the world (identity at the origin).

use crate::{ClipFile, DataError};
use stablehand_geometry::fit::fit_open_skeleton;
use stablehand_geometry::skeleton::{NUM_JOINTS, NUM_KEYPOINTS, OPENPOSE_FROM_MANO, Side};
use stablehand_geometry::state::HAND_DIM;
use stablehand_geometry::state::{STATE_DIM, join_hands};
use stablehand_geometry::{CameraPose, HandState, Intrinsics, Mat3, Vec3};
use std::path::Path;

/// Fields a file may carry that this reader does not use (a `bbox`, a tracker's id): kept to
/// be named in one warning, never an error.
pub type Extra = std::collections::BTreeMap<String, serde_json::Value>;

/// One take of landmarks: the file's content, or what the `fit` node gathers from the
/// `landmarks` stream.
#[derive(Clone, Debug, serde::Deserialize)]
pub struct Landmarks {
    pub fps: f64,
    /// Camera-to-world per frame, [R columns 0–1, centre]; `None`: the camera is the world.
    #[serde(default)]
    pub camera: Option<Vec<[f64; 9]>>,
    /// The camera's pinhole (pixels: fx, fy, cx, cy, width, height); `None`:
    /// [`DEFAULT_INTRINSICS`].
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    pub frames: Vec<FrameHands>,
    #[serde(flatten)]
    pub extra: Extra,
}

/// The pinhole a file without `intrinsics` is given (a 640 × 480 image, fx = fy = 600): the
/// clip's in-view flags and the quality cues use it; the landmarks themselves are metric.
pub const DEFAULT_INTRINSICS: Intrinsics = Intrinsics {
    fx: 600.0,
    fy: 600.0,
    cx: 320.0,
    cy: 240.0,
    width: 640.0,
    height: 480.0,
};

#[derive(Clone, Debug, serde::Deserialize)]
pub struct FrameHands {
    pub hands: Vec<Hand>,
    #[serde(flatten)]
    pub extra: Extra,
}

#[derive(Clone, Debug, serde::Deserialize)]
pub struct Hand {
    /// `left` or `right` (any case).
    pub handedness: String,
    pub score: f64,
    /// 21 keypoints, OpenPose/MediaPipe order, metres, camera frame.
    pub keypoints: Vec<[f64; 3]>,
    #[serde(flatten)]
    pub extra: Extra,
}

impl Landmarks {
    /// The names of the fields this reader ignored, once each (top level, frame, hand).
    pub fn ignored_fields(&self) -> Vec<String> {
        let mut names: std::collections::BTreeSet<String> = self.extra.keys().cloned().collect();
        for f in &self.frames {
            names.extend(f.extra.keys().map(|k| format!("frames[].{k}")));
            for h in &f.hands {
                names.extend(h.extra.keys().map(|k| format!("frames[].hands[].{k}")));
            }
        }
        names.into_iter().collect()
    }
}

/// Read one landmarks file into a clip of observations (no GT).
pub fn read_landmarks(path: &Path) -> Result<ClipFile, DataError> {
    let text = crate::read_text(path)?;
    parse_landmarks(&text, &path.display().to_string())
}

/// Parse the text of a landmarks file (`name`: its path, which errors name and whose stem is
/// the clip id).
pub fn parse_landmarks(text: &str, name: &str) -> Result<ClipFile, DataError> {
    let bad = |why: String| DataError::Format {
        file: name.to_string(),
        why,
    };
    let f: Landmarks =
        serde_json::from_str(text).map_err(|e| bad(format!("not a landmarks file: {e}")))?;
    let ignored = f.ignored_fields();
    if !ignored.is_empty() {
        eprintln!(
            "{name}: ignoring field(s) this reader does not use: {}",
            ignored.join(", ")
        );
    }
    let clip_id = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    fit_landmarks(&f, &clip_id, name)
}

/// Fit the open skeleton to each hand's track of `f` (`name`: what errors name): a clip of
/// camera-frame proposals with the scores as confidence (no GT).
pub fn fit_landmarks(f: &Landmarks, clip_id: &str, name: &str) -> Result<ClipFile, DataError> {
    let bad = |why: String| DataError::Format {
        file: name.to_string(),
        why,
    };
    if !(f.fps.is_finite() && f.fps > 0.0) {
        return Err(bad(format!("fps {} is not positive", f.fps)));
    }
    let t = f.frames.len();
    if t == 0 {
        return Err(bad("no frames".into()));
    }
    if let Some(c) = &f.camera
        && c.len() != t
    {
        return Err(bad(format!("{} camera poses for {t} frames", c.len())));
    }
    // MANO joint j sits at OpenPose position `from[j]`.
    let from: [usize; NUM_JOINTS] =
        std::array::from_fn(|j| OPENPOSE_FROM_MANO.iter().position(|&m| m == j).unwrap_or(0));
    let mut tracks: [Vec<(usize, [Vec3; NUM_JOINTS], f64)>; 2] = [vec![], vec![]];
    for (i, frame) in f.frames.iter().enumerate() {
        for hand in &frame.hands {
            let h = match hand.handedness.to_ascii_lowercase().as_str() {
                "left" => 0,
                "right" => 1,
                _ => {
                    return Err(bad(format!(
                        "frame {i}: handedness {:?} (left or right)",
                        hand.handedness
                    )));
                }
            };
            if hand.keypoints.len() != NUM_KEYPOINTS {
                return Err(bad(format!(
                    "frame {i}, {} hand: {} keypoints, expected {NUM_KEYPOINTS}",
                    hand.handedness,
                    hand.keypoints.len()
                )));
            }
            if hand.keypoints.iter().flatten().any(|v| !v.is_finite())
                || !(0.0..=1.0).contains(&hand.score)
            {
                return Err(bad(format!(
                    "frame {i}, {} hand: non-finite keypoints or a score outside [0, 1]",
                    hand.handedness
                )));
            }
            let reach = crate::clip_file::MAX_REACH_M;
            if let Some(p) = hand
                .keypoints
                .iter()
                .find(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() > reach)
            {
                return Err(bad(format!(
                    "frame {i}, {} hand: a keypoint at {p:?}, more than {reach} m from the camera \
                     (keypoints are metres in the camera frame)",
                    hand.handedness
                )));
            }
            if tracks[h].last().is_some_and(|(f, _, _)| *f == i) {
                return Err(bad(format!("frame {i}: two {} hands", hand.handedness)));
            }
            let k = &hand.keypoints;
            let joints: [Vec3; NUM_JOINTS] =
                std::array::from_fn(|j| Vec3::new(k[from[j]][0], k[from[j]][1], k[from[j]][2]));
            // Coincident keypoints have no bone direction to fit.
            if (1..NUM_JOINTS).any(|j| {
                let p = stablehand_geometry::skeleton::PARENTS[j] as usize;
                (joints[j] - joints[p]).norm() < 1e-6
            }) {
                return Err(bad(format!(
                    "frame {i}, {} hand: two joints at the same point (a bone shorter than 1 µm)",
                    hand.handedness
                )));
            }
            tracks[h].push((i, joints, hand.score));
        }
    }
    let mut obs = vec![[HandState([0.0; HAND_DIM]); 2]; t];
    let mut detected = vec![[false; 2]; t];
    let mut confidence = vec![[0.0; 2]; t];
    for (h, side) in Side::BOTH.into_iter().enumerate() {
        let joints: Vec<[Vec3; NUM_JOINTS]> = tracks[h].iter().map(|(_, j, _)| *j).collect();
        let fit = fit_open_skeleton(side, &joints);
        for ((i, _, score), state) in tracks[h].iter().zip(fit.states) {
            obs[*i][h] = state;
            detected[*i][h] = true;
            confidence[*i][h] = *score;
        }
    }
    let identity = CameraPose {
        rotation: Mat3::identity(),
        centre: Vec3::zeros(),
    }
    .to_features();
    let cams = match &f.camera {
        Some(c) => {
            for (i, g) in c.iter().enumerate() {
                CameraPose::from_features(g)
                    .map_err(|e| bad(format!("camera at frame {i}: {e}")))?;
            }
            c.clone()
        }
        None => vec![identity; t],
    };
    let mut clip = ClipFile::ground_truth(
        clip_id.to_string(),
        f.fps,
        vec![[0.0; STATE_DIM]; t],
        vec![[false; 2]; t],
        cams,
        f.intrinsics.unwrap_or(DEFAULT_INTRINSICS),
    );
    clip.obs_cam = obs.iter().map(|o| join_hands(&o[0], &o[1])).collect();
    clip.detected = detected;
    clip.confidence = confidence;
    Ok(clip)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stablehand_geometry::kinematics::{HandModel, HandPose};
    use stablehand_geometry::rotation::axis_angle_to_matrix;
    use stablehand_geometry::skeleton::OpenSkeleton;

    /// Keypoints the open skeleton makes are fitted back to the same joints.
    #[test]
    fn landmarks_of_a_posed_skeleton_come_back_as_its_joints() {
        let mut pose = HandPose::rest();
        pose.wrist = Vec3::new(0.05, -0.1, 0.45);
        pose.rotation = axis_angle_to_matrix(&Vec3::new(0.3, 1.0, -0.4));
        for k in 0..45 {
            pose.theta[k] = 0.02 * (k % 7) as f64;
        }
        let kp = OpenSkeleton.forward(Side::Right, &[], &pose).keypoints; // MANO order
        let openpose: Vec<[f64; 3]> = (0..NUM_KEYPOINTS)
            .map(|i| {
                let p = kp[OPENPOSE_FROM_MANO[i]];
                [p.x, p.y, p.z]
            })
            .collect();
        let json = serde_json::json!({
            "fps": 30,
            "frames": [{"hands": [{"handedness": "Right", "score": 0.8, "keypoints": openpose}]},
                       {"hands": []}]
        });
        let dir = std::env::temp_dir().join(format!("sh-landmarks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("take.json");
        std::fs::write(&path, json.to_string()).unwrap();
        let c = read_landmarks(&path).unwrap();
        assert_eq!(c.detected, vec![[false, true], [false, false]]);
        assert_eq!(c.confidence[0], [0.0, 0.8]);
        let mut s = [0.0; HAND_DIM];
        s.copy_from_slice(&c.obs_cam[0][HAND_DIM..]);
        let fitted = HandPose::from_state(&HandState(s)).unwrap();
        let back = OpenSkeleton.forward(Side::Right, &[], &fitted).keypoints;
        for j in 0..NUM_JOINTS {
            assert!((back[j] - kp[j]).norm() < 1e-9, "joint {j}");
        }
        // Without `intrinsics` the clip gets the documented default pinhole.
        assert_eq!(c.intrinsics, DEFAULT_INTRINSICS);
        // Extra fields (a box, an id) are ignored and named; `intrinsics` is read.
        let mut extra = json.clone();
        extra["tracker"] = "x".into();
        extra["intrinsics"] = serde_json::json!({"fx": 500, "fy": 510, "cx": 240, "cy": 250, "width": 480, "height": 500});
        extra["frames"][0]["hands"][0]["bbox"] = serde_json::json!([0, 0, 10, 10]);
        let f: Landmarks = serde_json::from_value(extra.clone()).unwrap();
        assert_eq!(f.ignored_fields(), ["frames[].hands[].bbox", "tracker"]);
        std::fs::write(&path, extra.to_string()).unwrap();
        let c = read_landmarks(&path).unwrap();
        assert_eq!(
            (c.intrinsics.fx, c.intrinsics.fy, c.intrinsics.height),
            (500.0, 510.0, 500.0)
        );
        assert_eq!(c.detected, vec![[false, true], [false, false]]);
        // Issue 32: a keypoint a kilometre away (or at 1e30 m) is refused, naming the frame.
        let mut far = json.clone();
        far["frames"][0]["hands"][0]["keypoints"][3] = serde_json::json!([0.0, 0.0, 1e30]);
        std::fs::write(&path, far.to_string()).unwrap();
        let e = read_landmarks(&path).unwrap_err().to_string();
        assert!(
            e.contains("frame 0") && e.contains("from the camera"),
            "{e}"
        );
        let bad = json.to_string().replace("Right", "Middle");
        std::fs::write(&path, bad).unwrap();
        let e = read_landmarks(&path).unwrap_err().to_string();
        assert!(e.contains("Middle"), "{e}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
