//! A small, safe Python pickle reader (protocols 0–5, no code execution) for the data files of
//! this field: MANO model pickles (numpy arrays, chumpy `Ch` objects, scipy sparse matrices) and
//! ARCTIC's `*.mano.npy` / `*.egocam.dist.npy` (pickled dicts saved through `np.save`).
//!
//! Classes are never imported: `GLOBAL` pushes a name, `REDUCE`/`NEWOBJ`/`BUILD` record the
//! call and state, and [`Value::to_array`] recognises the few shapes we need.

use crate::array::{Array, Dtype};
use std::cell::RefCell;
use std::rc::Rc;

/// A decoded pickle value. Containers and objects are shared so that memoised references see
/// later mutation (`SETITEMS` after `BINPUT`, `BUILD` on a memoised object), as in Python.
#[derive(Clone, Debug)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    /// Python 3 `str`.
    Str(String),
    /// Python 3 `bytes`, or a Python 2 `str` (raw bytes).
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Rc<RefCell<Vec<Value>>>),
    Dict(Rc<RefCell<Vec<(Value, Value)>>>),
    /// A `module.name` reference pushed by `GLOBAL`/`STACK_GLOBAL`.
    Global(String, String),
    Object(Rc<RefCell<Object>>),
}

/// The result of calling `callable(*args)` (REDUCE/NEWOBJ), plus the `BUILD` state if any.
#[derive(Clone, Debug)]
pub struct Object {
    pub callable: Value,
    pub args: Vec<Value>,
    pub state: Option<Value>,
}

impl Value {
    pub fn as_str(&self) -> Option<String> {
        match self {
            Value::Str(s) => Some(s.clone()),
            Value::Bytes(b) => Some(b.iter().map(|&c| c as char).collect()),
            _ => None,
        }
    }

    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    /// `dict[key]` for a string key (Python 2 byte-string keys match too).
    pub fn get(&self, key: &str) -> Option<Value> {
        match self {
            Value::Dict(d) => d
                .borrow()
                .iter()
                .find(|(k, _)| k.as_str().as_deref() == Some(key))
                .map(|(_, v)| v.clone()),
            _ => None,
        }
    }

    /// A nested dict entry by dotted path (`right.rot` is `dict["right"]["rot"]`).
    pub fn get_path(&self, path: &str) -> Option<Value> {
        path.split('.').try_fold(self.clone(), |v, key| v.get(key))
    }

    /// Keys of a dict, as strings.
    pub fn keys(&self) -> Vec<String> {
        match self {
            Value::Dict(d) => d.borrow().iter().filter_map(|(k, _)| k.as_str()).collect(),
            _ => vec![],
        }
    }

    fn items(&self) -> Option<Vec<Value>> {
        match self {
            Value::Tuple(v) => Some(v.clone()),
            Value::List(v) => Some(v.borrow().clone()),
            _ => None,
        }
    }

    /// The class name an object was made from (`numpy.ndarray`, `chumpy.ch.Ch`, …), looking
    /// through `copy_reg._reconstructor(cls, base, state)` and `_reconstruct(cls, …)`.
    pub fn class_name(&self) -> Option<String> {
        let Value::Object(o) = self else { return None };
        let o = o.borrow();
        let Value::Global(m, n) = &o.callable else {
            return None;
        };
        match n.as_str() {
            "_reconstructor" | "_reconstruct" | "__newobj__" => match o.args.first() {
                Some(Value::Global(m2, n2)) => Some(format!("{m2}.{n2}")),
                _ => Some(format!("{m}.{n}")),
            },
            _ => Some(format!("{m}.{n}")),
        }
    }

    fn state(&self) -> Option<Value> {
        match self {
            Value::Object(o) => o.borrow().state.clone(),
            _ => None,
        }
    }

    /// The elements of a numpy object array (`dtype=object`, e.g. the 0-d array `np.save` makes
    /// of a dict), in C order.
    pub fn object_items(&self) -> Result<Vec<Value>, String> {
        if !self.class_name().unwrap_or_default().ends_with("ndarray") {
            return Err("not a numpy array".into());
        }
        let mut items = self
            .state()
            .and_then(|s| s.items())
            .ok_or("ndarray without a state tuple")?;
        match items.pop() {
            Some(Value::List(l)) => Ok(l.borrow().clone()),
            _ => Err("not an object array (its data is not a list)".into()),
        }
    }

