//! Round trips of every stream through RecordBatch and IPC bytes; zero-copy decoding; one clear
//! error per kind of bad input.

use arrow_array::{FixedSizeListArray, Float32Array, RecordBatch};
use arrow_buffer::Buffer;
use stablehand_schemas::ipc::{decode_stream, encode_stream};
use stablehand_schemas::rows::*;
use stablehand_schemas::{SchemaError, Stream};
use std::sync::Arc;

fn obs(i: u32, clip: &str) -> Observation {
    let hand = |d: bool, s: f32| HandObservation {
        detected: d,
        confidence: if d { 0.9 } else { 0.0 },
        pose_cam: std::array::from_fn(|k| s + k as f32 * 0.01),
        visual: d.then(|| vec![s; 5]),
        depth: d.then(|| vec![s, -s, 0.5]),
    };
    Observation {
        clip_id: clip.into(),
        frame: i,
        timestamp_ns: i as i64 * 33_333_333,
        hands: [hand(true, 1.0), hand(!i.is_multiple_of(3), 2.0)],
        camera_pose: std::array::from_fn(|k| k as f32),
        scene_token: i.is_multiple_of(2).then(|| vec![0.5; 7]),
        gt_state: (i % 4 != 1).then(|| std::array::from_fn(|k| k as f32 * 0.1)),
        gt_valid: (i % 4 != 1).then_some([true, i.is_multiple_of(2)]),
        betas: (i != 4).then(|| vec![0.1; 20]),
    }
}

fn round_trip<R: Rows + PartialEq + std::fmt::Debug>(rows: Vec<R>) {
    let batch = R::to_batch(&rows).unwrap();
    assert_eq!(R::from_batch(&batch).unwrap(), rows);
    let bytes = encode_stream(std::slice::from_ref(&batch)).unwrap();
    let decoded = decode_stream(Buffer::from_vec(bytes)).unwrap();
    assert_eq!(decoded.len(), 1);
    assert_eq!(R::from_batch(&decoded[0]).unwrap(), rows);
}

#[test]
fn every_stream_round_trips() {
    round_trip((0..9).map(|i| obs(i, "clip-000001")).collect());
    round_trip(
        (0..5)
            .map(|i| WorldObservation {
                clip_id: "c".into(),
                frame: i,
                y_bar: [i as f32; 108],
                detected: [true, i.is_multiple_of(2)],
                camera_pose: [0.5; 9],
                gt_state: (i > 1).then_some([1.0; 108]),
                gt_valid: (i > 1).then_some([true, i != 3]),
                visual: [(i > 0).then(|| vec![i as f32; 3]), None],
                scene_token: (i != 2).then(|| vec![0.25, i as f32]),
                to_source: (i != 1).then(|| std::array::from_fn(|k| k as f32 * 0.5)),
            })
            .collect(),
    );
    round_trip(
        (0..4)
            .map(|i| QualityRow {
                clip_id: "c".into(),
                frame: i,
                error_mm: [i as f32, 2.0, 3.0, 4.0],
                quality: [0.1, 0.2, 0.3, 1.0],
            })
            .collect(),
    );
    round_trip(
        (0..3)
            .map(|i| MotionRow {
                clip_id: "c".into(),
                frame: i,
                method: "stablehand".into(),
                state: [0.25; 108],
                joints: [i as f32; 96],
            })
            .collect(),
    );
    round_trip(vec![MetricsRow {
        clip_id: "c".into(),
        hand: "left".into(),
        protocol: "paper".into(),
        method: "stablehand".into(),
        pa_mpjpe_mm: Some(6.5),
        w_mpjpe_mm: None,
        wa_mpjpe_mm: Some(40.0),
        accel_err_m_s2: None,
        rte_pct: None,
        n_frames: 150,
    }]);
    round_trip(vec![
        Control::EndOfClip {
            clip_id: "c".into(),
        },
        Control::EndOfStream,
    ]);
}

#[test]
fn decoding_is_zero_copy() {
    let rows: Vec<_> = (0..64).map(|i| obs(i, "clip")).collect();
    let bytes = encode_stream(&[Observation::to_batch(&rows).unwrap()]).unwrap();
    let buffer = Buffer::from_vec(bytes);
    let (start, len) = (buffer.as_ptr() as usize, buffer.len());
    let batch = &decode_stream(buffer.clone()).unwrap()[0];
    let pose = batch
        .column_by_name("left_pose_cam")
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let values = pose
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap();
    let p = values.values().as_ptr() as usize;
    assert!(
        p >= start && p < start + len,
        "decoded column does not alias the input buffer"
    );
    assert_eq!(
        p % 64,
        start % 64 % 64,
        "body buffers keep the stream's 64-byte alignment"
    );
}

