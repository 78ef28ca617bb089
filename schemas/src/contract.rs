//! Every stream's columns, declared once: name, Arrow type and width, nullability, units and
//! doc, with the accessors that move a typed row's field into and out of its column. The Arrow
//! schema ([`Stream::schema`]), the row writer ([`crate::rows::Rows::to_batch`]), the validating
//! reader ([`crate::rows::Rows::from_batch`]) and the description other languages read
//! ([`describe`], `stablehand schema --json`) are all derived from these tables.

use crate::columns::Reader;
use crate::{SchemaError, Stream};
use arrow_array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray,
    RecordBatch, StringArray, UInt32Array,
};
use arrow_buffer::{NullBuffer, OffsetBuffer};
use arrow_schema::{DataType, Field};
use std::sync::Arc;

/// A stream's typed row and its column table.
pub trait Contract: Sized {
    const STREAM: Stream;
    /// The columns, in schema order.
    fn columns() -> Vec<Column<Self>>;
    /// A row every column is then read into.
    fn blank() -> Self;
    /// Checks across columns of one row (`Err((field, why))`), after every column is read.
    fn validate(&self) -> Result<(), (&'static str, String)> {
        Ok(())
    }
    /// A column of this row type (the tables' constructor: it fixes the accessors' row type).
    fn column(name: &'static str, doc: &'static str, access: Access<Self>) -> Column<Self> {
        Column::new(name, doc, access)
    }
}

/// Where a column's values live in a row, which fixes its Arrow type and nullability.
pub enum Access<R> {
    Text(fn(&R) -> &str, fn(&mut R, String)),
    OptText(fn(&R) -> Option<&str>, fn(&mut R, Option<String>)),
    U32(fn(&R) -> u32, fn(&mut R, u32)),
    I64(fn(&R) -> i64, fn(&mut R, i64)),
    F32(fn(&R) -> f32, fn(&mut R, f32)),
    OptF64(fn(&R) -> Option<f64>, fn(&mut R, Option<f64>)),
    Bool(fn(&R) -> bool, fn(&mut R, bool)),
    OptBool(fn(&R) -> Option<bool>, fn(&mut R, Option<bool>)),
    /// `FixedSizeList<Float32, width>`.
    Fixed(usize, fn(&R) -> &[f32], fn(&mut R, &[f32])),
    OptFixed(usize, fn(&R) -> Option<&[f32]>, fn(&mut R, Option<&[f32]>)),
    /// `List<Float32>` of any width; null when absent.
    List(fn(&R) -> Option<&[f32]>, fn(&mut R, Option<Vec<f32>>)),
}

/// What every present value of a float column must satisfy when read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Check {
    Any,
    Finite,
    /// In [0, 1].
    Unit,
    /// Finite and ≥ 0.
    NonNegative,
}

/// One column of a stream.
pub struct Column<R> {
    pub name: &'static str,
    pub doc: &'static str,
    pub units: &'static str,
    pub check: Check,
    pub access: Access<R>,
}

impl<R> Column<R> {
    pub fn new(name: &'static str, doc: &'static str, access: Access<R>) -> Self {
        Self {
            name,
            doc,
            units: "",
            check: Check::Any,
            access,
        }
    }

    pub fn units(self, units: &'static str) -> Self {
        Self { units, ..self }
    }

    pub fn check(self, check: Check) -> Self {
        Self { check, ..self }
    }

    /// Its Arrow field.
    pub fn field(&self) -> Field {
        let (ty, nullable) = match &self.access {
            Access::Text(..) => (DataType::Utf8, false),
            Access::OptText(..) => (DataType::Utf8, true),
            Access::U32(..) => (DataType::UInt32, false),
            Access::I64(..) => (DataType::Int64, false),
            Access::F32(..) => (DataType::Float32, false),
            Access::OptF64(..) => (DataType::Float64, true),
            Access::Bool(..) => (DataType::Boolean, false),
            Access::OptBool(..) => (DataType::Boolean, true),
            Access::Fixed(w, ..) => (fixed_type(*w), false),
            Access::OptFixed(w, ..) => (fixed_type(*w), true),
            Access::List(..) => (DataType::List(item()), true),
        };
        Field::new(self.name, ty, nullable)
    }

