//! Biovision hierarchy (`.bvh`, optionally gzipped) motion capture: the joint tree with offsets and
//! channels, the frames, and world joint positions by forward kinematics. Each joint's local
//! transform is T(offset) · T(position channels) · R(rotation channels), the rotation being the
//! product of the axis rotations in the order the file declares them (`Yrotation Xrotation
//! Zrotation` → R_y·R_x·R_z), angles in degrees. Positions are in the file's units and frame;
//! [`Bvh::positions`] converts (a scale, and an optional z flip for left-handed sources such as
//! Unity's).
//!
//! Our own: BVH is a small text format; one file holds its parser together with the forward
//! kinematics and the unit and handedness handling the mocap source needs.

use crate::{ClipFile, DataError};
use stablehand_geometry::fit::{Fit, fit_open_skeleton};
use stablehand_geometry::skeleton::{NUM_JOINTS, Side};
use stablehand_geometry::state::join_hands;
use stablehand_geometry::{CameraPose, Intrinsics, Mat3, Vec3};
use std::io::Read;
use std::path::Path;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index of the parent joint (`None` for the root).
    pub parent: Option<usize>,
    pub offset: Vec3,
    pub channels: Vec<Channel>,
    /// Where this joint's channels start in a frame's values.
    pub first_channel: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    pub joints: Vec<Joint>,
    pub frame_time: f64,
    /// One row of channel values per frame.
    pub frames: Vec<Vec<f64>>,
}

/// Unit conversion and handedness of a BVH source.
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    /// Metres per file unit (ManipNet: decimetres, 0.1).
    pub scale: f64,
    /// Negate z (a left-handed source, e.g. Unity, into a right-handed frame).
    pub flip_z: bool,
}

const MAX_JOINTS: usize = 1024;
const MAX_VALUES: usize = 1 << 28;