    /// Interpret as an array: a numpy `ndarray`, a chumpy `Ch` wrapping one (its `x`), a scipy
    /// sparse CSC/CSR matrix (densified), or a (nested) list of numbers.
    pub fn to_array(&self) -> Result<Array, String> {
        self.to_array_depth(0)
    }

    fn to_array_depth(&self, depth: usize) -> Result<Array, String> {
        if depth > 8 {
            return Err("object nesting too deep".into());
        }
        let class = self.class_name().unwrap_or_default();
        if class.ends_with("ndarray") {
            return ndarray_from_state(&self.state().ok_or("ndarray without state")?);
        }
        if class.contains("sparse") {
            return sparse_to_dense(&self.state().ok_or("sparse matrix without state")?, &class);
        }
        if let Some(state) = self.state() {
            // chumpy Ch and similar wrappers keep the array in their __dict__ as 'x'.
            if let Some(x) = state.get("x") {
                return x.to_array_depth(depth + 1);
            }
            return Err(format!(
                "don't know how to read an array from a {class} object (state keys {:?})",
                state.keys()
            ));
        }
        match self {
            Value::Int(_) | Value::Float(_) | Value::Bool(_) => {
                Ok(Array::f64(&[], vec![number(self).unwrap_or(f64::NAN)]))
            }
            Value::List(_) | Value::Tuple(_) => {
                let items = self.items().unwrap_or_default();
                let rows: Vec<Array> = items
                    .iter()
                    .map(|v| v.to_array_depth(depth + 1))
                    .collect::<Result<_, _>>()?;
                let inner = rows.first().map(|r| r.shape.clone()).unwrap_or_default();
                if rows.iter().any(|r| r.shape != inner) {
                    return Err("ragged nested list".into());
                }
                let mut shape = vec![rows.len()];
                shape.extend(inner);
                let data = rows
                    .iter()
                    .flat_map(|r| r.as_f64().unwrap_or(&[]).to_vec())
                    .collect();
                Ok(Array::f64(&shape, data))
            }
            _ => Err(format!("not an array: {}", self.kind())),
        }
    }

    fn kind(&self) -> String {
        match self {
            Value::Object(_) => format!("object of {}", self.class_name().unwrap_or_default()),
            Value::Dict(_) => "dict".into(),
            Value::Str(_) | Value::Bytes(_) => "string".into(),
            Value::None => "None".into(),
            other => format!("{other:?}").chars().take(40).collect(),
        }
    }
}

fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Int(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        Value::Bool(b) => Some(f64::from(u8::from(*b))),
        _ => None,
    }
}

/// ndarray state: (version, shape, dtype, is_fortran, rawdata) — or without the version.
fn ndarray_from_state(state: &Value) -> Result<Array, String> {
    let mut items = state.items().ok_or("ndarray state is not a tuple")?;
    if items.len() == 5 {
        items.remove(0);
    }
    let [shape, dtype, fortran, raw] =
        <[Value; 4]>::try_from(items).map_err(|_| "ndarray state has the wrong arity")?;
    let shape: Vec<usize> = shape
        .items()
        .ok_or("ndarray shape is not a tuple")?
        .iter()
        .map(|d| {
            d.as_int()
                .and_then(|i| usize::try_from(i).ok())
                .ok_or("bad dimension")
        })
        .collect::<Result<_, _>>()?;
    // dtype: numpy.dtype('f8', False, True) with BUILD state (3, '<', …).
    let Value::Object(d) = &dtype else {
        return Err("ndarray dtype is not an object".into());
    };
    let d = d.borrow();
    let code = d
        .args
        .first()
        .and_then(Value::as_str)
        .ok_or("dtype without type code")?;
    let order = d
        .state
        .as_ref()
        .and_then(Value::items)
        .and_then(|s| s.get(1).and_then(Value::as_str))
        .unwrap_or_else(|| "<".into());
    let (dt, _) = Dtype::parse(&code).ok_or_else(|| format!("unsupported dtype '{code}'"))?;
    let raw = match raw {
        Value::Bytes(b) => b,
        Value::Str(s) => s.chars().map(|c| c as u32 as u8).collect(),
        Value::List(_) => return Err("object arrays are not supported".into()),
        _ => return Err("ndarray data is not bytes".into()),
    };
    let fortran = fortran.as_int().unwrap_or(0) != 0;
    Array::from_raw(shape, dt, order == ">", fortran, &raw)
}

