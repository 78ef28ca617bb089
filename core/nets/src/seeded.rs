//! Seeded parameter initialisation. candle's CPU RNG cannot be seeded, so a VarMap filled by
//! `VarBuilder::from_varmap` differs from run to run. [`seeded_var_builder`] fills the same VarMap
//! with values drawn from our portable RNG, seeded by (seed, parameter name): the init depends
//! only on the seed and the names, not on construction order or platform.

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use stablehand_rng::{Rng, splitmix64};

struct Seeded {
    map: VarMap,
    seed: u64,
}

fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

impl SimpleBackend for Seeded {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self
            .map
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("VarMap lock poisoned".into()))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "parameter {name}: shape {:?} requested, {:?} exists",
                    s,
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let n = s.elem_count();
        let mut rng = Rng::new(splitmix64(self.seed) ^ name_hash(name));
        let values: Vec<f32> = match h {
            Init::Const(c) => vec![c as f32; n],
            Init::Randn { mean, stdev } => (0..n)
                .map(|_| (mean + stdev * rng.normal()) as f32)
                .collect(),
            Init::Uniform { lo, up } => (0..n).map(|_| rng.range(lo, up) as f32).collect(),
            other => candle_core::bail!(
                "parameter {name}: init {other:?} is not supported by the seeded builder"
            ),
        };
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        let t = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("parameter {name} must be created with a shape and an init")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map.data().lock().is_ok_and(|d| d.contains_key(name))
    }
}

/// A VarBuilder that creates `map`'s parameters deterministically from `seed`.
pub fn seeded_var_builder(map: &VarMap, seed: u64, device: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(
        Box::new(Seeded {
            map: map.clone(),
            seed,
        }),
        DType::F32,
        device.clone(),
    )
}

/// Standard-normal and uniform tensors from our portable RNG (bit-identical across runs).
pub fn randn(rng: &mut Rng, shape: &[usize], device: &Device) -> Result<Tensor> {
    let n = shape.iter().product();
    Tensor::from_vec(
        (0..n).map(|_| rng.normal() as f32).collect::<Vec<_>>(),
        shape,
        device,
    )
}

pub fn rand_uniform(rng: &mut Rng, shape: &[usize], device: &Device) -> Result<Tensor> {
    let n = shape.iter().product();
    Tensor::from_vec(
        (0..n).map(|_| rng.uniform() as f32).collect::<Vec<_>>(),
        shape,
        device,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{QualityNet, QualityNetConfig};

    fn params(seed: u64) -> Vec<(String, Vec<f32>)> {
        let vm = VarMap::new();
        QualityNet::new(
            &QualityNetConfig::small(),
            seeded_var_builder(&vm, seed, &Device::Cpu),
        )
        .unwrap();
        let mut v: Vec<_> = vm
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| {
                (
                    k.clone(),
                    v.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                )
            })
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    #[test]
    fn same_seed_same_init_other_seed_other_init() {
        assert_eq!(params(42), params(42));
        assert_ne!(params(42), params(43));
    }
}
