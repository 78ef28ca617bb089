//! The parsers of outside bytes, each with valid seeds made by the project's own writers (or
//! written out by hand from the format's definition where the project has no writer) and a
//! dictionary of the format's tokens.

use crate::engine::Target;
use arrow_buffer::{Buffer, MutableBuffer};
use candle_core::{DType, Device, Tensor};
use stablehand_data::array::{Array, Dtype};
use stablehand_data::npy::{read_npy, read_object_npy, write_npy};
use stablehand_data::{ClipFile, Npz};
use stablehand_geometry::state::STATE_DIM;
use stablehand_schemas::ipc::{decode_stream, encode_stream};
use stablehand_schemas::rows::*;
use std::collections::HashMap;
use std::path::Path;

pub const ALL: &[Target] = &[
    Target {
        name: "bvh",
        seeds: bvh_seeds,
        dictionary: &[
            b"HIERARCHY",
            b"ROOT ",
            b"JOINT ",
            b"End Site",
            b"OFFSET ",
            b"CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
            b"CHANNELS 3 ",
            b"MOTION",
            b"Frames: ",
            b"Frame Time: ",
            b"999999999",
            b"{",
            b"}",
        ],
        text: true,
        run: |b| std::str::from_utf8(b).is_ok_and(|t| stablehand_data::bvh::Bvh::parse(t).is_ok()),
    },
    Target {
        name: "torch-pt",
        seeds: torch_pt_seeds,
        dictionary: PICKLE_OPCODES,
        text: false,
        run: |b| stablehand_data::torch_pt::PtFile::from_bytes(b, "fuzz.pt").is_ok(),
    },
    Target {
        name: "landmarks",
        seeds: landmarks_seeds,
        dictionary: &[
            b"\"frames\"",
            b"\"hands\"",
            b"\"handedness\"",
            b"\"Left\"",
            b"\"Right\"",
            b"\"score\"",
            b"\"keypoints\"",
            b"\"fps\"",
            b"1e308",
            b"NaN",
            b"[0,0,0]",
        ],
        text: true,
        // Every frame is a skeleton fit (~0.1 ms): past 16 KiB an input only adds frames, no new
        // path, so larger ones are left out to keep the campaign's rate.
        run: |b| {
            b.len() <= 16 << 10
                && std::str::from_utf8(b).is_ok_and(|t| {
                    stablehand_data::landmarks::parse_landmarks(t, "fuzz.json").is_ok()
                })
        },
    },
    Target {
        name: "aria-csv",
        seeds: aria_csv_seeds,
        dictionary: &[
            b"tracking_timestamp_us",
            b"left_tracking_confidence",
            b"tx_left_landmark_0_device",
            b"tx_world_device",
            b"qw_world_device",
            b"-1",
            b"1e308",
            b"nan",
            b",,",
            b"\n",
        ],
        text: true,
        // The same bytes as a hand-tracking file and as a trajectory (each its own columns).
        run: |b| {
            std::str::from_utf8(b).is_ok_and(|t| {
                let hands = stablehand_data::aria::parse_hand_tracking(t, "fuzz.csv").is_ok();
                let traj = stablehand_data::aria::Trajectory::parse(t, "fuzz.csv")
                    .is_ok_and(|tr| tr.at(0).is_some());
                hands || traj
            })
        },
    },
    Target {
        name: "aria-calibration",
        seeds: aria_calibration_seeds,
        dictionary: &[
            b"\"CameraCalibrations\"",
            b"\"camera-rgb\"",
            b"\"T_Device_Camera\"",
            b"\"UnitQuaternion\"",
            b"\"Translation\"",
            b"\"Projection\"",
            b"\"Params\"",
            b"\"ImageSizes\"",
            b"\"tracking_timestamp_us\"",
            b"True",
            b"'",
            b"1e308",
        ],
        text: true,
        run: |b| {
            std::str::from_utf8(b).is_ok_and(|t| {
                stablehand_data::aria::parse_online_calibration(t, "fuzz.jsonl", "camera-rgb")
                    .is_ok_and(|c| c.iter().all(|c| c.pinhole().fx.is_finite()))
            })
        },
    },
    Target {
        name: "graph-yaml",
        seeds: graph_seeds,
        dictionary: &[
            b"nodes:\n",
            b"  - id: x\n    kind: world\n",
            b"    exec: /bin/true\n",
            b"    inputs: { a: b/c }\n",
            b"    outputs: { o: { schema: quality, max_bytes: 99999999999GiB } }\n",
            b"from: ",
            b"queue: 0",
            b"policy: lossy",
            b"timeout_ms: 18446744073709551615",
            b"host: ",
            b"hosts: { h: {zenoh: \"tcp/1.2.3.4:99999\"} }\n",
            b"${X}",
            b"${X:-",
            b"record: { path: r.mcap, topics: [a/b] }\n",
            b"restart: always",
            b"{",
            b"[",
            b"&a ",
            b"*a",
            b"!!binary ",
            b"~",
        ],
        text: true,
        run: |b| {
            let text = String::from_utf8_lossy(b);
            stablehand_graph::load(&text, "fuzz.yaml", &HashMap::new(), Some(1 << 30)).is_ok()
        },
    },
    Target {
        name: "arrow-ipc",
        seeds: ipc_seeds,
        dictionary: &[
            &[0xff, 0xff, 0xff, 0xff],
            &[0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0],
            b"stablehand.stream",
            b"stablehand.version",
            b"ARROW1",
        ],
        text: false,
        run: |b| {
            let mut m = MutableBuffer::new(b.len());
            m.extend_from_slice(b);
            let Ok(batches) = decode_stream(Buffer::from(m)) else {
                return false;
            };
            batches.iter().all(|batch| {
                // Exactly one row type reads a valid batch; all of them must survive any.
                [
                    LandmarkRow::from_batch(batch).is_ok(),
                    Observation::from_batch(batch).is_ok(),
                    WorldObservation::from_batch(batch).is_ok(),
                    QualityRow::from_batch(batch).is_ok(),
                    MotionRow::from_batch(batch).is_ok(),
                    MetricsRow::from_batch(batch).is_ok(),
                    Control::from_batch(batch).is_ok(),
                    HandFrame::from_batch(batch).is_ok(),
                ]
                .contains(&true)
            })
        },
    },
    Target {
        name: "npy",
        seeds: npy_seeds,
        dictionary: NPY_TOKENS,
        text: false,
        run: |b| {
            let numeric = read_npy(b, "fuzz.npy").is_ok();
            read_object_npy(b, "fuzz.npy").is_ok() || numeric
        },
    },
    Target {
        name: "npz-clip",
        seeds: npz_seeds,
        dictionary: &[
            b"PK\x03\x04",
            b"PK\x01\x02",
            b"PK\x05\x06",
            b".npy",
            b"gt_state",
        ],
        text: false,
        run: |b| {
            // An archive that is not a clip is still a valid archive.
            Npz::from_bytes(b, "fuzz.npz").is_ok_and(|z| {
                let _ = ClipFile::from_npz(&z);
                true
            })
        },
    },
    Target {
        name: "pickle",
        seeds: pickle_seeds,
        dictionary: PICKLE_OPCODES,
        text: false,
        run: |b| {
            stablehand_data::pickle::load(b).is_ok_and(|v| {
                let _ = v.to_array();
                let _ = v.object_items();
                let _ = v.keys();
                let _ = v.get("f_A");
                true
            })
        },
    },
    Target {
        name: "tar",
        seeds: tar_seeds,
        dictionary: &[
            b"ustar\x0000",
            b"ustar  \x00",
            b"00000000000",
            b"77777777777",
            b"././@LongLink",
        ],
        text: false,
        run: |b| stablehand_data::tar::read_tar(b, "fuzz.tar").is_ok(),
    },
    Target {
        name: "mcap",
        seeds: mcap_seeds,
        dictionary: &[b"\x89MCAP0\r\n", b"arrow", b"stablehand", &[0xff; 8]],
        text: false,
        run: |b| stablehand_data::recording::read_bytes(b, Path::new("fuzz.mcap")).is_ok(),
    },
    Target {
        name: "safetensors",
        seeds: safetensors_seeds,
        dictionary: &[
            b"\"dtype\":\"F32\"",
            b"\"shape\":[",
            b"\"data_offsets\":[",
            b"__metadata__",
            b"99999999999",
        ],
        text: false,
        run: |b| {
            let dev = Device::Cpu;
            let parsed = candle_core::safetensors::load_buffer(b, &dev).is_ok();
            // A checkpoint: the small quality network built from it by name and shape.
            if let Ok(vb) =
                candle_nn::VarBuilder::from_buffered_safetensors(b.to_vec(), DType::F32, &dev)
            {
                let _ = stablehand_nets::QualityNet::new(
                    &stablehand_nets::QualityNetConfig::small(),
                    vb,
                );
            }
            parsed
        },
    },
];

