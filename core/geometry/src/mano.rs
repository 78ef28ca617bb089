//! The MANO hand model (Romero et al. 2017) from its arrays: β-dependent rest joints, the mean
//! pose and PCA pose spaces, linear blend skinning of the fingertip vertices, and the left-hand
//! shapedirs fix. File parsing (`MANO_*.pkl`, `.npz`) lives in `stablehand-data`; this module
//! only sees arrays.

use crate::kinematics::{HandModel, HandPose, PosedHand, kinematic_chain};
use crate::skeleton::{NUM_JOINTS, NUM_KEYPOINTS, PARENTS, Side, TIP_VERTEX_IDS};
use crate::{GeomError, Mat3, Vec3};

/// Pose-blend-shape features: 15 joints × (R − I) as 3×3, row-major.
const POSE_FEATURES: usize = 9 * (NUM_JOINTS - 1);

/// The raw arrays of one MANO model file, row-major, f64.
#[derive(Clone, Debug, PartialEq)]
pub struct ManoArrays {
    /// [V, 3]
    pub v_template: Vec<f64>,
    /// [V, 3, B] shape blend shapes (B = 10 for MANO).
    pub shapedirs: Vec<f64>,
    /// [V, 3, 135] pose blend shapes.
    pub posedirs: Vec<f64>,
    /// [16, V] (dense; the pickle's sparse matrix is densified by the loader).
    pub j_regressor: Vec<f64>,
    /// [V, 16] skinning weights.
    pub weights: Vec<f64>,
    /// Parent of each joint from `kintree_table[0]` (−1 or a huge value for the root).
    pub parents: Vec<i64>,
    /// [C, 45] PCA pose components (rows are components).
    pub hands_components: Vec<f64>,
    /// [45] mean pose.
    pub hands_mean: Vec<f64>,
    pub num_vertices: usize,
    pub num_betas: usize,
}

/// How a pose vector given to [`ManoModel::full_theta`] is expressed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PoseSpace {
    /// 45-d axis-angle.
    AxisAngle,
    /// `n` PCA coefficients (HOT3D: 15).
    Pca(usize),
}

/// One side's MANO model, validated.
#[derive(Clone, Debug)]
pub struct ManoModel {
    arrays: ManoArrays,
    /// smplx `flat_hand_mean`: when false, `hands_mean` is added to every input pose.
    pub flat_hand_mean: bool,
}

fn shape_err(what: &'static str, expected: impl ToString, got: impl ToString) -> GeomError {
    GeomError::Shape {
        what,
        expected: expected.to_string(),
        got: got.to_string(),
    }
}

impl ManoArrays {
    /// Negate the x component of every shape direction (`shapedirs[:, 0, :] *= -1`).
    fn negate_shapedirs_x(&mut self) {
        let b = self.num_betas;
        for v in 0..self.num_vertices {
            for k in 0..b {
                self.shapedirs[v * 3 * b + k] *= -1.0;
            }
        }
    }

    fn shapedirs_x_l1_distance(&self, other: &ManoArrays) -> f64 {
        let b = self.num_betas;
        (0..self.num_vertices)
            .flat_map(|v| (0..b).map(move |k| v * 3 * b + k))
            .map(|i| (self.shapedirs[i] - other.shapedirs[i]).abs())
            .sum()
    }
}

/// The known MANO_LEFT quirk (vchoutas/smplx #48): `shapedirs[:, 0, :]` of the left model has the
/// wrong sign. As the official release does, patch only when the quirk is present — the left and
/// right x-directions then agree (Σ|L − R| < 1) — and refuse otherwise, since negating a model
/// that is already right would break it.
pub fn fix_left_shapedirs(left: &mut ManoArrays, right: &ManoArrays) -> Result<(), GeomError> {
    if left.num_vertices != right.num_vertices || left.num_betas != right.num_betas {
        return Err(GeomError::Model(
            "left and right MANO models differ in size".into(),
        ));
    }
    let d = left.shapedirs_x_l1_distance(right);
    if d >= 1.0 {
        return Err(GeomError::Model(format!(
            "left shapedirs do not show the known sign quirk (sum |L-R| of x-directions = {d:.3} >= 1); refusing to patch"
        )));
    }
    left.negate_shapedirs_x();
    Ok(())
}

