//! PyTorch `torch.save` checkpoints (`.pt`/`.pth`: a zip holding `<archive>/data.pkl` and one
//! member `<archive>/data/<key>` per tensor storage), read without executing anything.
//! Our own beside candle's `pickle` module, which reads tensors only: the released checkpoints'
//! non-tensor entries (arguments, step counts) are kept with their class name, and every error
//! names the checkpoint and the key.
//!
//! The pickle is decoded by [`crate::pickle`]; tensors are recognised from
//! `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, …)` (and
//! `_rebuild_parameter`), their storages from `persistent_load(('storage', torch.FloatStorage,
//! key, location, numel))`. Views with any strides are gathered into C order. What is neither a
//! tensor, a dict, a number nor a string is kept as [`PtValue::Other`] with its class name, so a
//! caller can say what it found instead of silently seeing nothing.

use crate::DataError;
use crate::pickle::{self, PERSISTENT_LOAD, Value};
use std::collections::HashMap;
use std::io::{Cursor, Read};
use std::path::Path;

/// Tensor elements in C order, in the dtype they were saved in.
#[derive(Clone, Debug, PartialEq)]
pub enum PtData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    I64(Vec<i64>),
}

#[derive(Clone, Debug, PartialEq)]
pub struct PtTensor {
    pub shape: Vec<usize>,
    pub data: PtData,
}

impl PtTensor {
    pub fn dtype_name(&self) -> &'static str {
        match self.data {
            PtData::F32(_) => "float32",
            PtData::F64(_) => "float64",
            PtData::I64(_) => "int64",
        }
    }

    /// The elements as f32 (f64 and int64 are converted).
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            PtData::F32(v) => v.clone(),
            PtData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            PtData::I64(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
}

/// A decoded object of a checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub enum PtValue {
    Tensor(PtTensor),
    /// A dict (or OrderedDict) with string keys, in stored order.
    Dict(Vec<(String, PtValue)>),
    Int(i64),
    Float(f64),
    Str(String),
    None,
    /// Anything else, described (`list`, `tuple`, or the class it was built from).
    Other(String),
}

impl PtValue {
    fn kind(&self) -> String {
        match self {
            PtValue::Tensor(t) => format!("a {} tensor {:?}", t.dtype_name(), t.shape),
            PtValue::Dict(_) => "a dict".into(),
            PtValue::Int(_) => "an int".into(),
            PtValue::Float(_) => "a float".into(),
            PtValue::Str(_) => "a string".into(),
            PtValue::None => "None".into(),
            PtValue::Other(what) => what.clone(),
        }
    }
}

/// A whole checkpoint file.
#[derive(Clone, Debug)]
pub struct PtFile {
    pub file: String,
    pub root: PtValue,
}

impl PtFile {
    pub fn read(path: &Path) -> Result<Self, DataError> {
        let bytes = crate::read_file(path)?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, DataError> {
        let bad = |why: String| DataError::Format {
            file: name.to_string(),
            why,
        };
        let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| {
            bad(format!(
                "not a PyTorch zip checkpoint ({e}); legacy (pre-1.6) and TorchScript files are not supported"
            ))
        })?;
        let names: Vec<String> = zip
            .file_names()
            .filter_map(|n| n.ok().map(|n| n.into_owned()))
            .collect();
        let pkl = names
            .iter()
            .find(|n| n.ends_with("data.pkl") && n.matches('/').count() == 1)
            .ok_or_else(|| bad("no <archive>/data.pkl member: not a torch.save file".into()))?
            .clone();
        let prefix = pkl.trim_end_matches("data.pkl").to_string();
        if let Some(order) = names.iter().find(|n| **n == format!("{prefix}byteorder")) {
            let order = member(&mut zip, bytes.len() as u64, order, name)?;
            if order != b"little" {
                return Err(bad(format!(
                    "byte order {:?} is not supported (little-endian only)",
                    String::from_utf8_lossy(&order)
                )));
            }
        }
        let value = pickle::load(&member(&mut zip, bytes.len() as u64, &pkl, name)?)
            .map_err(|e| bad(format!("{pkl}: {e}")))?;
        let mut reader = Storages {
            zip,
            len: bytes.len() as u64,
            prefix,
            file: name,
            cache: HashMap::new(),
        };
        let root = reader.convert(&value, 0).map_err(bad)?;
        Ok(Self {
            file: name.to_string(),
            root,
        })
    }