const NPY_TOKENS: &[&[u8]] = &[
    b"\x93NUMPY\x01\x00",
    b"\x93NUMPY\x02\x00",
    b"\x93NUMPY\x03\x00",
    b"'descr': '<f8'",
    b"'descr': '|O'",
    b"'descr': '<U99999999'",
    b"'fortran_order': True",
    b"'shape': (99999999999, 99999999999)",
    b"'shape': ()",
    b"'shape': (0,",
    b"}",
];

/// Protocol-2 opcodes and a few argument forms (the pickle dictionary).
const PICKLE_OPCODES: &[&[u8]] = &[
    b"\x80\x02",
    b"}",
    b"]",
    b")",
    b"(",
    b"t",
    b"\x85",
    b"\x86",
    b"\x87",
    b"u",
    b"a",
    b"e",
    b"s",
    b"b",
    b"R",
    b"\x81",
    b"N",
    b"\x88",
    b"\x89",
    b"K\x07",
    b"M\xff\xff",
    b"J\xff\xff\xff\x7f",
    b"G?\xf0\x00\x00\x00\x00\x00\x00",
    b"X\x05\x00\x00\x00hello",
    b"X\xff\xff\xff\x7f",
    b"U\x03abc",
    b"C\x04\x00\x00\x80?",
    b"B\xff\xff\xff\x7f",
    b"q\x00",
    b"h\x00",
    b"r\x00\x00\x00\x00",
    b"j\x00\x00\x00\x00",
    b"0",
    b"2",
    b"c__builtin__\nset\n",
    b"cnumpy.core.multiarray\n_reconstruct\n",
    b"cnumpy\nndarray\n",
    b"cnumpy\ndtype\n",
    b"cscipy.sparse._csc\ncsc_matrix\n",
    b".",
];

