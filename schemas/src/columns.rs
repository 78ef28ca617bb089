//! Column builders and validating readers shared by every stream's rows.

use crate::{SchemaError, Stream};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
    ListArray, RecordBatch, StringArray, UInt32Array,
};
use arrow_buffer::{NullBuffer, OffsetBuffer};
use arrow_schema::{DataType, Field};
use std::sync::Arc;

fn item() -> Arc<Field> {
    Arc::new(Field::new_list_field(DataType::Float32, false))
}

pub fn strings<S: AsRef<str>>(v: impl IntoIterator<Item = S>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

pub fn opt_strings(v: Vec<Option<String>>) -> ArrayRef {
    Arc::new(StringArray::from(v))
}

pub fn u32s(v: Vec<u32>) -> ArrayRef {
    Arc::new(UInt32Array::from(v))
}

pub fn i64s(v: Vec<i64>) -> ArrayRef {
    Arc::new(Int64Array::from(v))
}

pub fn f32s(v: Vec<f32>) -> ArrayRef {
    Arc::new(Float32Array::from(v))
}

pub fn opt_f64s(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}

pub fn bools(v: Vec<bool>) -> ArrayRef {
    Arc::new(BooleanArray::from(v))
}

pub fn opt_bools(v: Vec<Option<bool>>) -> ArrayRef {
    Arc::new(BooleanArray::from(v))
}

/// FixedSizeList<Float32, N>; `None` rows are null (and hold zeros).
pub fn fixed<const N: usize>(rows: &[Option<[f32; N]>]) -> Result<ArrayRef, SchemaError> {
    let values: Vec<f32> = rows.iter().flat_map(|r| r.unwrap_or([0.0; N])).collect();
    let nulls = rows
        .iter()
        .any(Option::is_none)
        .then(|| NullBuffer::from(rows.iter().map(Option::is_some).collect::<Vec<_>>()));
    Ok(Arc::new(FixedSizeListArray::try_new(
        item(),
        N as i32,
        Arc::new(Float32Array::from(values)),
        nulls,
    )?))
}

/// FixedSizeList<Float32, N> without nulls.
pub fn fixed_all<const N: usize>(
    rows: impl IntoIterator<Item = [f32; N]>,
) -> Result<ArrayRef, SchemaError> {
    fixed(&rows.into_iter().map(Some).collect::<Vec<_>>())
}

/// List<Float32> of any width per row; `None` rows are null.
pub fn var(rows: &[Option<Vec<f32>>]) -> Result<ArrayRef, SchemaError> {
    let offsets = OffsetBuffer::from_lengths(rows.iter().map(|r| r.as_ref().map_or(0, Vec::len)));
    let values: Vec<f32> = rows
        .iter()
        .flat_map(|r| r.iter().flatten().copied())
        .collect();
    let nulls = rows
        .iter()
        .any(Option::is_none)
        .then(|| NullBuffer::from(rows.iter().map(Option::is_some).collect::<Vec<_>>()));
    Ok(Arc::new(ListArray::try_new(
        item(),
        offsets,
        Arc::new(Float32Array::from(values)),
        nulls,
    )?))
}

/// Reads the columns of one batch, naming stream, field, clip and frame in every error.
pub struct Reader<'a> {
    pub batch: &'a RecordBatch,
    pub stream: Stream,
    clips: Option<&'a StringArray>,
    frames: Option<&'a UInt32Array>,
}

impl<'a> Reader<'a> {
    pub fn new(batch: &'a RecordBatch, stream: Stream) -> Result<Self, SchemaError> {
        stream.check(batch.schema_ref())?;
        let mut r = Self {
            batch,
            stream,
            clips: None,
            frames: None,
        };
        r.clips = batch
            .column_by_name("clip_id")
            .and_then(|c| c.as_any().downcast_ref::<StringArray>());
        r.frames = batch
            .column_by_name("frame")
            .and_then(|c| c.as_any().downcast_ref::<UInt32Array>());
        Ok(r)
    }

    pub fn rows(&self) -> usize {
        self.batch.num_rows()
    }