    /// The top-level entry `key` of a dict checkpoint.
    pub fn entry(&self, key: &str) -> Result<&PtValue, DataError> {
        match &self.root {
            PtValue::Dict(items) => items
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, v)| v)
                .ok_or_else(|| DataError::MissingKey {
                    file: self.file.clone(),
                    key: key.to_string(),
                }),
            other => Err(self.error(format!("holds {}, not a dict with '{key}'", other.kind()))),
        }
    }

    /// Top-level keys of a dict checkpoint.
    pub fn keys(&self) -> Vec<&str> {
        match &self.root {
            PtValue::Dict(items) => items.iter().map(|(k, _)| k.as_str()).collect(),
            _ => vec![],
        }
    }

    /// A state_dict: the dict at `key` (or the root), every value a tensor. An empty dict or a
    /// non-tensor value is an error naming it.
    pub fn state_dict(&self, key: Option<&str>) -> Result<Vec<(String, PtTensor)>, DataError> {
        let (value, what) = match key {
            Some(k) => (self.entry(k)?, format!("'{k}'")),
            None => (&self.root, "the file".to_string()),
        };
        let PtValue::Dict(items) = value else {
            return Err(self.error(format!("{what} holds {}, not a state_dict", value.kind())));
        };
        if items.is_empty() {
            return Err(self.error(format!("{what} is an empty state_dict")));
        }
        items
            .iter()
            .map(|(name, v)| match v {
                PtValue::Tensor(t) => Ok((name.clone(), t.clone())),
                other => Err(self.error(format!(
                    "{what}: '{name}' is {}, not a tensor",
                    other.kind()
                ))),
            })
            .collect()
    }

    /// The file's single tensor (`torch.save(tensor, path)`).
    pub fn tensor(&self) -> Result<&PtTensor, DataError> {
        match &self.root {
            PtValue::Tensor(t) => Ok(t),
            other => Err(self.error(format!("holds {}, not a tensor", other.kind()))),
        }
    }

    fn error(&self, why: String) -> DataError {
        DataError::Format {
            file: self.file.clone(),
            why,
        }
    }
}

/// Member `path` of an archive of `len` bytes.
fn member(
    zip: &mut zip::ZipArchive<Cursor<&[u8]>>,
    len: u64,
    path: &str,
    file: &str,
) -> Result<Vec<u8>, DataError> {
    let bad = |why: String| DataError::Format {
        file: file.to_string(),
        why,
    };
    let mut m = zip
        .by_name(path)
        .map_err(|e| bad(format!("member {path}: {e}")))?;
    // torch.save stores its records uncompressed, so a member is never larger than the archive:
    // neither a declared size nor a decompression can make us allocate more than the file.
    if m.compression() != zip::CompressionMethod::Stored {
        return Err(bad(format!(
            "member {path} is compressed ({:?}): not written by torch.save",
            m.compression()
        )));
    }
    let limit = m.compressed_size().min(len);
    let mut out = Vec::with_capacity(m.size().min(limit) as usize);
    (&mut m)
        .take(limit)
        .read_to_end(&mut out)
        .map_err(|e| bad(format!("member {path}: {e}")))?;
    Ok(out)
}

/// Element type of a `torch.<Name>Storage`.
#[derive(Clone, Copy)]
enum Elem {
    F32,
    F64,
    I64,
}

impl Elem {
    fn of(storage_class: &str) -> Result<Self, String> {
        match storage_class {
            "FloatStorage" => Ok(Elem::F32),
            "DoubleStorage" => Ok(Elem::F64),
            "LongStorage" => Ok(Elem::I64),
            other => Err(format!(
                "tensor storage {other} is not supported (float32, float64 and int64 are)"
            )),
        }
    }

