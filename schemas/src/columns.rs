//! The validating column reader every stream's rows are read with.

use crate::{SchemaError, Stream};
use arrow_array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray,
    RecordBatch, StringArray, UInt32Array,
};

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

    /// An error for the first null of a column that may hold none.
    fn no_nulls(&self, name: &str, a: &dyn Array) -> Result<(), SchemaError> {
        match (0..a.len()).find(|&i| a.is_null(i)) {
            Some(i) => Err(self.err(name, Some(i), "null".into())),
            None => Ok(()),
        }
    }

    pub fn u32s(&self, name: &str) -> Result<Vec<u32>, SchemaError> {
        let a = self.col::<UInt32Array>(name)?;
        self.no_nulls(name, a)?;
        Ok(a.values().to_vec())
    }

    pub fn i64s(&self, name: &str) -> Result<Vec<i64>, SchemaError> {
        let a = self.col::<Int64Array>(name)?;
        self.no_nulls(name, a)?;
        Ok(a.values().to_vec())
    }

    pub fn f32s(&self, name: &str) -> Result<Vec<f32>, SchemaError> {
        let a = self.col::<Float32Array>(name)?;
        self.no_nulls(name, a)?;
        Ok(a.values().to_vec())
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

    pub fn required_bools(&self, name: &str) -> Result<Vec<bool>, SchemaError> {
        let a = self.col::<BooleanArray>(name)?;
        self.no_nulls(name, a)?;
        Ok((0..a.len()).map(|i| a.value(i)).collect())
    }

    /// FixedSizeList<Float32, width> rows (null → `None`); checks the width.
    pub fn fixed(&self, name: &str, width: usize) -> Result<Vec<Option<&'a [f32]>>, SchemaError> {
        let a = self.col::<FixedSizeListArray>(name)?;
        if a.value_length() as usize != width {
            return Err(self.err(
                name,
                None,
                format!("width {}, expected {width}", a.value_length()),
            ));
        }
        let v = a
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| self.err(name, None, "values are not float32".into()))?;
        let values: &'a [f32] = v.values();
        Ok((0..a.len())
            .map(|i| {
                let o = a.value_offset_at(i);
                a.is_valid(i).then(|| &values[o..o + width])
            })
            .collect())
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
}