impl Bvh {
    /// Read a `.bvh` or `.bvh.gz` file.
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let raw = crate::read_file(path)?;
        let name = path.display().to_string();
        let text = if raw.starts_with(&[0x1f, 0x8b]) {
            let mut s = String::new();
            flate2::read::GzDecoder::new(&raw[..])
                .take(1 << 31)
                .read_to_string(&mut s)
                .map_err(|e| DataError::Format {
                    file: name.clone(),
                    why: format!("not a readable gzip of a text file: {e}"),
                })?;
            s
        } else {
            String::from_utf8(raw).map_err(|_| DataError::Format {
                file: name.clone(),
                why: "not UTF-8 text".into(),
            })?
        };
        Self::parse(&text).map_err(|why| DataError::Format { file: name, why })
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let mut tokens = text.split_whitespace().peekable();
        let mut next = |what: &str| {
            tokens
                .next()
                .ok_or(format!("unexpected end of file: expected {what}"))
        };
        if next("HIERARCHY")? != "HIERARCHY" {
            return Err("expected HIERARCHY at the start".into());
        }
        let mut joints: Vec<Joint> = Vec::new();
        let mut stack: Vec<Option<usize>> = Vec::new(); // open joints (None: an End Site)
        let mut channels = 0usize;
        let mut pending: Option<(String, bool)> = None; // (name, is_end_site)
        loop {
            let tok = next("a joint, `}` or MOTION")?;
            match tok {
                "ROOT" | "JOINT" => {
                    if tok == "ROOT" && !joints.is_empty() {
                        return Err(
                            "more than one ROOT (only one skeleton per file is supported)".into(),
                        );
                    }
                    pending = Some((next("a joint name")?.to_string(), false));
                }
                "End" => {
                    next("Site")?;
                    pending = Some((String::new(), true));
                }
                "{" => {
                    let Some((name, end)) = pending.take() else {
                        return Err("`{` without a joint".into());
                    };
                    if end {
                        stack.push(None);
                        continue;
                    }
                    if joints.len() >= MAX_JOINTS {
                        return Err(format!("more than {MAX_JOINTS} joints"));
                    }
                    let parent = stack.iter().rev().flatten().next().copied();
                    if parent.is_none() && !joints.is_empty() {
                        return Err(format!("joint {name} outside the root"));
                    }
                    joints.push(Joint {
                        name,
                        parent,
                        offset: Vec3::zeros(),
                        channels: vec![],
                        first_channel: channels,
                    });
                    stack.push(Some(joints.len() - 1));
                }
                "}" => {
                    if stack.pop().is_none() {
                        return Err("unbalanced `}`".into());
                    }
                }
                "OFFSET" => {
                    let mut v = [0.0; 3];
                    for x in &mut v {
                        *x = number(next("an offset")?)?;
                    }
                    if let Some(Some(j)) = stack.last() {
                        joints[*j].offset = Vec3::new(v[0], v[1], v[2]);
                    }
                }
                "CHANNELS" => {
                    let Some(Some(j)) = stack.last().copied() else {
                        return Err("CHANNELS outside a joint".into());
                    };
                    let n: usize = next("a channel count")?
                        .parse()
                        .map_err(|_| "CHANNELS count is not a number".to_string())?;
                    if n > 6 {
                        return Err(format!(
                            "joint {}: {n} channels (at most 6)",
                            joints[j].name
                        ));
                    }
                    let mut list = Vec::with_capacity(n);
                    for _ in 0..n {
                        list.push(match next("a channel name")? {
                            "Xposition" => Channel::Xposition,
                            "Yposition" => Channel::Yposition,
                            "Zposition" => Channel::Zposition,
                            "Xrotation" => Channel::Xrotation,
                            "Yrotation" => Channel::Yrotation,
                            "Zrotation" => Channel::Zrotation,
                            other => return Err(format!("unknown channel {other:?}")),
                        });
                    }
                    joints[j].first_channel = channels;
                    channels += n;
                    joints[j].channels = list;
                }
                "MOTION" => break,
                other => return Err(format!("unexpected {other:?} in HIERARCHY")),
            }
        }
        if !stack.is_empty() {
            return Err("HIERARCHY ends inside a joint (unbalanced `{`)".into());
        }
        if joints.is_empty() {
            return Err("no joints".into());
        }
        if next("Frames:")? != "Frames:" {
            return Err("expected `Frames:` after MOTION".into());
        }
        let count: usize = next("a frame count")?
            .parse()
            .map_err(|_| "Frames: is not a count".to_string())?;
        if (next("Frame")?, next("Time:")?) != ("Frame", "Time:") {
            return Err("expected `Frame Time:`".into());
        }
        let frame_time = number(next("a frame time")?)?;
        if frame_time.is_nan() || frame_time <= 0.0 {
            return Err(format!("frame time {frame_time} is not positive"));
        }
        if channels == 0 {
            return Err("no joint has CHANNELS".into());
        }
        if count.saturating_mul(channels) > MAX_VALUES {
            return Err(format!("{count} frames × {channels} channels is too large"));
        }
        // Frames are read as they come: a declared count reserves no more than a little.
        let mut frames = Vec::with_capacity(count.min(4096));
        for f in 0..count {
            let mut row = Vec::with_capacity(channels);
            for _ in 0..channels {
                let tok = next("a channel value")
                    .map_err(|_| format!("frame {f} of {count}: the file ends early"))?;
                row.push(number(tok).map_err(|e| format!("frame {f}: {e}"))?);
            }
            frames.push(row);
        }
        Ok(Self {
            joints,
            frame_time,
            frames,
        })
    }

    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// World positions of every joint at `frame`, converted by `to`.
    pub fn positions(&self, frame: usize, to: Frame) -> Vec<Vec3> {
        let values = &self.frames[frame];
        let mut rot = vec![Mat3::identity(); self.joints.len()];
        let mut pos = vec![Vec3::zeros(); self.joints.len()];
        for (j, joint) in self.joints.iter().enumerate() {
            let mut t = joint.offset;
            let mut r = Mat3::identity();
            for (k, c) in joint.channels.iter().enumerate() {
                let v = values[joint.first_channel + k];
                let axis = |a: Vec3| {
                    *nalgebra::Rotation3::from_axis_angle(
                        &nalgebra::Unit::new_unchecked(a),
                        v.to_radians(),
                    )
                    .matrix()
                };
                match c {
                    Channel::Xposition => t.x += v,
                    Channel::Yposition => t.y += v,
                    Channel::Zposition => t.z += v,
                    Channel::Xrotation => r *= axis(Vec3::x()),
                    Channel::Yrotation => r *= axis(Vec3::y()),
                    Channel::Zrotation => r *= axis(Vec3::z()),
                }
            }
            (pos[j], rot[j]) = match joint.parent {
                Some(p) => (pos[p] + rot[p] * t, rot[p] * r),
                None => (t, r),
            };
        }
        pos.iter()
            .map(|p| {
                let p = p * to.scale;
                if to.flip_z {
                    Vec3::new(p.x, p.y, -p.z)
                } else {
                    p
                }
            })
            .collect()
    }
}

