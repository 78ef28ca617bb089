//! The wire format against real pyarrow: Python reads what Rust writes and Rust reads what
//! Python writes (tests/python/arrow_roundtrip.py).

use arrow_buffer::Buffer;
use stablehand_schemas::ipc::{decode_stream, encode_stream};
use stablehand_schemas::rows::{QualityRow, Rows};
use stablehand_tests::{python, scratch};

#[test]
fn pyarrow_reads_and_writes_the_wire_format() {
    let dir = scratch("arrow");
    let rows: Vec<QualityRow> = (0..3)
        .map(|i| QualityRow {
            clip_id: "clip-000042".into(),
            frame: i,
            error_mm: [10.0, 2.0, 30.0, 4.0],
            quality: [0.8, 0.6, 0.4, 0.2],
        })
        .collect();
    let (src, dst) = (dir.join("in.arrows"), dir.join("out.arrows"));
    std::fs::write(
        &src,
        encode_stream(&[QualityRow::to_batch(&rows).unwrap()]).unwrap(),
    )
    .unwrap();
    let out = python(
        "arrow_roundtrip.py",
        &[src.to_str().unwrap(), dst.to_str().unwrap()],
    );
    assert_eq!(out.trim(), "clip-000042");
    let batches = decode_stream(Buffer::from_vec(std::fs::read(&dst).unwrap())).unwrap();
    let back: Vec<QualityRow> = batches
        .iter()
        .flat_map(|b| QualityRow::from_batch(b).unwrap())
        .collect();
    assert_eq!(back.len(), 3);
    for (a, b) in back.iter().zip(&rows) {
        assert_eq!(a.frame, b.frame);
        for k in 0..4 {
            assert_eq!(a.quality[k], b.quality[k] / 2.0);
        }
    }
    std::fs::remove_dir_all(dir).unwrap();
}