impl ManoModel {
    /// Validate array shapes and the kinematic tree.
    pub fn new(arrays: ManoArrays, flat_hand_mean: bool) -> Result<Self, GeomError> {
        let (v, b) = (arrays.num_vertices, arrays.num_betas);
        let check = |what, len: usize, expected: usize| {
            if len == expected {
                Ok(())
            } else {
                Err(shape_err(what, expected, len))
            }
        };
        for &tip in &TIP_VERTEX_IDS {
            if tip >= v {
                return Err(shape_err("v_template rows", format!("> {tip}"), v));
            }
        }
        check("v_template", arrays.v_template.len(), v * 3)?;
        check("shapedirs", arrays.shapedirs.len(), v * 3 * b)?;
        check("posedirs", arrays.posedirs.len(), v * 3 * POSE_FEATURES)?;
        check("J_regressor", arrays.j_regressor.len(), NUM_JOINTS * v)?;
        check("weights", arrays.weights.len(), v * NUM_JOINTS)?;
        check("hands_mean", arrays.hands_mean.len(), 45)?;
        if !arrays.hands_components.len().is_multiple_of(45) {
            return Err(shape_err(
                "hands_components",
                "[C, 45]",
                arrays.hands_components.len(),
            ));
        }
        let tree_ok = arrays.parents.len() == NUM_JOINTS
            && arrays
                .parents
                .iter()
                .zip(&PARENTS)
                .skip(1)
                .all(|(&a, &b)| a == b as i64);
        if !tree_ok {
            return Err(shape_err(
                "kintree_table[0]",
                format!("{:?}", &PARENTS[..NUM_JOINTS]),
                format!("{:?}", arrays.parents),
            ));
        }
        let all = [
            &arrays.v_template,
            &arrays.shapedirs,
            &arrays.posedirs,
            &arrays.j_regressor,
            &arrays.weights,
            &arrays.hands_components,
            &arrays.hands_mean,
        ];
        if all.iter().any(|a| a.iter().any(|x| !x.is_finite())) {
            return Err(GeomError::Model("MANO arrays contain NaN or inf".into()));
        }
        Ok(Self {
            arrays,
            flat_hand_mean,
        })
    }

    pub fn arrays(&self) -> &ManoArrays {
        &self.arrays
    }

    /// Rest vertex v: v_template + shapedirs·β.
    fn shaped_vertex(&self, v: usize, betas: &[f64]) -> Vec3 {
        let a = &self.arrays;
        let b = a.num_betas;
        let mut p = Vec3::from_column_slice(&a.v_template[3 * v..3 * v + 3]);
        for c in 0..3 {
            let dirs = &a.shapedirs[(v * 3 + c) * b..(v * 3 + c + 1) * b];
            p[c] += dirs.iter().zip(betas).map(|(d, x)| d * x).sum::<f64>();
        }
        p
    }

    /// J(β) = J_regressor · (v_template + shapedirs·β): the 16 rest joints. Extra βs beyond the
    /// model's count are ignored; missing ones are zero.
    pub fn rest_joints(&self, betas: &[f64]) -> [Vec3; NUM_JOINTS] {
        let a = &self.arrays;
        let mut joints = [Vec3::zeros(); NUM_JOINTS];
        for v in 0..a.num_vertices {
            let weights: Vec<f64> = (0..NUM_JOINTS)
                .map(|j| a.j_regressor[j * a.num_vertices + v])
                .collect();
            if weights.iter().all(|&w| w == 0.0) {
                continue;
            }
            let p = self.shaped_vertex(v, betas);
            for (j, w) in weights.iter().enumerate() {
                joints[j] += p * *w;
            }
        }
        joints
    }

