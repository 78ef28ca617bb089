//! NumPy `.npy` arrays (format versions 1–3): numeric, bool and fixed-width string dtypes,
//! either byte order, C or Fortran order (Fortran input is returned in C order).

use crate::DataError;

/// Element type of an array as stored on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    F64,
    F32,
    I64,
    I32,
    I16,
    I8,
    U64,
    U32,
    U16,
    U8,
    Bool,
    /// Fixed-width UTF-32 string of this many characters (`<U8`).
    Unicode(usize),
    /// Fixed-width byte string (`|S8`), read as Latin-1.
    Bytes(usize),
}

impl Dtype {
    fn size(self) -> usize {
        match self {
            Dtype::F64 | Dtype::I64 | Dtype::U64 => 8,
            Dtype::F32 | Dtype::I32 | Dtype::U32 => 4,
            Dtype::I16 | Dtype::U16 => 2,
            Dtype::I8 | Dtype::U8 | Dtype::Bool => 1,
            Dtype::Unicode(n) => 4 * n,
            Dtype::Bytes(n) => n,
        }
    }

    /// Parse a numpy type string (`'<f8'`, `'|b1'`, `'<U12'`, `'f4'`). Returns the type and
    /// whether it is big-endian.
    pub fn parse(descr: &str) -> Option<(Dtype, bool)> {
        let (big, rest) = match descr.as_bytes().first()? {
            b'<' | b'|' | b'=' => (false, &descr[1..]),
            b'>' => (true, &descr[1..]),
            _ => (false, descr),
        };
        let (kind, n) = rest.split_at(1);
        let n: usize = n.parse().ok()?;
        let dt = match (kind, n) {
            ("f", 8) => Dtype::F64,
            ("f", 4) => Dtype::F32,
            ("i", 8) => Dtype::I64,
            ("i", 4) => Dtype::I32,
            ("i", 2) => Dtype::I16,
            ("i", 1) => Dtype::I8,
            ("u", 8) => Dtype::U64,
            ("u", 4) => Dtype::U32,
            ("u", 2) => Dtype::U16,
            ("u", 1) => Dtype::U8,
            ("b", 1) => Dtype::Bool,
            ("U", n) => Dtype::Unicode(n),
            ("S", n) => Dtype::Bytes(n),
            _ => return None,
        };
        Some((dt, big))
    }

    fn descr(self) -> String {
        match self {
            Dtype::F64 => "<f8".into(),
            Dtype::F32 => "<f4".into(),
            Dtype::I64 => "<i8".into(),
            Dtype::I32 => "<i4".into(),
            Dtype::I16 => "<i2".into(),
            Dtype::I8 => "|i1".into(),
            Dtype::U64 => "<u8".into(),
            Dtype::U32 => "<u4".into(),
            Dtype::U16 => "<u2".into(),
            Dtype::U8 => "|u1".into(),
            Dtype::Bool => "|b1".into(),
            Dtype::Unicode(n) => format!("<U{n}"),
            Dtype::Bytes(n) => format!("|S{n}"),
        }
    }
}

/// Array contents: numbers (any numeric or bool dtype, widened to f64) or strings.
#[derive(Clone, Debug, PartialEq)]
pub enum Values {
    Num(Vec<f64>),
    Str(Vec<String>),
}

/// An n-dimensional array in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub dtype: Dtype,
    pub values: Values,
}

impl Array {
    pub fn f64(shape: &[usize], data: Vec<f64>) -> Self {
        Self::num(shape, Dtype::F64, data)
    }

    pub fn num(shape: &[usize], dtype: Dtype, data: Vec<f64>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Self {
            shape: shape.to_vec(),
            dtype,
            values: Values::Num(data),
        }
    }

    pub fn bools(shape: &[usize], data: &[bool]) -> Self {
        Self::num(
            shape,
            Dtype::Bool,
            data.iter().map(|&b| f64::from(u8::from(b))).collect(),
        )
    }