/// A hand-tracking file (the 155-column layout's first columns, as the documentation orders
/// them) and a trajectory file, two rows each, written out by hand.
fn aria_csv_seeds() -> Vec<Vec<u8>> {
    let mut head = vec!["tracking_timestamp_us".to_string()];
    let mut rows = [vec!["1000".to_string()], vec!["34333".to_string()]];
    for side in ["left", "right"] {
        head.push(format!("{side}_tracking_confidence"));
        rows[0].push("0.9".into());
        rows[1].push("-1".into());
        for i in 0..21 {
            for a in ["x", "y", "z"] {
                head.push(format!("t{a}_{side}_landmark_{i}_device"));
                for (k, r) in rows.iter_mut().enumerate() {
                    r.push(format!("{:.3}", 0.01 * i as f64 + 0.2 * k as f64));
                }
            }
        }
    }
    let hands = std::iter::once(head.join(","))
        .chain(rows.iter().map(|r| r.join(",")))
        .collect::<Vec<_>>()
        .join("\n");
    let traj = "graph_uid,tracking_timestamp_us,utc_timestamp_ns,tx_world_device,ty_world_device,\
        tz_world_device,qx_world_device,qy_world_device,qz_world_device,qw_world_device,\
        gravity_x_world,gravity_y_world,gravity_z_world,quality_score\n\
        a1,0,-1,0.1,0.2,1.5,0,0,0.3826834,0.9238795,0,0,-9.81,0.5\n\
        a1,1000,-1,0.11,0.2,1.5,0,0,0.3826834,0.9238795,0,0,-9.81,0.5\n";
    vec![hands.into_bytes(), traj.as_bytes().to_vec()]
}