    /// J0(β), the wrist rest position: wrist = J0(β) + transl.
    pub fn j0(&self, betas: &[f64]) -> Vec3 {
        self.rest_joints(betas)[0]
    }

    /// Convert a pose in `space` to the full 45-d articulation used by the state:
    /// PCA: c·hands_components[:n]; then + hands_mean unless `flat_hand_mean` (smplx semantics).
    pub fn full_theta(&self, pose: &[f64], space: PoseSpace) -> Result<[f64; 45], GeomError> {
        let mut theta = [0.0; 45];
        match space {
            PoseSpace::AxisAngle => {
                if pose.len() != 45 {
                    return Err(shape_err("pose", 45, pose.len()));
                }
                theta.copy_from_slice(pose);
            }
            PoseSpace::Pca(n) => {
                let comps = self.arrays.hands_components.len() / 45;
                if pose.len() != n || n > comps {
                    return Err(shape_err(
                        "PCA pose",
                        format!("{n} coefficients (model has {comps})"),
                        pose.len(),
                    ));
                }
                for (i, c) in pose.iter().enumerate() {
                    let row = &self.arrays.hands_components[i * 45..(i + 1) * 45];
                    for (t, r) in theta.iter_mut().zip(row) {
                        *t += c * r;
                    }
                }
            }
        }
        if !self.flat_hand_mean {
            for (t, m) in theta.iter_mut().zip(&self.arrays.hands_mean) {
                *t += m;
            }
        }
        Ok(theta)
    }

    /// Skin vertex `v` (linear blend skinning with pose correctives) given the posed joints.
    fn skin_vertex(
        &self,
        v: usize,
        betas: &[f64],
        rest: &[Vec3],
        posed: &PosedHand,
        pf: &[f64],
    ) -> Vec3 {
        let a = &self.arrays;
        let mut p = self.shaped_vertex(v, betas);
        for c in 0..3 {
            let dirs = &a.posedirs[(v * 3 + c) * POSE_FEATURES..(v * 3 + c + 1) * POSE_FEATURES];
            p[c] += dirs.iter().zip(pf).map(|(d, f)| d * f).sum::<f64>();
        }
        let mut out = Vec3::zeros();
        let weights = &a.weights[v * NUM_JOINTS..(v + 1) * NUM_JOINTS];
        for (j, &w) in weights.iter().enumerate() {
            if w != 0.0 {
                out += (posed.rotations[j] * (p - rest[j]) + posed.keypoints[j]) * w;
            }
        }
        out
    }
}

/// Both MANO sides (MANO_LEFT, MANO_RIGHT) as one [`HandModel`].
#[derive(Clone, Debug)]
pub struct ManoHands {
    pub left: ManoModel,
    pub right: ManoModel,
}

impl ManoHands {
    pub fn side(&self, side: Side) -> &ManoModel {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }
}

impl HandModel for ManoModel {
    fn rest_keypoints(&self, _side: Side, betas: &[f64]) -> [Vec3; NUM_KEYPOINTS] {
        let joints = self.rest_joints(betas);
        std::array::from_fn(|k| {
            if k < NUM_JOINTS {
                joints[k]
            } else {
                self.shaped_vertex(TIP_VERTEX_IDS[k - NUM_JOINTS], betas)
            }
        })
    }

    /// Joints by the kinematic chain (identical to skinning them); tips by skinning the tip
    /// vertices with pose correctives, as smplx does.
    fn forward(&self, side: Side, betas: &[f64], pose: &HandPose) -> PosedHand {
        let rest = self.rest_keypoints(side, betas);
        let mut posed = kinematic_chain(&rest, pose);
        let mut pf = [0.0; POSE_FEATURES];
        for k in 1..NUM_JOINTS {
            let r: Mat3 = pose.local_rotation(k) - Mat3::identity();
            for i in 0..3 {
                for j in 0..3 {
                    pf[9 * (k - 1) + 3 * i + j] = r[(i, j)];
                }
            }
        }
        for (i, &v) in TIP_VERTEX_IDS.iter().enumerate() {
            posed.keypoints[NUM_JOINTS + i] = self.skin_vertex(v, betas, &rest, &posed, &pf);
        }
        posed
    }
}

