//! The n-dimensional array shared by the NumPy (`npy`, `npz`) and pickle readers: its element
//! types as stored on disk, its values, and their byte encodings.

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
    pub(crate) fn size(self) -> usize {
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
        // By characters, not bytes: the header is outside text and may not be ASCII.
        let mut chars = rest.chars();
        let kind = chars.next()?;
        let n: usize = chars.as_str().parse().ok()?;
        let dt = match (kind, n) {
            ('f', 8) => Dtype::F64,
            ('f', 4) => Dtype::F32,
            ('i', 8) => Dtype::I64,
            ('i', 4) => Dtype::I32,
            ('i', 2) => Dtype::I16,
            ('i', 1) => Dtype::I8,
            ('u', 8) => Dtype::U64,
            ('u', 4) => Dtype::U32,
            ('u', 2) => Dtype::U16,
            ('u', 1) => Dtype::U8,
            ('b', 1) => Dtype::Bool,
            ('U', n) => Dtype::Unicode(n),
            ('S', n) => Dtype::Bytes(n),
            _ => return None,
        };
        Some((dt, big))
    }

    pub(crate) fn descr(self) -> String {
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

    pub(crate) fn raw_bytes(&self) -> Vec<u8> {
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