/// Two `online_calibration.jsonl` records, the current layout and the pre-2023 one (the
/// calibrations a Python-repr string), written out by hand from the documentation.
fn aria_calibration_seeds() -> Vec<Vec<u8>> {
    let cam = r#"{"Calibrated":true,"Projection":{"Params":[609.1,714.5,705.4,0.4,-0.4,0.04,1.3,-1.7,0.6,0,0,0,0,0,0],"Name":"FisheyeRadTanThinPrism"},"T_Device_Camera":{"Translation":[-0.0044,-0.0132,-0.0039],"UnitQuaternion":[0.94116,[0.33357,0.03399,0.04234]]},"SerialNumber":"0","Label":"camera-rgb"}"#;
    let now = format!(
        r#"{{"utc_timestamp_ns":-1,"tracking_timestamp_us":149302610,"ImuCalibrations":[],"ImageSizes":[[1408,1408]],"CameraCalibrations":[{cam}]}}"#
    );
    let legacy = format!(
        r#"{{"tracking_timestamp_us":"149302610","CameraCalibrations":"[{}]"}}"#,
        cam.replace('"', "'").replace("true", "True")
    );
    vec![format!("{now}\n{now}\n").into_bytes(), legacy.into_bytes()]
}

fn graph_seeds() -> Vec<Vec<u8>> {
    [
        include_str!("../../graph/infer.yaml"),
        include_str!("../../graph/eval.yaml"),
        include_str!("../../graph/train.yaml"),
        include_str!("../../graph/two-hosts.yaml"),
        include_str!("../../graph/calibrate.yaml"),
        include_str!("../../graph/examples/python-quality.yaml"),
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect()
}

fn quality_rows(clip: &str, n: u32) -> Vec<QualityRow> {
    (0..n)
        .map(|i| QualityRow {
            clip_id: clip.into(),
            frame: i,
            error_mm: [i as f32, 1.0, 2.0, 3.0],
            quality: [0.5, 0.25, 1.0, 0.0],
        })
        .collect()
}

fn ipc_seeds() -> Vec<Vec<u8>> {
    let motion: Vec<MotionRow> = (0..3)
        .map(|i| MotionRow {
            clip_id: "c".into(),
            frame: i,
            method: "stablehand".into(),
            state: [0.1; STATE_DIM],
            joints: [0.2; JOINTS_DIM],
        })
        .collect();
    let landmarks: Vec<LandmarkRow> = (0..2)
        .map(|i| LandmarkRow {
            clip_id: "c".into(),
            frame: i,
            timestamp_ns: i64::from(i) * 33_333_333,
            detected: [true, i == 0],
            score: [0.9, 0.5],
            keypoints: [[0.01; KEYPOINTS_DIM]; 2],
            camera_pose: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        })
        .collect();
    let control = [
        Control::EndOfClip {
            clip_id: "c".into(),
        },
        Control::EndOfStream,
    ];
    vec![
        encode_stream(&[QualityRow::to_batch(&quality_rows("a", 5)).expect("valid rows")])
            .expect("encodes"),
        encode_stream(&[MotionRow::to_batch(&motion).expect("valid rows")]).expect("encodes"),
        encode_stream(&[Control::to_batch(&control).expect("valid rows")]).expect("encodes"),
        encode_stream(&[LandmarkRow::to_batch(&landmarks).expect("valid rows")]).expect("encodes"),
    ]
}

fn npy_seeds() -> Vec<Vec<u8>> {
    let mut seeds = vec![
        write_npy(&Array::f64(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])),
        write_npy(&Array::num(&[4], Dtype::F32, vec![0.5; 4])),
        write_npy(&Array::num(&[2, 2], Dtype::Bool, vec![1.0, 0.0, 0.0, 1.0])),
        write_npy(&Array::num(&[3], Dtype::I64, vec![-1.0, 0.0, 7.0])),
    ];
    // An object array (`|O`): a version-1 header then a pickle, as ARCTIC's `*.mano.npy`.
    let header = "{'descr': '|O', 'fortran_order': False, 'shape': (), }";
    let mut h = format!("{header:<117}").into_bytes();
    h.push(b'\n');
    let mut obj = b"\x93NUMPY\x01\x00".to_vec();
    obj.extend_from_slice(&(h.len() as u16).to_le_bytes());
    obj.extend_from_slice(&h);
    obj.extend_from_slice(
        b"\x80\x02}q\x00(X\x03\x00\x00\x00rotq\x01]q\x02(G?\xf0\x00\x00\x00\x00\x00\x00K\x02eu.",
    );
    seeds.push(obj);
    seeds
}