/// scipy.sparse csc/csr matrix state (`__dict__` with `data`, `indices`, `indptr`, `_shape`).
fn sparse_to_dense(state: &Value, class: &str) -> Result<Array, String> {
    let field = |k: &str| -> Result<Vec<f64>, String> {
        let a = state
            .get(k)
            .ok_or_else(|| format!("sparse matrix without '{k}'"))?
            .to_array()?;
        Ok(a.as_f64().ok_or("non-numeric sparse field")?.to_vec())
    };
    let shape_v = state
        .get("_shape")
        .or_else(|| state.get("shape"))
        .ok_or("sparse matrix without shape")?;
    let dims: Vec<usize> = shape_v
        .items()
        .ok_or("sparse shape is not a tuple")?
        .iter()
        .filter_map(|d| d.as_int().and_then(|i| usize::try_from(i).ok()))
        .collect();
    let [rows, cols] = <[usize; 2]>::try_from(dims).map_err(|_| "sparse shape must be 2-D")?;
    let (data, indices, indptr) = (field("data")?, field("indices")?, field("indptr")?);
    let csc = class.contains("csc");
    let outer = if csc { cols } else { rows };
    if indptr.len() != outer + 1 || data.len() != indices.len() {
        return Err("inconsistent sparse matrix arrays".into());
    }
    let mut dense = vec![0.0; rows.checked_mul(cols).ok_or("sparse shape too large")?];
    for o in 0..outer {
        let (a, b) = (indptr[o] as usize, indptr[o + 1] as usize);
        for k in a..b.min(data.len()) {
            let inner = indices[k] as usize;
            let (r, c) = if csc { (inner, o) } else { (o, inner) };
            if r >= rows || c >= cols {
                return Err("sparse index out of range".into());
            }
            dense[r * cols + c] += data[k];
        }
    }
    Ok(Array::f64(&[rows, cols], dense))
}

/// Decode a pickle stream.
pub fn load(bytes: &[u8]) -> Result<Value, String> {
    Machine {
        b: bytes,
        pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: Default::default(),
    }
    .run()
}

struct Machine<'a> {
    b: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: std::collections::HashMap<u64, Value>,
}