    /// The column of `rows`.
    fn build(&self, rows: &[R]) -> Result<ArrayRef, SchemaError> {
        Ok(match &self.access {
            Access::Text(get, _) => Arc::new(StringArray::from_iter_values(rows.iter().map(get))),
            Access::OptText(get, _) => Arc::new(rows.iter().map(get).collect::<StringArray>()),
            Access::U32(get, _) => Arc::new(UInt32Array::from_iter_values(rows.iter().map(get))),
            Access::I64(get, _) => Arc::new(Int64Array::from_iter_values(rows.iter().map(get))),
            Access::F32(get, _) => Arc::new(Float32Array::from_iter_values(rows.iter().map(get))),
            Access::OptF64(get, _) => Arc::new(rows.iter().map(get).collect::<Float64Array>()),
            Access::Bool(get, _) => {
                Arc::new(rows.iter().map(|r| Some(get(r))).collect::<BooleanArray>())
            }
            Access::OptBool(get, _) => Arc::new(rows.iter().map(get).collect::<BooleanArray>()),
            Access::Fixed(w, get, _) => fixed(*w, rows.iter().map(|r| Some(get(r))))?,
            Access::OptFixed(w, get, _) => fixed(*w, rows.iter().map(get))?,
            Access::List(get, _) => list(rows.iter().map(get))?,
        })
    }

    /// Read this column of `r` into `rows`, refusing nulls in a non-null column, a wrong width
    /// and values that fail the column's check.
    fn read(&self, r: &Reader, rows: &mut [R]) -> Result<(), SchemaError> {
        let name = self.name;
        let zip = rows.iter_mut();
        match &self.access {
            Access::Text(_, set) => zip
                .zip(r.required_strings(name)?)
                .for_each(|(x, v)| set(x, v)),
            Access::OptText(_, set) => zip.zip(r.strings(name)?).for_each(|(x, v)| set(x, v)),
            Access::U32(_, set) => zip.zip(r.u32s(name)?).for_each(|(x, v)| set(x, v)),
            Access::I64(_, set) => zip.zip(r.i64s(name)?).for_each(|(x, v)| set(x, v)),
            Access::F32(_, set) => {
                for (i, (x, v)) in zip.zip(r.f32s(name)?).enumerate() {
                    self.check_values(r, i, &[v])?;
                    set(x, v);
                }
            }
            Access::OptF64(_, set) => zip.zip(r.opt_f64s(name)?).for_each(|(x, v)| set(x, v)),
            Access::Bool(_, set) => zip
                .zip(r.required_bools(name)?)
                .for_each(|(x, v)| set(x, v)),
            Access::OptBool(_, set) => zip.zip(r.bools(name)?).for_each(|(x, v)| set(x, v)),
            Access::Fixed(w, _, set) => {
                for (i, (x, v)) in zip.zip(r.fixed(name, *w)?).enumerate() {
                    let v = v.ok_or_else(|| r.err(name, Some(i), "null".into()))?;
                    self.check_values(r, i, v)?;
                    set(x, v);
                }
            }
            Access::OptFixed(w, _, set) => {
                for (i, (x, v)) in zip.zip(r.fixed(name, *w)?).enumerate() {
                    if let Some(v) = v {
                        self.check_values(r, i, v)?;
                    }
                    set(x, v);
                }
            }
            Access::List(_, set) => {
                for (i, (x, v)) in zip.zip(r.var(name)?).enumerate() {
                    if let Some(v) = &v {
                        self.check_values(r, i, v)?;
                    }
                    set(x, v);
                }
            }
        }
        Ok(())
    }

    fn check_values(&self, r: &Reader, row: usize, values: &[f32]) -> Result<(), SchemaError> {
        let ok = |v: f32| match self.check {
            Check::Any => true,
            Check::Finite => v.is_finite(),
            Check::Unit => (0.0..=1.0).contains(&v),
            Check::NonNegative => v.is_finite() && v >= 0.0,
        };
        let Some(k) = values.iter().position(|v| !ok(*v)) else {
            return Ok(());
        };
        let v = values[k];
        let scalar = matches!(self.access, Access::F32(..));
        let why = match (self.check, scalar) {
            (Check::Unit, true) => format!("{v} is outside [0, 1]"),
            (Check::Unit, false) => format!("entry {k} = {v} is outside [0, 1]"),
            (Check::NonNegative, _) => format!("entry {k} = {v} is not a finite error ≥ 0"),
            _ => format!("non-finite value at index {k}"),
        };
        Err(r.err(self.name, Some(row), why))
    }

    /// Its Arrow type as the contract describes it (`fixed_size_list<float32, 54>`, …).
    pub fn type_name(&self) -> String {
        match &self.access {
            Access::Text(..) | Access::OptText(..) => "utf8".into(),
            Access::U32(..) => "uint32".into(),
            Access::I64(..) => "int64".into(),
            Access::F32(..) => "float32".into(),
            Access::OptF64(..) => "float64".into(),
            Access::Bool(..) | Access::OptBool(..) => "bool".into(),
            Access::Fixed(w, ..) | Access::OptFixed(w, ..) => {
                format!("fixed_size_list<float32, {w}>")
            }
            Access::List(..) => "list<float32>".into(),
        }
    }
}