    pub fn err(&self, field: &str, row: Option<usize>, why: String) -> SchemaError {
        let clip = row.and_then(|i| {
            self.clips
                .filter(|c| c.is_valid(i))
                .map(|c| c.value(i).to_string())
        });
        let frame = row.and_then(|i| self.frames.map(|f| f.value(i)));
        SchemaError::Field {
            stream: self.stream.name(),
            field: field.to_string(),
            clip,
            frame,
            why,
        }
    }

    fn col<T: 'static>(&self, name: &str) -> Result<&'a T, SchemaError> {
        self.batch
            .column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<T>())
            .ok_or_else(|| self.err(name, None, "missing or of the wrong type".into()))
    }

    pub fn strings(&self, name: &str) -> Result<Vec<Option<String>>, SchemaError> {
        let a = self.col::<StringArray>(name)?;
        Ok((0..a.len())
            .map(|i| a.is_valid(i).then(|| a.value(i).to_string()))
            .collect())
    }

    pub fn required_strings(&self, name: &str) -> Result<Vec<String>, SchemaError> {
        self.strings(name)?
            .into_iter()
            .enumerate()
            .map(|(i, s)| s.ok_or_else(|| self.err(name, Some(i), "null".into())))
            .collect()
    }

    pub fn u32s(&self, name: &str) -> Result<Vec<u32>, SchemaError> {
        Ok(self.col::<UInt32Array>(name)?.values().to_vec())
    }

    pub fn i64s(&self, name: &str) -> Result<Vec<i64>, SchemaError> {
        Ok(self.col::<Int64Array>(name)?.values().to_vec())
    }

    pub fn f32s(&self, name: &str) -> Result<Vec<f32>, SchemaError> {
        Ok(self.col::<Float32Array>(name)?.values().to_vec())
    }

    pub fn opt_f64s(&self, name: &str) -> Result<Vec<Option<f64>>, SchemaError> {
        let a = self.col::<Float64Array>(name)?;
        Ok((0..a.len())
            .map(|i| a.is_valid(i).then(|| a.value(i)))
            .collect())
    }

    pub fn bools(&self, name: &str) -> Result<Vec<Option<bool>>, SchemaError> {
        let a = self.col::<BooleanArray>(name)?;
        Ok((0..a.len())
            .map(|i| a.is_valid(i).then(|| a.value(i)))
            .collect())
    }

    /// FixedSizeList<Float32, N> rows (null → `None`); checks the width.
    pub fn fixed<const N: usize>(&self, name: &str) -> Result<Vec<Option<[f32; N]>>, SchemaError> {
        let a = self.col::<FixedSizeListArray>(name)?;
        if a.value_length() as usize != N {
            return Err(self.err(
                name,
                None,
                format!("width {}, expected {N}", a.value_length()),
            ));
        }
        let v = a
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| self.err(name, None, "values are not float32".into()))?;
        Ok((0..a.len())
            .map(|i| {
                a.is_valid(i).then(|| {
                    let o = a.value_offset_at(i);
                    std::array::from_fn(|k| v.value(o + k))
                })
            })
            .collect())
    }

    /// FixedSizeList<Float32, N> rows that must be present and finite.
    pub fn required_finite<const N: usize>(
        &self,
        name: &str,
    ) -> Result<Vec<[f32; N]>, SchemaError> {
        self.fixed::<N>(name)?
            .into_iter()
            .enumerate()
            .map(|(i, v)| {
                let v = v.ok_or_else(|| self.err(name, Some(i), "null".into()))?;
                self.finite(name, i, &v)?;
                Ok(v)
            })
            .collect()
    }

    /// List<Float32> rows of any width.
    pub fn var(&self, name: &str) -> Result<Vec<Option<Vec<f32>>>, SchemaError> {
        let a = self.col::<ListArray>(name)?;
        let v = a
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| self.err(name, None, "values are not float32".into()))?;
        let off = a.value_offsets();
        Ok((0..a.len())
            .map(|i| {
                a.is_valid(i)
                    .then(|| v.values()[off[i] as usize..off[i + 1] as usize].to_vec())
            })
            .collect())
    }

    /// Every value of a row finite, or an error naming the row's clip and frame.
    pub fn finite(&self, name: &str, row: usize, values: &[f32]) -> Result<(), SchemaError> {
        match values.iter().position(|x| !x.is_finite()) {
            Some(k) => Err(self.err(name, Some(row), format!("non-finite value at index {k}"))),
            None => Ok(()),
        }
    }
}
