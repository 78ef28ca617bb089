//! MANO model files written by Python in the real structure (pickle protocol 2 with a chumpy
//! stand-in and a scipy sparse regressor; and `.npz`) load in Rust and give the same joints and
//! fingertips as an independent numpy transcription of smplx's MANO forward pass.

use serde_json::Value;
use stablehand_data::mano_file::{read_mano, read_mano_hands};
use stablehand_geometry::mano::{ManoModel, PoseSpace};
use stablehand_geometry::rotation::axis_angle_to_matrix;
use stablehand_geometry::skeleton::Side;
use stablehand_geometry::{HandModel, HandPose, Vec3};
use stablehand_tests::{python, scratch};

fn vec3(v: &Value) -> Vec3 {
    Vec3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn pickle_and_npz_models_match_the_numpy_reference() {
    let dir = scratch("mano");
    python("make_mano_pickle.py", &[dir.to_str().unwrap(), "3"]);
    let expected: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();

    let from_pkl = read_mano(&dir.join("MANO_RIGHT.pkl")).unwrap();
    let from_npz = read_mano(&dir.join("MANO_RIGHT.npz")).unwrap();
    assert_eq!(from_pkl, from_npz, "pickle and npz carry the same arrays");
    assert_eq!((from_pkl.num_vertices, from_pkl.num_betas), (778, 10));

    // HOT3D convention: 15 PCA coefficients, flat_hand_mean = false.
    let model = ManoModel::new(from_pkl, false).unwrap();
    let betas = floats(&expected["betas"]);
    let theta = model
        .full_theta(&floats(&expected["pca"]), PoseSpace::Pca(15))
        .unwrap();
    for (a, b) in theta.iter().zip(floats(&expected["full_pose"])) {
        assert!((a - b).abs() < 1e-12);
    }
    let rest = model.rest_joints(&betas);
    for (k, j) in expected["rest_joints"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        assert!((rest[k] - vec3(j)).norm() < 1e-12, "rest joint {k}");
    }
    // wrist = J0(β) + transl: the state stores the wrist, MANO stores transl.
    let pose = HandPose {
        wrist: model.j0(&betas) + vec3(&expected["transl"]),
        rotation: axis_angle_to_matrix(&vec3(&expected["global_orient"])),
        theta,
    };
    let posed = model.forward(Side::Right, &betas, &pose);
    for (k, p) in expected["keypoints"].as_array().unwrap().iter().enumerate() {
        // smplx offsets the Rodrigues norm by 1e-8; everything else is exact.
        assert!(
            (posed.keypoints[k] - vec3(p)).norm() < 1e-6,
            "keypoint {k}: {} vs {}",
            posed.keypoints[k],
            vec3(p)
        );
    }
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn left_shapedirs_fix_and_missing_files() {
    let dir = scratch("mano-pair");
    python("make_mano_pickle.py", &[dir.to_str().unwrap(), "4"]);
    // The real MANO_LEFT has the right model's x shape directions (the sign quirk): a copy of the
    // right file reproduces it, so patching is accepted and flips exactly those directions.
    std::fs::copy(dir.join("MANO_RIGHT.pkl"), dir.join("MANO_LEFT.pkl")).unwrap();
    let hands = read_mano_hands(&dir, true, true).unwrap();
    let (l, r) = (hands.left.arrays(), hands.right.arrays());
    for i in 0..l.shapedirs.len() {
        let x_component = (i / 10) % 3 == 0;
        let expect = if x_component {
            -r.shapedirs[i]
        } else {
            r.shapedirs[i]
        };
        assert_eq!(l.shapedirs[i], expect);
    }
    assert!(hands.left.rest_joints(&[1.0; 10])[0] != hands.right.rest_joints(&[1.0; 10])[0]);

    std::fs::remove_file(dir.join("MANO_LEFT.pkl")).unwrap();
    let err = read_mano_hands(&dir, true, false).unwrap_err().to_string();
    assert!(err.contains("MANO_LEFT"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn truncated_pickle_is_reported_with_the_file() {
    let dir = scratch("mano-bad");
    python("make_mano_pickle.py", &[dir.to_str().unwrap(), "5"]);
    let p = dir.join("MANO_RIGHT.pkl");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
    let err = read_mano(&p).unwrap_err().to_string();
    assert!(err.contains("MANO_RIGHT.pkl"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}