fn npz_seeds() -> Vec<Vec<u8>> {
    let cfg = stablehand_synth::SynthConfig {
        frames: 12,
        ..Default::default()
    };
    let clip = stablehand_synth::generate_clip(&cfg, 0);
    let mut small = Npz::new("small.npz");
    small.insert("x", Array::f64(&[2], vec![1.0, 2.0]));
    vec![
        ClipFile::from_synth(&clip)
            .to_npz()
            .to_bytes()
            .expect("a clip encodes"),
        small.to_bytes().expect("encodes"),
    ]
}

fn pickle_seeds() -> Vec<Vec<u8>> {
    [
        // {'a': 1, 'b': [1.0, 'x'], 'c': (True, None)}
        &b"\x80\x02}q\x00(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00b]q\x01(G?\xf0\x00\x00\x00\x00\x00\x00X\x01\x00\x00\x00xeX\x01\x00\x00\x00c\x88N\x86u."[..],
        // protocol 0 style: (lp0\nI1\naI2\na.
        b"(lp0\nI1\naI2\na.",
        // A numpy array the way pickle writes one: _reconstruct + __setstate__ with raw f64 bytes.
        b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85q\x02C\x01bq\x03\x87q\x04Rq\x05(K\x01K\x02\x85q\x06cnumpy\ndtype\nq\x07X\x02\x00\x00\x00f8q\x08\x89\x88\x87q\tRq\n(K\x03X\x01\x00\x00\x00<q\x0bNNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tq\x0cb\x89C\x10\x00\x00\x00\x00\x00\x00\xf0?\x00\x00\x00\x00\x00\x00\x00@q\rtq\x0eb.",
    ]
    .iter()
    .map(|s| s.to_vec())
    .collect()
}

/// One ustar member: the 512-byte header (octal size, checksum) and the padded data.
fn tar_member(name: &str, data: &[u8]) -> Vec<u8> {
    let mut h = [0u8; 512];
    h[..name.len()].copy_from_slice(name.as_bytes());
    h[100..107].copy_from_slice(b"0000644");
    h[124..135].copy_from_slice(format!("{:011o}", data.len()).as_bytes());
    h[136..147].copy_from_slice(b"00000000000");
    h[156] = b'0';
    h[257..263].copy_from_slice(b"ustar\0");
    h[263..265].copy_from_slice(b"00");
    h[148..156].copy_from_slice(b"        ");
    let sum: u32 = h.iter().map(|&b| u32::from(b)).sum();
    h[148..155].copy_from_slice(format!("{sum:06o}\0").as_bytes());
    let mut out = h.to_vec();
    out.extend_from_slice(data);
    out.resize(out.len().div_ceil(512) * 512, 0);
    out
}

fn tar_seeds() -> Vec<Vec<u8>> {
    let mut two = tar_member("clip/hands.json", b"{\"frames\": 2}");
    two.extend(tar_member("clip/cameras.json", b"{}"));
    two.extend([0u8; 1024]);
    vec![two]
}

fn mcap_seeds() -> Vec<Vec<u8>> {
    let path =
        std::env::temp_dir().join(format!("stablehand-fuzz-seed-{}.mcap", std::process::id()));
    let mut rec = stablehand_data::recording::Recorder::create(&path).expect("temp file");
    let batch = QualityRow::to_batch(&quality_rows("a", 4)).expect("valid rows");
    rec.write_batch("quality/q", &batch, 1, 1).expect("writes");
    rec.write_batch("quality/q", &batch, 2, 2).expect("writes");
    let path = rec.finish().expect("finishes");
    let bytes = std::fs::read(&path).expect("reads back");
    let _ = std::fs::remove_file(&path);
    vec![bytes]
}

fn safetensors_seeds() -> Vec<Vec<u8>> {
    let dev = Device::Cpu;
    let vm = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&vm, DType::F32, &dev);
    stablehand_nets::QualityNet::new(&stablehand_nets::QualityNetConfig::small(), vb)
        .expect("builds");
    let path = std::env::temp_dir().join(format!(
        "stablehand-fuzz-seed-{}.safetensors",
        std::process::id()
    ));
    vm.save(&path).expect("saves");
    let qn = std::fs::read(&path).expect("reads back");
    let one: HashMap<String, Tensor> = [(
        "w".to_string(),
        Tensor::ones((2, 3), DType::F32, &dev).expect("tensor"),
    )]
    .into();
    candle_core::safetensors::save(&one, &path).expect("saves");
    let small = std::fs::read(&path).expect("reads back");
    let _ = std::fs::remove_file(&path);
    vec![small, qn]
}

fn bvh_seeds() -> Vec<Vec<u8>> {
    // Written from the format's definition: a root with six channels, one joint, an end site.
    let two_joints = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition \
        Zposition Yrotation Xrotation Zrotation\n  JOINT Tip\n  {\n    OFFSET 0 0 2\n    \
        CHANNELS 3 Yrotation Xrotation Zrotation\n    End Site\n    {\n      OFFSET 0 0 0\n    \
        }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n1 2 3 0 0 0 0 0 0\n0 0 0 90 90 0 0 0 0\n";
    vec![two_joints.as_bytes().to_vec()]
}

fn torch_pt_seeds() -> Vec<Vec<u8>> {
    // Written by torch.save in the official release's code (tests/fixtures/release).
    vec![
        include_bytes!("../../tests/fixtures/release/plain/dit/mean.pt").to_vec(),
        include_bytes!("../../tests/fixtures/release/plain/dit/std.pt").to_vec(),
        include_bytes!("../../tests/fixtures/release/plain/qn/model.pt").to_vec(),
    ]
}

fn landmarks_seeds() -> Vec<Vec<u8>> {
    use stablehand_geometry::skeleton::{OPENPOSE_FROM_MANO, OpenSkeleton, Side};
    use stablehand_geometry::{HandModel, HandPose, HandState, Mat3, Vec3};
    // Both hands of the open skeleton, slightly bent, 0.5 m in front of the camera.
    let hand = |side: Side, x: f64| {
        let state = HandState::new(&Vec3::new(x, 0.0, 0.5), &Mat3::identity(), &[0.2; 45]);
        let pose = HandPose::from_state(&state).expect("a valid rotation");
        let k = OpenSkeleton.forward(side, &[], &pose).keypoints;
        let kp: Vec<String> = OPENPOSE_FROM_MANO
            .iter()
            .map(|&m| format!("[{},{},{}]", k[m].x, k[m].y, k[m].z))
            .collect();
        format!(
            "{{\"handedness\":\"{}\",\"score\":0.9,\"keypoints\":[{}]}}",
            side.name(),
            kp.join(",")
        )
    };
    let frame = format!(
        "{{\"hands\":[{},{}]}}",
        hand(Side::Left, -0.1),
        hand(Side::Right, 0.1)
    );
    vec![format!("{{\"fps\":30,\"frames\":[{frame},{frame},{frame}]}}").into_bytes()]
}