fn item() -> Arc<Field> {
    Arc::new(Field::new_list_field(DataType::Float32, false))
}

fn fixed_type(width: usize) -> DataType {
    DataType::FixedSizeList(item(), width as i32)
}

/// `FixedSizeList<Float32, width>`; `None` rows are null (and hold zeros).
fn fixed<'a>(
    width: usize,
    rows: impl ExactSizeIterator<Item = Option<&'a [f32]>>,
) -> Result<ArrayRef, SchemaError> {
    let mut values = Vec::with_capacity(rows.len() * width);
    let mut valid = Vec::with_capacity(rows.len());
    for r in rows {
        match r {
            Some(v) if v.len() == width => values.extend_from_slice(v),
            Some(v) => {
                return Err(SchemaError::Arrow(format!(
                    "a row of {} values for a column of width {width}",
                    v.len()
                )));
            }
            None => values.resize(values.len() + width, 0.0),
        }
        valid.push(r.is_some());
    }
    let nulls = valid.contains(&false).then(|| NullBuffer::from(valid));
    Ok(Arc::new(FixedSizeListArray::try_new(
        item(),
        width as i32,
        Arc::new(Float32Array::from(values)),
        nulls,
    )?))
}

/// `List<Float32>` of any width per row; `None` rows are null.
fn list<'a>(
    rows: impl Iterator<Item = Option<&'a [f32]>> + Clone,
) -> Result<ArrayRef, SchemaError> {
    let offsets = OffsetBuffer::from_lengths(rows.clone().map(|r| r.map_or(0, <[f32]>::len)));
    let values: Vec<f32> = rows.clone().flatten().flatten().copied().collect();
    let valid: Vec<bool> = rows.map(|r| r.is_some()).collect();
    let nulls = valid.contains(&false).then(|| NullBuffer::from(valid));
    Ok(Arc::new(ListArray::try_new(
        item(),
        offsets,
        Arc::new(Float32Array::from(values)),
        nulls,
    )?))
}

/// The Arrow fields of `R`'s stream.
pub fn fields<R: Contract>() -> Vec<Field> {
    R::columns().iter().map(Column::field).collect()
}

/// `rows` as one batch of their stream's schema.
pub fn write<R: Contract>(rows: &[R]) -> Result<RecordBatch, SchemaError> {
    let columns = R::columns()
        .iter()
        .map(|c| c.build(rows))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(RecordBatch::try_new(R::STREAM.schema(), columns)?)
}

/// The rows of `batch`, validated: its schema is `R`'s stream's at this version, and every
/// column's values and every row pass their checks; the first problem names the stream, field,
/// clip and frame.
pub fn read<R: Contract>(batch: &RecordBatch) -> Result<Vec<R>, SchemaError> {
    let r = Reader::new(batch, R::STREAM)?;
    let mut rows: Vec<R> = (0..r.rows()).map(|_| R::blank()).collect();
    for c in R::columns() {
        c.read(&r, &mut rows)?;
    }
    for (i, row) in rows.iter().enumerate() {
        row.validate()
            .map_err(|(field, why)| r.err(field, Some(i), why))?;
    }
    Ok(rows)
}

/// One column as other languages and the docs see it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ColumnInfo {
    pub name: &'static str,
    #[serde(rename = "type")]
    pub ty: String,
    pub nullable: bool,
    pub units: &'static str,
    /// What every present value must be: `finite`, `unit` (in [0, 1]), `non_negative` (finite,
    /// ≥ 0), or empty.
    pub check: &'static str,
    pub doc: &'static str,
}

/// `R`'s columns described.
pub fn describe<R: Contract>() -> Vec<ColumnInfo> {
    R::columns()
        .iter()
        .map(|c| ColumnInfo {
            name: c.name,
            ty: c.type_name(),
            nullable: c.field().is_nullable(),
            units: c.units,
            check: match c.check {
                Check::Any => "",
                Check::Finite => "finite",
                Check::Unit => "unit",
                Check::NonNegative => "non_negative",
            },
            doc: c.doc,
        })
        .collect()
}

/// A fixed-width slice as an array (the reader has checked the width against the table).
pub fn array<const N: usize>(v: &[f32]) -> [f32; N] {
    std::array::from_fn(|i| v[i])
}