    pub fn string(s: &str) -> Self {
        Self {
            shape: vec![],
            dtype: Dtype::Unicode(s.chars().count().max(1)),
            values: Values::Str(vec![s.to_string()]),
        }
    }

    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Numeric contents, or `None` for string arrays.
    pub fn as_f64(&self) -> Option<&[f64]> {
        match &self.values {
            Values::Num(v) => Some(v),
            Values::Str(_) => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match &self.values {
            Values::Str(v) => v.first().map(String::as_str),
            Values::Num(_) => None,
        }
    }

    /// Decode raw little/big-endian element bytes in the given order.
    pub fn from_raw(
        shape: Vec<usize>,
        dtype: Dtype,
        big_endian: bool,
        fortran: bool,
        raw: &[u8],
    ) -> Result<Self, String> {
        let size = dtype.size();
        let n = shape
            .iter()
            .try_fold(1usize, |a, &s| a.checked_mul(s))
            .filter(|n| n.checked_mul(size).is_some())
            .ok_or_else(|| format!("array shape {shape:?} is too large"))?;
        if raw.len() < n * size {
            return Err(format!(
                "array data truncated: {} bytes for {n} elements of {size} bytes",
                raw.len()
            ));
        }
        let raw = &raw[..n * size];
        let values = match dtype {
            Dtype::Unicode(k) => Values::Str(
                raw.chunks(size)
                    .map(|c| {
                        c.chunks(4)
                            .map(|b| {
                                let b = [b[0], b[1], b[2], b[3]];
                                let u = if big_endian {
                                    u32::from_be_bytes(b)
                                } else {
                                    u32::from_le_bytes(b)
                                };
                                char::from_u32(u).unwrap_or('\u{fffd}')
                            })
                            .take(k)
                            .collect::<String>()
                            .trim_end_matches('\0')
                            .to_string()
                    })
                    .collect(),
            ),
            Dtype::Bytes(_) => Values::Str(
                raw.chunks(size)
                    .map(|c| {
                        c.iter()
                            .map(|&b| b as char)
                            .collect::<String>()
                            .trim_end_matches('\0')
                            .to_string()
                    })
                    .collect(),
            ),
            _ => Values::Num(
                raw.chunks(size)
                    .map(|c| decode_num(dtype, big_endian, c))
                    .collect(),
            ),
        };
        let mut a = Array {
            shape,
            dtype,
            values,
        };
        if fortran && a.shape.len() > 1 {
            a = a.fortran_to_c();
        }
        Ok(a)
    }

    fn fortran_to_c(self) -> Self {
        let shape = self.shape.clone();
        let n = self.len();
        // Element at C-index i has multi-index m; its Fortran offset is Σ m_k·Π_{j<k} shape_j.
        let perm: Vec<usize> = (0..n)
            .map(|mut i| {
                let mut off = 0;
                let mut stride = 1;
                let mut idx = vec![0; shape.len()];
                for k in (0..shape.len()).rev() {
                    idx[k] = i % shape[k];
                    i /= shape[k];
                }
                for k in 0..shape.len() {
                    off += idx[k] * stride;
                    stride *= shape[k];
                }
                off
            })
            .collect();
        let values = match self.values {
            Values::Num(v) => Values::Num(perm.iter().map(|&j| v[j]).collect()),
            Values::Str(v) => Values::Str(perm.iter().map(|&j| v[j].clone()).collect()),
        };
        Array { values, ..self }
    }

    fn raw_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.len() * self.dtype.size());
        match &self.values {
            Values::Num(v) => {
                for &x in v {
                    encode_num(self.dtype, x, &mut out);
                }
            }
            Values::Str(v) => {
                for s in v {
                    match self.dtype {
                        Dtype::Unicode(k) => {
                            let mut chars: Vec<u32> = s.chars().map(u32::from).take(k).collect();
                            chars.resize(k, 0);
                            chars
                                .iter()
                                .for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
                        }
                        Dtype::Bytes(k) => {
                            let mut b: Vec<u8> = s.bytes().take(k).collect();
                            b.resize(k, 0);
                            out.extend(b);
                        }
                        _ => unreachable!("string values always carry a string dtype"),
                    }
                }
            }
        }
        out
    }
}

fn decode_num(dtype: Dtype, big: bool, c: &[u8]) -> f64 {
    macro_rules! num {
        ($t:ty) => {{
            let b = c.try_into().expect("chunk has the dtype's size");
            (if big {
                <$t>::from_be_bytes(b)
            } else {
                <$t>::from_le_bytes(b)
            }) as f64
        }};
    }
    match dtype {
        Dtype::F64 => num!(f64),
        Dtype::F32 => num!(f32),
        Dtype::I64 => num!(i64),
        Dtype::I32 => num!(i32),
        Dtype::I16 => num!(i16),
        Dtype::I8 => c[0] as i8 as f64,
        Dtype::U64 => num!(u64),
        Dtype::U32 => num!(u32),
        Dtype::U16 => num!(u16),
        Dtype::U8 => c[0] as f64,
        Dtype::Bool => f64::from(u8::from(c[0] != 0)),
        Dtype::Unicode(_) | Dtype::Bytes(_) => f64::NAN,
    }
}

fn encode_num(dtype: Dtype, x: f64, out: &mut Vec<u8>) {
    match dtype {
        Dtype::F64 => out.extend_from_slice(&x.to_le_bytes()),
        Dtype::F32 => out.extend_from_slice(&(x as f32).to_le_bytes()),
        Dtype::I64 => out.extend_from_slice(&(x as i64).to_le_bytes()),
        Dtype::I32 => out.extend_from_slice(&(x as i32).to_le_bytes()),
        Dtype::I16 => out.extend_from_slice(&(x as i16).to_le_bytes()),
        Dtype::I8 => out.push(x as i8 as u8),
        Dtype::U64 => out.extend_from_slice(&(x as u64).to_le_bytes()),
        Dtype::U32 => out.extend_from_slice(&(x as u32).to_le_bytes()),
        Dtype::U16 => out.extend_from_slice(&(x as u16).to_le_bytes()),
        Dtype::U8 => out.push(x as u8),
        Dtype::Bool => out.push(u8::from(x != 0.0)),
        Dtype::Unicode(_) | Dtype::Bytes(_) => {}
    }
}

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
