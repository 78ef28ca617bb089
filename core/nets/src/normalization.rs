//! The per-channel normalisation of the 108-d state both networks work in, fitted on a corpus
//! and stored with the weights.

use candle_core::{Device, Result, Tensor};
use stablehand_geometry::state::STATE_DIM;

/// Per-channel affine normalisation x̂ = (x − mean)/std of the 108-d state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// The smallest per-channel scale of [`Normalization`]: 5 cm or 0.05 rad (≈ 3°), the order of an
/// estimator's noise, so normalised observations stay O(1) on every channel.
pub const STD_FLOOR: f64 = 0.05;

impl Normalization {
    /// Fit on rows of a corpus; std is floored at [`STD_FLOOR`]. Without a real floor, a channel
    /// the GT never moves (a hinge's unused axes) would turn observation noise on it into huge
    /// normalised inputs — seen as a denoiser that ignores its conditioning.
    pub fn fit(rows: &[[f64; STATE_DIM]]) -> Self {
        let n = rows.len().max(1) as f64;
        let mean: Vec<f64> = (0..STATE_DIM)
            .map(|c| rows.iter().map(|r| r[c]).sum::<f64>() / n)
            .collect();
        let std = (0..STATE_DIM)
            .map(|c| {
                ((rows.iter().map(|r| (r[c] - mean[c]).powi(2)).sum::<f64>() / n)
                    .sqrt()
                    .max(STD_FLOOR)) as f32
            })
            .collect();
        Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        }
    }

    fn tensors(&self, device: &Device) -> Result<(Tensor, Tensor)> {
        Ok((
            Tensor::from_slice(&self.mean, STATE_DIM, device)?,
            Tensor::from_slice(&self.std, STATE_DIM, device)?,
        ))
    }

    pub fn normalize(&self, x: &Tensor) -> Result<Tensor> {
        let (m, s) = self.tensors(x.device())?;
        x.broadcast_sub(&m)?.broadcast_div(&s)
    }

    pub fn denormalize(&self, x: &Tensor) -> Result<Tensor> {
        let (m, s) = self.tensors(x.device())?;
        x.broadcast_mul(&s)?.broadcast_add(&m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::max_abs;

    /// A channel the corpus never moves gets the floor, so noise of an estimator's size on it
    /// stays a small normalised value instead of blowing up.
    #[test]
    fn a_constant_channel_gets_the_floor() {
        let rows: Vec<[f64; STATE_DIM]> = (0..10)
            .map(|i| std::array::from_fn(|c| if c == 17 { 0.0 } else { i as f64 }))
            .collect();
        let n = Normalization::fit(&rows);
        assert_eq!(n.std[17], STD_FLOOR as f32);
        let mut noisy = [0.0f32; 108];
        noisy[17] = 0.02; // 0.02 rad of observation noise
        let x = Tensor::from_vec(noisy.to_vec(), (1, 108), &Device::Cpu).unwrap();
        let z = n.normalize(&x).unwrap().to_vec2::<f32>().unwrap()[0][17];
        assert!((z - 0.4).abs() < 1e-6, "{z}");
    }

    #[test]
    fn normalization_round_trip() {
        let rows: Vec<[f64; STATE_DIM]> = (0..10)
            .map(|i| std::array::from_fn(|c| (i * c) as f64 * 0.1 + 3.0))
            .collect();
        let n = Normalization::fit(&rows);
        let x = Tensor::from_vec(
            rows.iter().flatten().map(|&v| v as f32).collect::<Vec<_>>(),
            (10, 108),
            &Device::Cpu,
        )
        .unwrap();
        let back = n.denormalize(&n.normalize(&x).unwrap()).unwrap();
        let d = max_abs(&(back - &x).unwrap()).unwrap();
        assert!(d < 1e-4);
    }
}