impl HandModel for ManoHands {
    fn rest_keypoints(&self, side: Side, betas: &[f64]) -> [Vec3; NUM_KEYPOINTS] {
        self.side(side).rest_keypoints(side, betas)
    }

    fn forward(&self, side: Side, betas: &[f64], pose: &HandPose) -> PosedHand {
        self.side(side).forward(side, betas, pose)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rotation::axis_angle_to_matrix;

    /// A small random-but-valid MANO: 800 vertices (so the real tip ids exist), each vertex
    /// skinned rigidly to one joint, the regressor averaging 4 vertices per joint.
    pub fn toy_arrays(seed: u64, posedirs_scale: f64) -> ManoArrays {
        let v = 800;
        let b = 10;
        let mut s = seed;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let v_template: Vec<f64> = (0..v * 3).map(|_| 0.1 * rnd()).collect();
        let shapedirs = (0..v * 3 * b).map(|_| 0.01 * rnd()).collect();
        let posedirs = (0..v * 3 * POSE_FEATURES)
            .map(|_| posedirs_scale * rnd())
            .collect();
        let mut j_regressor = vec![0.0; NUM_JOINTS * v];
        let mut weights = vec![0.0; v * NUM_JOINTS];
        for vi in 0..v {
            let j = vi % NUM_JOINTS;
            weights[vi * NUM_JOINTS + j] = 1.0;
            if vi < NUM_JOINTS * 4 {
                j_regressor[j * v + vi] = 0.25;
            }
        }
        let hands_components = (0..45 * 45).map(|_| rnd()).collect();
        let hands_mean = (0..45).map(|_| 0.1 * rnd()).collect();
        let mut parents: Vec<i64> = PARENTS[..NUM_JOINTS].iter().map(|&p| p as i64).collect();
        parents[0] = 4294967295; // what the pickles store for the root
        ManoArrays {
            v_template,
            shapedirs,
            posedirs,
            j_regressor,
            weights,
            parents,
            hands_components,
            hands_mean,
            num_vertices: v,
            num_betas: b,
        }
    }

    #[test]
    fn rest_joints_are_the_regressed_template_plus_shape() {
        let a = toy_arrays(1, 0.0);
        let m = ManoModel::new(a.clone(), true).unwrap();
        let betas = [0.5, -1.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0];
        let j = m.rest_joints(&betas);
        // Joint 3 averages vertices 3, 19, 35, 51 (vi % 16 == 3 and vi < 64).
        let mut expect = Vec3::zeros();
        for vi in [3, 19, 35, 51] {
            for c in 0..3 {
                let mut x = a.v_template[3 * vi + c];
                for (k, beta) in betas.iter().enumerate() {
                    x += a.shapedirs[(vi * 3 + c) * 10 + k] * beta;
                }
                expect[c] += 0.25 * x;
            }
        }
        assert!((j[3] - expect).norm() < 1e-14);
        assert_eq!(m.j0(&[]), m.rest_joints(&[0.0; 10])[0]);
    }

    #[test]
    fn rigid_skinning_without_correctives_matches_the_chain() {
        // Tip vertex v is skinned to joint v % 16. With posedirs = 0 it must move rigidly with it.
        let m = ManoModel::new(toy_arrays(2, 0.0), true).unwrap();
        let mut pose = HandPose::rest();
        pose.wrist = Vec3::new(0.3, -0.2, 1.0);
        pose.rotation = axis_angle_to_matrix(&Vec3::new(0.2, 0.4, -0.3));
        for (i, t) in pose.theta.iter_mut().enumerate() {
            *t = 0.05 * ((i % 7) as f64 - 3.0);
        }
        let posed = m.forward(Side::Right, &[], &pose);
        let rest = m.rest_keypoints(Side::Right, &[]);
        for (i, &v) in TIP_VERTEX_IDS.iter().enumerate() {
            let j = v % NUM_JOINTS;
            let expect = posed.rotations[j] * (rest[NUM_JOINTS + i] - rest[j]) + posed.keypoints[j];
            assert!((posed.keypoints[NUM_JOINTS + i] - expect).norm() < 1e-12);
        }
        // Zero pose at the rest wrist reproduces the rest keypoints.
        let at_rest = HandPose {
            wrist: rest[0],
            ..HandPose::rest()
        };
        let p0 = m.forward(Side::Right, &[], &at_rest);
        for (p, r) in p0.keypoints.iter().zip(&rest) {
            assert!((p - r).norm() < 1e-12);
        }
    }

    #[test]
    fn pose_correctives_move_tips_but_not_joints() {
        let a = toy_arrays(3, 0.01);
        let with = ManoModel::new(a.clone(), true).unwrap();
        let mut b = a;
        b.posedirs.iter_mut().for_each(|x| *x = 0.0);
        let without = ManoModel::new(b, true).unwrap();
        let mut pose = HandPose::rest();
        pose.theta[4] = 0.8;
        let (pw, po) = (
            with.forward(Side::Right, &[], &pose),
            without.forward(Side::Right, &[], &pose),
        );
        assert_eq!(pw.keypoints[..NUM_JOINTS], po.keypoints[..NUM_JOINTS]);
        assert!((pw.keypoints[17] - po.keypoints[17]).norm() > 1e-6);
    }

    #[test]
    fn mean_pose_and_pca() {
        let a = toy_arrays(4, 0.0);
        let flat = ManoModel::new(a.clone(), true).unwrap();
        let mean = ManoModel::new(a.clone(), false).unwrap();
        let theta: Vec<f64> = (0..45).map(|i| i as f64 * 0.01).collect();
        assert_eq!(
            flat.full_theta(&theta, PoseSpace::AxisAngle)
                .unwrap()
                .to_vec(),
            theta
        );
        let with_mean = mean.full_theta(&theta, PoseSpace::AxisAngle).unwrap();
        for i in 0..45 {
            assert!((with_mean[i] - theta[i] - a.hands_mean[i]).abs() < 1e-15);
        }
        // PCA: unit coefficient k selects row k of the components.
        let mut c = [0.0; 15];
        c[2] = 1.0;
        let t = flat.full_theta(&c, PoseSpace::Pca(15)).unwrap();
        assert_eq!(t.to_vec(), a.hands_components[2 * 45..3 * 45].to_vec());
        assert!(flat.full_theta(&c, PoseSpace::Pca(14)).is_err());
        assert!(flat.full_theta(&c, PoseSpace::AxisAngle).is_err());
    }

    #[test]
    fn left_shapedirs_fix_only_applies_to_the_quirk() {
        // In the real files MANO_LEFT's x shape directions *equal* MANO_RIGHT's — that is the
        // bug, since mirroring should flip them. An unflipped copy of the right model has it.
        let right = toy_arrays(5, 0.0);
        let mut expected = right.clone();
        expected.negate_shapedirs_x();
        let mut quirky = right.clone();
        fix_left_shapedirs(&mut quirky, &right).unwrap();
        assert_eq!(quirky, expected);
        // Patching again is refused: the x-directions now differ from the right model's.
        assert!(fix_left_shapedirs(&mut quirky, &right).is_err());
    }

    #[test]
    fn bad_shapes_are_named() {
        let mut a = toy_arrays(6, 0.0);
        a.weights.pop();
        let err = ManoModel::new(a, true).unwrap_err();
        assert!(err.to_string().contains("weights"), "{err}");
        let mut b = toy_arrays(6, 0.0);
        b.parents[3] = 0;
        assert!(
            ManoModel::new(b, true)
                .unwrap_err()
                .to_string()
                .contains("kintree")
        );
    }
}