/// BVH joint names of the 16 MANO-order joints of a ManipNet-style hand (finger joints matched
/// by prefix, `INDEX_PIP` also matching `INDEX_PIP_FE`); `THUMB_CMC_FE` is not used.
pub const MANO_JOINTS: [&str; NUM_JOINTS] = [
    "WRIST",
    "INDEX_MCP",
    "INDEX_PIP",
    "INDEX_DIP",
    "MIDDLE_MCP",
    "MIDDLE_PIP",
    "MIDDLE_DIP",
    "PINKY_MCP",
    "PINKY_PIP",
    "PINKY_DIP",
    "RING_MCP",
    "RING_PIP",
    "RING_DIP",
    "THUMB_CMC_AA",
    "THUMB_MCP",
    "THUMB_IP",
];

impl Bvh {
    /// Indices of [`MANO_JOINTS`] in this file, or the first name it lacks.
    pub fn mano_indices(&self) -> Result<[usize; NUM_JOINTS], String> {
        let mut out = [0; NUM_JOINTS];
        for (o, want) in out.iter_mut().zip(MANO_JOINTS) {
            *o = self
                .joints
                .iter()
                .position(|j| j.name == want || j.name.starts_with(&format!("{want}_")))
                .ok_or(format!(
                    "no joint {want} (a hand skeleton with {} is expected)",
                    MANO_JOINTS.join(", ")
                ))?;
        }
        Ok(out)
    }

    /// The 16 MANO-order joint positions of every `step`-th frame.
    pub fn mano_track(&self, to: Frame, step: usize) -> Result<Vec<[Vec3; NUM_JOINTS]>, String> {
        let idx = self.mano_indices()?;
        Ok((0..self.frames.len())
            .step_by(step.max(1))
            .map(|f| {
                let p = self.positions(f, to);
                std::array::from_fn(|i| p[idx[i]])
            })
            .collect())
    }
}