impl<'a> Machine<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or("pickle truncated")?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<usize, String> {
        Ok(self.take(1)?[0] as usize)
    }
    fn u32(&mut self) -> Result<usize, String> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
    }
    fn u64(&mut self) -> Result<usize, String> {
        let s = self.take(8)?;
        usize::try_from(u64::from_le_bytes(s.try_into().map_err(|_| "bad length")?))
            .map_err(|_| "length too large".into())
    }
    fn line(&mut self) -> Result<String, String> {
        let rest = &self.b[self.pos..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or("pickle truncated (no newline)")?;
        let s = String::from_utf8_lossy(&rest[..n]).into_owned();
        self.pos += n + 1;
        Ok(s)
    }
    fn pop(&mut self) -> Result<Value, String> {
        self.stack
            .pop()
            .ok_or_else(|| "pickle stack underflow".into())
    }
    fn pop_mark(&mut self) -> Result<Vec<Value>, String> {
        let m = self.marks.pop().ok_or("pickle MARK missing")?;
        if m > self.stack.len() {
            return Err("pickle MARK beyond stack".into());
        }
        Ok(self.stack.split_off(m))
    }
    fn top(&mut self) -> Result<&mut Value, String> {
        self.stack
            .last_mut()
            .ok_or_else(|| "pickle stack underflow".into())
    }
    fn memo_put(&mut self, key: u64) -> Result<(), String> {
        let v = self.stack.last().ok_or("pickle stack underflow")?.clone();
        self.memo.insert(key, v);
        Ok(())
    }
    fn memo_get(&mut self, key: u64) -> Result<(), String> {
        let v = self
            .memo
            .get(&key)
            .ok_or_else(|| format!("pickle memo key {key} missing"))?
            .clone();
        self.stack.push(v);
        Ok(())
    }

    fn run(mut self) -> Result<Value, String> {
        loop {
            let op = self.u8()? as u8;
            match op {
                0x80 => {
                    self.u8()?;
                } // PROTO
                0x95 => {
                    self.take(8)?;
                } // FRAME
                b'.' => return self.pop(),
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.stack.push(v);
                }
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'J' => {
                    let s = self.take(4)?;
                    self.stack.push(Value::Int(
                        i32::from_le_bytes([s[0], s[1], s[2], s[3]]) as i64
                    ));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Value::Int(v as i64));
                }
                b'M' => {
                    let s = self.take(2)?;
                    self.stack
                        .push(Value::Int(u16::from_le_bytes([s[0], s[1]]) as i64));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? } else { self.u32()? };
                    let s = self.take(n)?;
                    if n > 8 {
                        return Err("integer too large".into());
                    }
                    let mut v: i64 = 0;
                    for (i, &byte) in s.iter().enumerate() {
                        v |= (byte as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.stack.push(Value::Int(v));
                }
                b'I' | b'L' => {
                    let l = self.line()?;
                    let l = l.trim_end_matches('L');
                    self.stack.push(match l {
                        "01" => Value::Bool(true),
                        "00" => Value::Bool(false),
                        _ => Value::Int(l.parse().map_err(|_| format!("bad INT '{l}'"))?),
                    });
                }
                b'G' => {
                    let s = self.take(8)?;
                    self.stack.push(Value::Float(f64::from_be_bytes(
                        s.try_into().map_err(|_| "bad float")?,
                    )));
                }
                b'F' => {
                    let l = self.line()?;
                    self.stack.push(Value::Float(
                        l.parse().map_err(|_| format!("bad FLOAT '{l}'"))?,
                    ));
                }
                b'T' | b'U' => {
                    let n = if op == b'T' { self.u32()? } else { self.u8()? };
                    let s = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(s));
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'B' => self.u32()?,
                        b'C' => self.u8()?,
                        _ => self.u64()?,
                    };
                    let s = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(s));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32()?,
                        0x8c => self.u8()?,
                        _ => self.u64()?,
                    };
                    let s = String::from_utf8_lossy(self.take(n)?).into_owned();
                    self.stack.push(Value::Str(s));
                }
                b'S' => {
                    let l = self.line()?;
                    let s = l.trim().trim_matches(|c| c == '\'' || c == '"');
                    self.stack.push(Value::Bytes(s.as_bytes().to_vec()));
                }
                b'V' => {
                    let l = self.line()?;
                    self.stack.push(Value::Str(l));
                }
                b']' => self.stack.push(Value::List(Default::default())),
                b'}' => self.stack.push(Value::Dict(Default::default())),
                b')' => self.stack.push(Value::Tuple(vec![])),
                0x8f => self.stack.push(Value::List(Default::default())), // EMPTY_SET as a list
                b'l' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::List(Rc::new(RefCell::new(items))));
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::List(Rc::new(RefCell::new(items))));
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err("pickle stack underflow".into());
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Value::Tuple(items));
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let pairs = pairs(items)?;
                    self.stack.push(Value::Dict(Rc::new(RefCell::new(pairs))));
                }
                b'a' => {
                    let v = self.pop()?;
                    match self.top()? {
                        Value::List(l) => l.borrow_mut().push(v),
                        _ => return Err("APPEND to a non-list".into()),
                    }
                }
                b'e' | 0x90 => {
                    let items = self.pop_mark()?;
                    match self.top()? {
                        Value::List(l) => l.borrow_mut().extend(items),
                        _ => return Err("APPENDS to a non-list".into()),
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    match self.top()? {
                        Value::Dict(d) => d.borrow_mut().push((k, v)),
                        _ => return Err("SETITEM on a non-dict".into()),
                    }
                }
                b'u' => {
                    let items = pairs(self.pop_mark()?)?;
                    match self.top()? {
                        Value::Dict(d) => d.borrow_mut().extend(items),
                        _ => return Err("SETITEMS on a non-dict".into()),
                    }
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.stack.push(Value::Global(module, name));
                }
                0x93 => {
                    let name = self
                        .pop()?
                        .as_str()
                        .ok_or("STACK_GLOBAL name is not a string")?;
                    let module = self
                        .pop()?
                        .as_str()
                        .ok_or("STACK_GLOBAL module is not a string")?;
                    self.stack.push(Value::Global(module, name));
                }
                b'R' | 0x81 => {
                    let args = self
                        .pop()?
                        .items()
                        .ok_or("REDUCE/NEWOBJ args are not a tuple")?;
                    let callable = self.pop()?;
                    self.stack.push(reduce(callable, args));
                }
                0x92 => {
                    let _kwargs = self.pop()?;
                    let args = self
                        .pop()?
                        .items()
                        .ok_or("NEWOBJ_EX args are not a tuple")?;
                    let callable = self.pop()?;
                    self.stack.push(reduce(callable, args));
                }
                b'o' => {
                    let mut items = self.pop_mark()?;
                    if items.is_empty() {
                        return Err("OBJ without a class".into());
                    }
                    let callable = items.remove(0);
                    self.stack.push(reduce(callable, items));
                }
                b'i' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let items = self.pop_mark()?;
                    self.stack.push(reduce(Value::Global(module, name), items));
                }
                b'b' => {
                    let state = self.pop()?;
                    match self.top()? {
                        Value::Object(o) => o.borrow_mut().state = Some(state),
                        // An OrderedDict's instance attributes (a state_dict's `_metadata`).
                        Value::Dict(_) => {}
                        _ => return Err("BUILD on a non-object".into()),
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    self.stack.push(reduce(
                        Value::Global("pickle".into(), PERSISTENT_LOAD.into()),
                        vec![pid],
                    ));
                }
                b'p' => {
                    let k = self.line()?.parse().map_err(|_| "bad PUT")?;
                    self.memo_put(k)?;
                }
                b'q' => {
                    let k = self.u8()? as u64;
                    self.memo_put(k)?;
                }
                b'r' => {
                    let k = self.u32()? as u64;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = self.memo.len() as u64;
                    self.memo_put(k)?;
                }
                b'g' => {
                    let k = self.line()?.parse().map_err(|_| "bad GET")?;
                    self.memo_get(k)?;
                }
                b'h' => {
                    let k = self.u8()? as u64;
                    self.memo_get(k)?;
                }
                b'j' => {
                    let k = self.u32()? as u64;
                    self.memo_get(k)?;
                }
                other => {
                    return Err(format!(
                        "unsupported pickle opcode 0x{other:02x} at byte {}",
                        self.pos - 1
                    ));
                }
            }
        }
    }
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, String> {
    if !items.len().is_multiple_of(2) {
        return Err("odd number of dict items".into());
    }
    let mut it = items.into_iter();
    let mut out = Vec::new();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

/// The callable name recorded for `BINPERSID` (`persistent_load(pid)`): PyTorch's zip
/// checkpoints refer to tensor storages this way ([`crate::torch_pt`]).
pub const PERSISTENT_LOAD: &str = "persistent_load";

/// `callable(*args)`: evaluated for the one function whose result we need as data
/// (`_codecs.encode(s, 'latin1')`, how Python 3 protocol-2 pickles carry bytes); everything else
/// becomes an inert [`Object`].
fn reduce(callable: Value, args: Vec<Value>) -> Value {
    if let Value::Global(m, n) = &callable {
        if m == "_codecs"
            && n == "encode"
            && let Some(Value::Str(s)) = args.first()
        {
            return Value::Bytes(s.chars().map(|c| c as u32 as u8).collect());
        }
        // `collections.OrderedDict()` (PyTorch state_dicts): a dict that SETITEMS then fills.
        if m == "collections" && n == "OrderedDict" && args.is_empty() {
            return Value::Dict(Default::default());
        }
    }
    Value::Object(Rc::new(RefCell::new(Object {
        callable,
        args,
        state: None,
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Python 2 protocol-2 pickle of `{'a': numpy.array([1.5, -2.0])}` as MANO's files are
    /// written (`copy_reg`-era names, raw data as a byte string), assembled by hand.
    fn py2_array_pickle() -> Vec<u8> {
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'U', 1, b'a'];
        p.extend(b"cnumpy.core.multiarray\n_reconstruct\nq\x01cnumpy\nndarray\nq\x02K\x00\x85U\x01b\x87R");
        p.extend(b"(K\x01K\x02\x85cnumpy\ndtype\nU\x02f8K\x00K\x01\x87R(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb");
        p.extend(b"\x89U\x10");
        p.extend(1.5f64.to_le_bytes());
        p.extend((-2.0f64).to_le_bytes());
        p.extend(b"tbs.");
        p
    }

    #[test]
    fn reads_a_python2_numpy_array() {
        let v = load(&py2_array_pickle()).unwrap();
        let a = v.get("a").unwrap().to_array().unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.as_f64().unwrap(), &[1.5, -2.0]);
    }

    #[test]
    fn truncation_and_garbage_are_errors_not_panics() {
        let p = py2_array_pickle();
        for cut in 0..p.len() {
            let _ = load(&p[..cut]);
        }
        assert!(load(&p[..p.len() - 3]).is_err());
        assert!(load(b"\x80\x02\xff").unwrap_err().contains("opcode"));
    }

    #[test]
    fn memoised_containers_see_later_items() {
        // EMPTY_LIST, BINPUT 0, MARK, K1, K2, APPENDS, POP, BINGET 0, STOP
        let v = load(b"\x80\x02]q\x00(K\x01K\x02e0h\x00.").unwrap();
        assert_eq!(v.to_array().unwrap().as_f64().unwrap(), &[1.0, 2.0]);
    }
}
