//! Strict loading of a PyTorch state_dict by name: every stored tensor must be consumed by the
//! model or be on the model's explicit ignore list; a missing, unexpected or wrongly shaped
//! tensor is an error that names it (never a silently half-loaded model).

use candle_core::{DType, Device, Result, Shape, Tensor, bail};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use std::collections::{BTreeSet, HashMap};
use std::sync::{Arc, Mutex};

/// Named tensors of one state_dict (`model`, `quality_gate`, `quality_net`, …).
#[derive(Clone, Debug, Default)]
pub struct StateDict {
    /// What the tensors came from, for errors (`save/dit_hot3d/model.pt: 'model'`).
    pub source: String,
    pub tensors: HashMap<String, Tensor>,
}

impl StateDict {
    pub fn new(source: impl Into<String>, tensors: HashMap<String, Tensor>) -> Self {
        Self {
            source: source.into(),
            tensors,
        }
    }

    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|t| t.dims())
    }

    /// Axis `axis` of tensor `name`: an error naming it when it is missing or has no such axis.
    pub fn dim(&self, name: &str, axis: usize) -> Result<usize> {
        match self.opt_dim(name, axis)? {
            Some(n) => Ok(n),
            None => bail!("{}: missing tensor '{name}'", self.source),
        }
    }

    /// [`Self::dim`] of a tensor that may be absent (`None`).
    pub fn opt_dim(&self, name: &str, axis: usize) -> Result<Option<usize>> {
        let Some(s) = self.shape(name) else {
            return Ok(None);
        };
        match s.get(axis) {
            Some(&n) => Ok(Some(n)),
            None => bail!(
                "{}: tensor '{name}' has shape {s:?}, which has no axis {axis}",
                self.source
            ),
        }
    }

    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Names starting with `prefix`.
    pub fn names_under<'a>(&'a self, prefix: &'a str) -> impl Iterator<Item = &'a str> + 'a {
        self.tensors
            .keys()
            .map(String::as_str)
            .filter(move |n| n.starts_with(prefix))
    }

    /// Parameters (elements) of the tensors under `prefix`.
    pub fn count_under(&self, prefix: &str) -> usize {
        self.tensors
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|(_, t)| t.elem_count())
            .sum()
    }

    /// A VarBuilder (f32) over these tensors that records what the model reads.
    pub fn builder(&self, device: &Device) -> (VarBuilder<'static>, Consumed) {
        self.builder_as(device, DType::F32)
    }

    /// [`Self::builder`] with the parameters in `dtype`.
    pub fn builder_as(&self, device: &Device, dtype: DType) -> (VarBuilder<'static>, Consumed) {
        let consumed = Consumed::default();
        let backend = Tracked {
            tensors: self.tensors.clone(),
            source: self.source.clone(),
            used: consumed.0.clone(),
        };
        (
            VarBuilder::from_backend(Box::new(backend), dtype, device.clone()),
            consumed,
        )
    }

    /// After building: every tensor was read or matches an `ignored` prefix, else an error
    /// listing the unexpected names. Returns the ignored names found.
    pub fn check_consumed(&self, consumed: &Consumed, ignored: &[&str]) -> Result<Vec<String>> {
        let used = consumed
            .0
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        let mut unexpected = Vec::new();
        let mut skipped = Vec::new();
        for name in self.tensors.keys() {
            if used.contains(name) {
                continue;
            }
            if ignored
                .iter()
                .any(|p| name == p || name.starts_with(&format!("{p}.")))
            {
                skipped.push(name.clone());
            } else {
                unexpected.push(name.clone());
            }
        }
        unexpected.sort();
        skipped.sort();
        if !unexpected.is_empty() {
            bail!(
                "{}: {} unexpected tensor(s) the model does not use: {}",
                self.source,
                unexpected.len(),
                unexpected.join(", ")
            );
        }
        Ok(skipped)
    }
}

/// The names a [`StateDict::builder`] handed out.
#[derive(Clone, Debug, Default)]
pub struct Consumed(Arc<Mutex<BTreeSet<String>>>);

struct Tracked {
    tensors: HashMap<String, Tensor>,
    source: String,
    used: Arc<Mutex<BTreeSet<String>>>,
}

impl Tracked {
    fn take(&self, name: &str, dtype: DType, dev: &Device) -> Result<Tensor> {
        let Some(t) = self.tensors.get(name) else {
            bail!("{}: missing tensor '{name}'", self.source)
        };
        if let Ok(mut used) = self.used.lock() {
            used.insert(name.to_string());
        }
        t.to_dtype(dtype)?.to_device(dev)
    }
}

impl SimpleBackend for Tracked {
    fn get(&self, s: Shape, name: &str, _: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let t = self.take(name, dtype, dev)?;
        if t.shape() != &s {
            bail!(
                "{}: tensor '{name}' has shape {:?}, the model expects {:?}",
                self.source,
                t.dims(),
                s.dims()
            );
        }
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> Result<Tensor> {
        self.take(name, dtype, dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
}