    fn size(self) -> usize {
        match self {
            Elem::F32 => 4,
            Elem::F64 | Elem::I64 => 8,
        }
    }
}

struct Storages<'a> {
    zip: zip::ZipArchive<Cursor<&'a [u8]>>,
    /// The archive's length: no member can be larger.
    len: u64,
    prefix: String,
    file: &'a str,
    cache: HashMap<String, Vec<u8>>,
}

const MAX_DEPTH: usize = 64;
/// Elements of one tensor (a stride-0 view of a tiny storage could otherwise ask for any size).
const MAX_ELEMENTS: usize = 1 << 31;

impl Storages<'_> {
    fn convert(&mut self, v: &Value, depth: usize) -> Result<PtValue, String> {
        if depth > MAX_DEPTH {
            return Err("objects nested too deeply".into());
        }
        Ok(match v {
            Value::None => PtValue::None,
            Value::Bool(b) => PtValue::Int(i64::from(*b)),
            Value::Int(i) => PtValue::Int(*i),
            Value::Float(f) => PtValue::Float(*f),
            Value::Str(s) => PtValue::Str(s.clone()),
            Value::Bytes(_) => PtValue::Other("bytes".into()),
            Value::Tuple(_) => PtValue::Other("a tuple".into()),
            Value::List(_) => PtValue::Other("a list".into()),
            Value::Global(m, n) => PtValue::Other(format!("the global {m}.{n}")),
            Value::Dict(d) => {
                let mut items = Vec::new();
                for (k, v) in d.borrow().iter() {
                    let key = match k {
                        Value::Str(s) => s.clone(),
                        Value::Int(i) => i.to_string(),
                        _ => return Err("a dict key is neither a string nor an int".into()),
                    };
                    let value = self
                        .convert(v, depth + 1)
                        .map_err(|e| format!("'{key}': {e}"))?;
                    items.push((key, value));
                }
                PtValue::Dict(items)
            }
            Value::Object(o) => {
                let o = o.borrow();
                let Value::Global(m, n) = &o.callable else {
                    return Ok(PtValue::Other("an object".into()));
                };
                match (m.as_str(), n.as_str()) {
                    ("torch._utils", "_rebuild_tensor_v2") => {
                        PtValue::Tensor(self.tensor(&o.args)?)
                    }
                    ("torch._utils", "_rebuild_parameter")
                    | ("torch._utils", "_rebuild_parameter_with_state") => match o.args.first() {
                        Some(data) => self.convert(data, depth + 1)?,
                        None => return Err("_rebuild_parameter without data".into()),
                    },
                    _ => PtValue::Other(format!("an object of {m}.{n}")),
                }
            }
        })
    }

    /// `_rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, hooks, …)`.
    fn tensor(&mut self, args: &[Value]) -> Result<PtTensor, String> {
        let [storage, offset, size, stride, ..] = args else {
            return Err("_rebuild_tensor_v2 with too few arguments".into());
        };
        let ints = |v: &Value, what: &str| -> Result<Vec<usize>, String> {
            match v {
                Value::Tuple(items) => items
                    .iter()
                    .map(|i| {
                        i.as_int()
                            .and_then(|i| usize::try_from(i).ok())
                            .ok_or(format!("tensor {what} is not a tuple of non-negative ints"))
                    })
                    .collect(),
                _ => Err(format!("tensor {what} is not a tuple")),
            }
        };
        let shape = ints(size, "size")?;
        let stride = ints(stride, "stride")?;
        if stride.len() != shape.len() {
            return Err(format!(
                "tensor size {shape:?} and stride {stride:?} differ in rank"
            ));
        }
        let offset = offset
            .as_int()
            .and_then(|i| usize::try_from(i).ok())
            .ok_or("tensor storage offset is not a non-negative int")?;
        let (elem, key) = storage_id(storage)?;
        let raw = self.storage(&key)?;
        let count = raw.len() / elem.size();
        let numel = shape
            .iter()
            .try_fold(1usize, |a, &s| a.checked_mul(s))
            .ok_or("tensor shape overflows")?;
        if numel > MAX_ELEMENTS {
            return Err(format!(
                "tensor of shape {shape:?} has {numel} elements, more than {MAX_ELEMENTS}"
            ));
        }
        // The last element a view touches must lie inside its storage.
        let last = shape
            .iter()
            .zip(&stride)
            .try_fold(offset, |a, (&s, &st)| {
                a.checked_add(s.saturating_sub(1).checked_mul(st)?)
            })
            .ok_or("tensor view overflows")?;
        if numel > 0 && last >= count {
            return Err(format!(
                "tensor view {shape:?} (stride {stride:?}, offset {offset}) reaches past its storage of {count} elements"
            ));
        }
        let index = gather_index(&shape, &stride, offset, numel);
        let read = |i: usize| &raw[i * elem.size()..(i + 1) * elem.size()];
        let data = match elem {
            Elem::F32 => PtData::F32(
                index
                    .map(|i| f32::from_le_bytes(read(i).try_into().unwrap_or([0; 4])))
                    .collect(),
            ),
            Elem::F64 => PtData::F64(
                index
                    .map(|i| f64::from_le_bytes(read(i).try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            Elem::I64 => PtData::I64(
                index
                    .map(|i| i64::from_le_bytes(read(i).try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
        };
        Ok(PtTensor { shape, data })
    }

    fn storage(&mut self, key: &str) -> Result<&Vec<u8>, String> {
        if !self.cache.contains_key(key) {
            let path = format!("{}data/{key}", self.prefix);
            let bytes = member(&mut self.zip, self.len, &path, self.file).map_err(|e| match e {
                DataError::Format { why, .. } => why,
                other => other.to_string(),
            })?;
            self.cache.insert(key.to_string(), bytes);
        }
        Ok(&self.cache[key])
    }
}

/// `persistent_load(('storage', torch.FloatStorage, key, location, numel))` → (dtype, key).
fn storage_id(v: &Value) -> Result<(Elem, String), String> {
    let not = || "a tensor's storage is not a persistent storage reference".to_string();
    let Value::Object(o) = v else {
        return Err(not());
    };
    let o = o.borrow();
    match &o.callable {
        Value::Global(_, n) if n == PERSISTENT_LOAD => {}
        _ => return Err(not()),
    }
    let Some(Value::Tuple(pid)) = o.args.first() else {
        return Err(not());
    };
    match pid.as_slice() {
        [tag, Value::Global(_, class), key, ..] if tag.as_str().as_deref() == Some("storage") => {
            let key = key.as_str().ok_or_else(not)?;
            Ok((Elem::of(class)?, key))
        }
        _ => Err(not()),
    }
}

/// Storage indices of a strided view's elements in C order.
fn gather_index(
    shape: &[usize],
    stride: &[usize],
    offset: usize,
    numel: usize,
) -> impl Iterator<Item = usize> {
    let (shape, stride) = (shape.to_vec(), stride.to_vec());
    let mut idx = vec![0usize; shape.len()];
    (0..numel).map(move |k| {
        if k > 0 {
            for d in (0..shape.len()).rev() {
                idx[d] += 1;
                if idx[d] < shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        offset + idx.iter().zip(&stride).map(|(i, s)| i * s).sum::<usize>()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_transposed_view_is_gathered_in_c_order() {
        // A [2,3] tensor stored as its transpose: stride (1, 2).
        let got: Vec<usize> = gather_index(&[2, 3], &[1, 2], 1, 6).collect();
        assert_eq!(got, vec![1, 3, 5, 2, 4, 6]);
    }

    #[test]
    fn what_is_not_a_zip_checkpoint_is_named_in_the_error() {
        let err = PtFile::from_bytes(b"not a zip", "x.pt")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("x.pt") && err.contains("not a PyTorch zip"),
            "{err}"
        );
    }
}