fn expect_err<R: Rows + std::fmt::Debug>(batch: &RecordBatch, needles: &[&str]) {
    let e = R::from_batch(batch).unwrap_err().to_string();
    for n in needles {
        assert!(e.contains(n), "expected '{n}' in: {e}");
    }
}

#[test]
fn bad_input_names_stream_field_clip_and_frame() {
    // NaN in a detected hand's pose: refused, with clip and frame.
    let mut rows: Vec<_> = (0..4).map(|i| obs(i, "clip-000007")).collect();
    rows[2].hands[0].pose_cam[10] = f32::NAN;
    expect_err::<Observation>(
        &Observation::to_batch(&rows).unwrap(),
        &["observations", "left_pose_cam", "clip-000007", "frame 2"],
    );
    // …but NaN in an undetected hand's pose is allowed (some estimators emit it).
    let mut ok: Vec<_> = (0..4).map(|i| obs(i, "c")).collect();
    ok[0].hands[1].pose_cam[0] = f32::NAN; // frame 0: right hand undetected
    assert!(Observation::from_batch(&Observation::to_batch(&ok).unwrap()).is_ok());
    // Confidence out of range.
    let mut rows: Vec<_> = (0..2).map(|i| obs(i, "c")).collect();
    rows[1].hands[0].confidence = 1.5;
    expect_err::<Observation>(
        &Observation::to_batch(&rows).unwrap(),
        &["left_confidence", "frame 1"],
    );
    // Quality outside [0, 1] and negative errors.
    let q = |e: f32, q: f32| {
        vec![QualityRow {
            clip_id: "c".into(),
            frame: 3,
            error_mm: [e, 0.0, 0.0, 0.0],
            quality: [q, 0.0, 0.0, 0.0],
        }]
    };
    expect_err::<QualityRow>(
        &QualityRow::to_batch(&q(1.0, 1.2)).unwrap(),
        &["quality", "frame 3"],
    );
    expect_err::<QualityRow>(&QualityRow::to_batch(&q(-1.0, 0.5)).unwrap(), &["error_mm"]);
    // A batch of another stream, and one from a future schema version.
    let motion = MotionRow::to_batch(&[MotionRow {
        clip_id: "c".into(),
        frame: 0,
        method: "m".into(),
        state: [0.0; 108],
        joints: [0.0; 96],
    }])
    .unwrap();
    expect_err::<QualityRow>(&motion, &["quality", "expected stream"]);
    let mut meta = motion.schema().metadata().clone();
    meta.insert("stablehand.version".to_string(), "2".to_string());
    let future = RecordBatch::try_new(
        Arc::new(motion.schema().as_ref().clone().with_metadata(meta)),
        motion.columns().to_vec(),
    )
    .unwrap();
    expect_err::<MotionRow>(&future, &["motion", "version"]);
    // Unknown control kind.
    let bogus = RecordBatch::try_new(
        Stream::Control.schema(),
        vec![
            Arc::new(arrow_array::StringArray::from(vec!["pause"])),
            Arc::new(arrow_array::StringArray::from(vec![None::<&str>])),
            Arc::new(arrow_array::StringArray::from(vec![None::<&str>])),
        ],
    )
    .unwrap();
    expect_err::<Control>(&bogus, &["control", "kind", "pause"]);
}

#[test]
fn wrong_width_is_a_schema_error() {
    let good = Stream::Quality.schema();
    let fields: Vec<_> = good
        .fields()
        .iter()
        .map(|f| {
            if f.name() == "quality" {
                Arc::new(quality_of_width(3))
            } else {
                f.clone()
            }
        })
        .collect();
    let schema = arrow_schema::Schema::new_with_metadata(fields, good.metadata().clone());
    let e = Stream::Quality.check(&schema).unwrap_err();
    assert!(matches!(e, SchemaError::Schema { .. }));
    assert!(e.to_string().contains("quality"), "{e}");
}

fn quality_of_width(n: i32) -> arrow_schema::Field {
    use arrow_schema::{DataType, Field};
    let item = Arc::new(Field::new_list_field(DataType::Float32, false));
    Field::new("quality", DataType::FixedSizeList(item, n), false)
}

#[test]
fn corrupt_ipc_bytes_are_an_error() {
    let bytes = encode_stream(&[Control::to_batch(&[Control::EndOfStream]).unwrap()]).unwrap();
    let cut = bytes[..bytes.len() / 2].to_vec();
    assert!(decode_stream(Buffer::from_vec(cut)).is_err());
    assert!(decode_stream(Buffer::from_vec(vec![0xff; 64])).is_err());
}

