//! NumPy `.npy` arrays (format versions 1–3): numeric, bool and fixed-width string dtypes,
//! either byte order, C or Fortran order (Fortran input is returned in C order).
//!
//! Our own: the format is a header and raw bytes; the crates for it bring an array library of
//! their own, object arrays (ARCTIC's pickled dicts) need `crate::pickle` whatever reads the
//! header, and every error here names the file and the key.

use crate::DataError;
use crate::array::{Array, Dtype};

const MAGIC: &[u8] = b"\x93NUMPY";

/// A `.npy` file's header dict text and the data after it.
fn header(bytes: &[u8]) -> Result<(String, &[u8]), String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a .npy file (bad magic)".into());
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = bytes.get(start..start + hlen).ok_or("truncated header")?;
    Ok((
        String::from_utf8_lossy(header).into_owned(),
        &bytes[start + hlen..],
    ))
}

/// Parse a `.npy` file's bytes. `name` goes into error messages.
pub fn read_npy(bytes: &[u8], name: &str) -> Result<Array, DataError> {
    let bad = |why: String| DataError::Format {
        file: name.to_string(),
        why,
    };
    let (header, data) = header(bytes).map_err(bad)?;
    let descr = header_value(&header, "descr")
        .ok_or_else(|| bad(format!("no 'descr' in header {header}")))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let (dtype, big) =
        Dtype::parse(descr).ok_or_else(|| bad(format!("unsupported dtype '{descr}'")))?;
    let fortran = header_value(&header, "fortran_order").is_some_and(|v| v.starts_with("True"));
    let shape_s =
        header_value(&header, "shape").ok_or_else(|| bad("no 'shape' in header".into()))?;
    let shape = shape_s
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| bad(format!("bad shape {shape_s}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Array::from_raw(shape, dtype, big, fortran, data).map_err(bad)
}

/// A `.npy` file of `dtype=object` (what `np.save` writes for a dict or a list of objects): the
/// pickled array, decoded by the safe reader; [`crate::pickle::Value::object_items`] gives its
/// elements.
pub fn read_object_npy(bytes: &[u8], name: &str) -> Result<crate::pickle::Value, DataError> {
    let bad = |why: String| DataError::Format {
        file: name.to_string(),
        why,
    };
    let (header, data) = header(bytes).map_err(bad)?;
    let descr = header_value(&header, "descr").unwrap_or_default();
    if descr.trim_matches(|c| c == '\'' || c == '"') != "|O" {
        return Err(bad(format!("not an object array (dtype {descr})")));
    }
    crate::pickle::load(data).map_err(|e| bad(format!("pickle: {e}")))
}

/// The value text of `key` in a numpy header dict (`{'descr': '<f8', 'shape': (2, 3), }`).
fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

/// Serialise an array as `.npy` version 1.0 (C order, little-endian).
pub fn write_npy(a: &Array) -> Vec<u8> {
    let shape = match a.shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", a.shape[0]),
        _ => format!(
            "({})",
            a.shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        a.dtype.descr()
    );
    // Pad so that the data starts on a 64-byte boundary; the header ends with '\n'.
    let total = MAGIC.len() + 4 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(total + a.len() * a.dtype.size() + 64);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(a.raw_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn header_is_aligned_and_parsable() {
        let a = Array::f64(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let b = write_npy(&a);
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(read_npy(&b, "x").unwrap(), a);
    }

    #[test]
    fn strings_bools_and_scalars_round_trip() {
        for a in [
            Array::string("clip-000042"),
            Array::bools(&[4], &[true, false, true, true]),
            Array::num(&[], Dtype::I64, vec![7.0]),
            Array::num(&[3], Dtype::F32, vec![0.5, -1.25, 3.0]),
        ] {
            assert_eq!(read_npy(&write_npy(&a), "x").unwrap(), a);
        }
    }

    #[test]
    fn fortran_order_is_transposed_to_c() {
        // shape (2, 3) stored column-major: [[1,2,3],[4,5,6]] → bytes 1,4,2,5,3,6.
        let mut raw = Vec::new();
        for x in [1.0f64, 4.0, 2.0, 5.0, 3.0, 6.0] {
            raw.extend_from_slice(&x.to_le_bytes());
        }
        let a = Array::from_raw(vec![2, 3], Dtype::F64, false, true, &raw).unwrap();
        assert_eq!(a.as_f64().unwrap(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn malformed_files_are_errors() {
        assert!(
            read_npy(b"hello world", "f.npy")
                .unwrap_err()
                .to_string()
                .contains("f.npy")
        );
        let mut b = write_npy(&Array::f64(&[4], vec![1.0; 4]));
        b.truncate(b.len() - 8);
        assert!(
            read_npy(&b, "t.npy")
                .unwrap_err()
                .to_string()
                .contains("truncated")
        );
        let c = write_npy(&Array::f64(&[1], vec![1.0]));
        let s = String::from_utf8_lossy(&c).replace("<f8", "<c8");
        assert!(read_npy(s.as_bytes(), "c.npy").is_err());
    }

    proptest! {
        #[test]
        fn f64_round_trip(v in proptest::collection::vec(-1e9..1e9f64, 0..50)) {
            let a = Array::f64(&[v.len()], v);
            prop_assert_eq!(read_npy(&write_npy(&a), "p").unwrap(), a);
        }

        #[test]
        fn garbage_never_panics(b in proptest::collection::vec(any::<u8>(), 0..200)) {
            let mut bytes = MAGIC.to_vec();
            bytes.extend(b);
            let _ = read_npy(&bytes, "g");
        }
    }
}