/// One two-hand mocap take: `<dir>/leftHand.bvh[.gz]` and `rightHand.bvh[.gz]` (the ManipNet
/// layout), fitted per frame with the open skeleton ([`fit_open_skeleton`]) and resampled to
/// `fps`. The clip carries ground truth only: every hand undetected, an identity camera.
pub fn read_take(dir: &Path, to: Frame, fps: f64) -> Result<(ClipFile, [Fit; 2]), DataError> {
    let find = |stem: &str| -> Result<std::path::PathBuf, DataError> {
        ["bvh", "bvh.gz"]
            .iter()
            .map(|ext| dir.join(format!("{stem}.{ext}")))
            .find(|p| p.is_file())
            .ok_or_else(|| DataError::Format {
                file: dir.display().to_string(),
                why: format!("no {stem}.bvh or {stem}.bvh.gz"),
            })
    };
    let (lp, rp) = (find("leftHand")?, find("rightHand")?);
    let (l, r) = (Bvh::read(&lp)?, Bvh::read(&rp)?);
    let bad = |p: &Path, why: String| DataError::Format {
        file: p.display().to_string(),
        why,
    };
    if (l.frame_time - r.frame_time).abs() > 1e-9 {
        return Err(bad(
            &rp,
            format!(
                "frame time {} differs from leftHand's {}",
                r.frame_time, l.frame_time
            ),
        ));
    }
    let step = ((1.0 / fps) / l.frame_time).round().max(1.0) as usize;
    let fits = [
        fit_open_skeleton(
            Side::Left,
            &l.mano_track(to, step).map_err(|e| bad(&lp, e))?,
        ),
        fit_open_skeleton(
            Side::Right,
            &r.mano_track(to, step).map_err(|e| bad(&rp, e))?,
        ),
    ];
    let t = fits[0].states.len().min(fits[1].states.len());
    if t == 0 {
        return Err(bad(&lp, "no frames".into()));
    }
    let camera = CameraPose {
        rotation: Mat3::identity(),
        centre: Vec3::zeros(),
    }
    .to_features();
    let mut clip = ClipFile::ground_truth(
        dir.file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default(),
        1.0 / (l.frame_time * step as f64),
        (0..t)
            .map(|f| join_hands(&fits[0].states[f], &fits[1].states[f]))
            .collect(),
        vec![[true; 2]; t],
        vec![camera; t],
        Intrinsics {
            fx: 596.0,
            fy: 596.0,
            cx: 704.0,
            cy: 704.0,
            width: 1408.0,
            height: 1408.0,
        },
    );
    // Mocap has no camera: nothing is in view of the identity camera it is given.
    clip.in_view = vec![[false; 2]; t];
    Ok((clip, fits))
}

fn number(tok: &str) -> Result<f64, String> {
    tok.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or(format!("{tok:?} is not a finite number"))
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_JOINTS: &str = "HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Tip
  {
    OFFSET 0 0 2
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site
    {
      OFFSET 0 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
0 0 0 90 90 0 0 0 0
";

    #[test]
    fn positions_follow_the_declared_channel_order() {
        let b = Bvh::parse(TWO_JOINTS).unwrap();
        assert_eq!(b.joints.len(), 2);
        assert_eq!(b.joints[1].parent, Some(0));
        assert_eq!(b.frame_time, 0.5);
        let id = Frame {
            scale: 1.0,
            flip_z: false,
        };
        let p = b.positions(0, id);
        assert!((p[1] - Vec3::new(1.0, 2.0, 5.0)).norm() < 1e-12);
        // R_y(90°)·R_x(90°) applied to (0,0,2): R_x turns z into −y, R_y leaves y: (0,−2,0).
        // (The other order, R_x·R_y, would give (2,0,0).)
        let p = b.positions(1, id);
        assert!(
            (p[1] - Vec3::new(0.0, -2.0, 0.0)).norm() < 1e-12,
            "{}",
            p[1]
        );
        let flipped = b.positions(
            0,
            Frame {
                scale: 0.1,
                flip_z: true,
            },
        );
        assert!((flipped[1] - Vec3::new(0.1, 0.2, -0.5)).norm() < 1e-12);
    }

    #[test]
    fn a_truncated_or_malformed_file_names_what_is_wrong() {
        let short = TWO_JOINTS.replace("0 0 0 90 90 0 0 0 0\n", "0 0 0 90\n");
        assert!(Bvh::parse(&short).unwrap_err().contains("frame 1"));
        let bad = TWO_JOINTS.replace(
            "Yrotation Xrotation Zrotation\n    End",
            "Yrotation Qrotation Zrotation\n    End",
        );
        assert!(Bvh::parse(&bad).unwrap_err().contains("Qrotation"));
        assert!(Bvh::parse("HIERARCHY\nROOT a\n{\n").is_err());
        assert!(Bvh::parse("garbage").is_err());
    }
}