/// The parts a transport writes into shared memory are byte for byte the stream arrow's own
/// `StreamWriter` produces with the same options, and `write_parts` fills the destination exactly.
#[test]
fn encoded_parts_are_the_arrow_stream_writer_bytes() {
    use arrow_ipc::writer::{IpcWriteOptions, StreamWriter};
    use stablehand_schemas::ipc::{ALIGNMENT, encode_parts, parts_len, write_parts};
    let batches = [
        Observation::to_batch(&(0..7).map(|i| obs(i, "a")).collect::<Vec<_>>()).unwrap(),
        Observation::to_batch(&(7..20).map(|i| obs(i, "a")).collect::<Vec<_>>()).unwrap(),
    ];
    let opts = IpcWriteOptions::try_new(ALIGNMENT, false, arrow_ipc::MetadataVersion::V5).unwrap();
    let mut w =
        StreamWriter::try_new_with_options(Vec::new(), batches[0].schema_ref(), opts).unwrap();
    for b in &batches {
        w.write(b).unwrap();
    }
    w.finish().unwrap();
    let reference = w.into_inner().unwrap();

    let parts = encode_parts(&batches).unwrap();
    assert_eq!(parts_len(&parts), reference.len());
    let mut dst = vec![std::mem::MaybeUninit::<u8>::uninit(); reference.len()];
    write_parts(&parts, &mut dst).unwrap();
    let dst: Vec<u8> = dst
        .into_iter()
        .map(|b| unsafe { b.assume_init() })
        .collect();
    assert_eq!(dst, reference);
    assert!(write_parts(&parts, &mut [std::mem::MaybeUninit::uninit(); 3]).is_err());
    // A column buffer of the batch is one of the parts, uncopied.
    let values = batches[1].column(1).to_data().buffers()[0].as_ptr();
    assert!(parts.iter().any(|p| p.as_ptr() == values));
}

/// A null in a column the contract declares non-null is refused, naming the field and frame,
/// even when the sender's schema (wrongly) marks the column nullable.
#[test]
fn nulls_in_non_null_columns_are_refused() {
    let good = QualityRow::to_batch(&[
        QualityRow {
            clip_id: "c".into(),
            frame: 0,
            error_mm: [1.0; 4],
            quality: [0.5; 4],
        },
        QualityRow {
            clip_id: "c".into(),
            frame: 1,
            error_mm: [1.0; 4],
            quality: [0.5; 4],
        },
    ])
    .unwrap();
    let schema = good.schema();
    let fields: Vec<_> = schema
        .fields()
        .iter()
        .map(|f| Arc::new(f.as_ref().clone().with_nullable(true)))
        .collect();
    let loose = Arc::new(arrow_schema::Schema::new_with_metadata(
        fields,
        schema.metadata().clone(),
    ));
    let mut cols = good.columns().to_vec();
    cols[1] = Arc::new(arrow_array::UInt32Array::from(vec![Some(0), None]));
    let b = RecordBatch::try_new(loose.clone(), cols).unwrap();
    expect_err::<QualityRow>(&b, &["quality", "field 'frame'", "null"]);
    let mut cols = good.columns().to_vec();
    let item = Arc::new(arrow_schema::Field::new_list_field(
        arrow_schema::DataType::Float32,
        false,
    ));
    cols[3] = Arc::new(
        FixedSizeListArray::try_new(
            item,
            4,
            Arc::new(Float32Array::from(vec![0.5; 8])),
            Some(vec![true, false].into()),
        )
        .unwrap(),
    );
    let b = RecordBatch::try_new(loose, cols).unwrap();
    expect_err::<QualityRow>(&b, &["field 'quality'", "frame 1", "null"]);
}

/// The description other languages read is the schema: the same columns in the same order,
/// types and nullability, and every column documented.
#[test]
fn the_contract_description_is_the_schema() {
    use arrow_schema::DataType;
    for s in Stream::ALL {
        let schema = s.schema();
        let described = s.describe();
        assert_eq!(described.len(), schema.fields().len(), "{s:?}");
        for (c, f) in described.iter().zip(schema.fields()) {
            assert_eq!(c.name, f.name(), "{s:?}");
            assert_eq!(c.nullable, f.is_nullable(), "{s:?} {}", c.name);
            assert!(!c.doc.is_empty(), "{s:?} {}: no doc", c.name);
            let ty = match f.data_type() {
                DataType::Utf8 => "utf8".to_string(),
                DataType::UInt32 => "uint32".into(),
                DataType::Int64 => "int64".into(),
                DataType::Float32 => "float32".into(),
                DataType::Float64 => "float64".into(),
                DataType::Boolean => "bool".into(),
                DataType::FixedSizeList(i, w) if i.data_type() == &DataType::Float32 => {
                    format!("fixed_size_list<float32, {w}>")
                }
                DataType::List(i) if i.data_type() == &DataType::Float32 => "list<float32>".into(),
                other => panic!("{s:?} {}: unexpected type {other}", c.name),
            };
            assert_eq!(c.ty, ty, "{s:?} {}", c.name);
        }
        let mut names: Vec<_> = described.iter().map(|c| c.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(
            names.len(),
            described.len(),
            "{s:?}: a column declared twice"
        );
    }
}
