//! The quality network (paper Sec. 3.2, "Quality Network"; supplement A): per hand, a T-frame
//! sequence of [ȳ^h_t (54), δ^h_t (1), g_t (9)] with a learnable [geo] token prepended, a
//! temporal self-attention encoder with RoPE, camera-state cross-attention, and a per-frame
//! two-layer MLP predicting log(1 + ê^h_t) for (wrist, fingers). Weights are shared between the
//! hands (they run as two batch entries).
//!
//! Beyond the paper, [`QnInputs::Evidence`] feeds the inputs of `evidence` instead: the
//! observation in the camera frame in place of the world-frame ȳ, and in place of g per-hand
//! cues that are the same in any world (the estimator's confidence, jumps, depth and
//! articulation against the clip, camera motion, nearness of a gap, position in the view),
//! which also make the cross-attention tokens.

use crate::evidence::EVIDENCE_DIM;
use crate::fused;
use crate::layers::{Attention, FeedForward, InitKind, LayerNorm, Mlp, Rope};
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;
use stablehand_geometry::camera::CAMERA_DIM;
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};

/// What the network reads per hand and frame beside δ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QnInputs {
    /// The paper's: world-frame ȳ (54) and the camera feature g (9), shared by both hands.
    #[default]
    Paper,
    /// Camera-frame observation (54) and the hand's [`EVIDENCE_DIM`] cues (`evidence`).
    Evidence,
}

impl QnInputs {
    /// Width of the per-hand context beside the observation and δ (g, or the cues).
    pub fn context(self) -> usize {
        match self {
            Self::Paper => CAMERA_DIM,
            Self::Evidence => EVIDENCE_DIM,
        }
    }

    /// Width of the context tensor for both hands: g is shared, the cues are per hand.
    pub fn context_tensor(self) -> usize {
        match self {
            Self::Paper => CAMERA_DIM,
            Self::Evidence => 2 * EVIDENCE_DIM,
        }
    }

    /// Per-hand, per-frame input width: observation (54) + δ (1) + context.
    pub fn width(self) -> usize {
        HAND_DIM + 1 + self.context()
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QualityNetConfig {
    pub hidden: usize,
    pub layers: usize,
    pub heads: usize,
    pub ffn: usize,
    pub head_hidden: usize,
    /// Encoder layers that also cross-attend to the camera-state tokens.
    pub camera_cross_layers: Vec<usize>,
    pub rope_base: f64,
    /// The paper's inputs unless stated (a config without the key is the paper's).
    #[serde(default)]
    pub inputs: QnInputs,
}

impl QualityNetConfig {
    /// Paper sizes (supplement A): 4 layers, width 256, 4 heads; FFN 1024; one camera-state
    /// cross-attention (in the first layer) — ≈ 3.6 M parameters.
    pub fn paper() -> Self {
        Self {
            hidden: 256,
            layers: 4,
            heads: 4,
            ffn: 1024,
            head_hidden: 128,
            camera_cross_layers: vec![0],
            rope_base: 10000.0,
            inputs: QnInputs::Paper,
        }
    }

    pub fn small() -> Self {
        Self {
            hidden: 64,
            layers: 2,
            heads: 4,
            ffn: 128,
            head_hidden: 64,
            camera_cross_layers: vec![0],
            rope_base: 10000.0,
            inputs: QnInputs::Paper,
        }
    }
}

struct EncoderLayer {
    norm1: LayerNorm,
    self_attn: Attention,
    cross: Option<(LayerNorm, Attention)>,
    norm2: LayerNorm,
    ff: FeedForward,
}

impl EncoderLayer {
    fn new(cfg: &QualityNetConfig, cross: bool, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden;
        Ok(Self {
            norm1: LayerNorm::new(d, vb.pp("norm1"))?,
            self_attn: Attention::new(d, d, cfg.heads, true, vb.pp("self_attn"))?,
            cross: if cross {
                Some((
                    LayerNorm::new(d, vb.pp("norm_cam"))?,
                    Attention::new(d, d, cfg.heads, true, vb.pp("cam_attn"))?,
                ))
            } else {
                None
            },
            norm2: LayerNorm::new(d, vb.pp("norm2"))?,
            ff: FeedForward::gelu(d, cfg.ffn, vb.pp("ff"))?,
        })
    }

    /// Pre-norm: x += SA(LN x); x += CA(LN x, camera); x += FFN(LN x).
    fn forward(
        &self,
        x: &Tensor,
        cam: &Tensor,
        rope: &Rope,
        cam_rope: &Rope,
        train: bool,
    ) -> Result<Tensor> {
        let residual = |x: &Tensor, y: Tensor| {
            if fused::applies(x, train) {
                fused::add(x, &y)
            } else {
                x + y
            }
        };
        let h = self.norm1.forward(x, train)?;
        let mut x = residual(x, self.self_attn.self_attend(&h, Some(rope), None, train)?)?;
        if let Some((norm, attn)) = &self.cross {
            let h = norm.forward(&x, train)?;
            x = residual(
                &x,
                attn.forward(&h, cam, Some(rope), Some(cam_rope), train)?,
            )?;
        }
        let h = self.norm2.forward(&x, train)?;
        residual(&x, self.ff.forward_t(&h, train)?)
    }
}

pub struct QualityNet {
    cfg: QualityNetConfig,
    input_proj: Mlp,
    camera_proj: Mlp,
    geo_token: Tensor,
    layers: Vec<EncoderLayer>,
    head: Mlp,
}

/// Quality-network inputs (`batch::qn_inputs`): `obs` [B,T,108] (ȳ, or the camera-frame
/// observations), `detected` δ [B,T,2] (0/1), `context` g [B,T,9] or the cues [B,T,2·16]
/// ([`QnInputs`]).
pub struct QualityInput<'a> {
    pub obs: &'a Tensor,
    pub detected: &'a Tensor,
    pub context: &'a Tensor,
}

impl QualityNet {
    pub fn new(cfg: &QualityNetConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.hidden;
        let layers = (0..cfg.layers)
            .map(|i| {
                EncoderLayer::new(
                    cfg,
                    cfg.camera_cross_layers.contains(&i),
                    vb.pp(format!("encoder.layers.{i}")),
                )
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            input_proj: Mlp::new(
                cfg.inputs.width(),
                d,
                d,
                false,
                InitKind::Xavier,
                vb.pp("input_proj"),
            )?,
            camera_proj: Mlp::new(
                cfg.inputs.context(),
                d,
                d,
                false,
                InitKind::Xavier,
                vb.pp("camera_proj"),
            )?,
            geo_token: vb.get_with_hints(
                (1, 1, d),
                "geo_token",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            layers,
            head: Mlp::new(
                d,
                cfg.head_hidden,
                2,
                false,
                InitKind::Xavier,
                vb.pp("q_head"),
            )?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &QualityNetConfig {
        &self.cfg
    }

    /// o = log(1 + ê) for [e^L_W, e^L_F, e^R_W, e^R_F] (mm), shape [B,T,4].
    pub fn forward(&self, input: &QualityInput, train: bool) -> Result<Tensor> {
        let (b, t, c) = input.obs.dims3()?;
        if c != STATE_DIM {
            candle_core::bail!(
                "obs must be [B, T, {STATE_DIM}], got {:?}",
                input.obs.shape()
            );
        }
        let (inputs, k) = (self.cfg.inputs, self.cfg.inputs.context());
        if input.context.dim(2)? != inputs.context_tensor() {
            candle_core::bail!(
                "the {inputs:?} inputs' context must be [B, T, {}], got {:?}",
                inputs.context_tensor(),
                input.context.shape()
            );
        }
        let d = self.cfg.hidden;
        // g is shared by both hands; the cues are each hand's own.
        let context = |h: usize| match inputs {
            QnInputs::Paper => Ok(input.context.clone()),
            QnInputs::Evidence => input.context.narrow(2, h * k, k),
        };
        // Both hands as batch entries 0..B (left) and B..2B (right): shared weights.
        let per_hand = |h: usize| -> Result<Tensor> {
            Tensor::cat(
                &[
                    input.obs.narrow(2, h * HAND_DIM, HAND_DIM)?,
                    input.detected.narrow(2, h, 1)?,
                    context(h)?,
                ],
                2,
            )
        };
        let x = Tensor::cat(&[per_hand(0)?, per_hand(1)?], 0)?;
        let x = self.input_proj.forward_t(&x, train)?;
        let cam = self.camera_proj.forward_t(
            &Tensor::cat(&[context(0)?, context(1)?], 0)?.contiguous()?,
            train,
        )?;
        let geo = self.geo_token.broadcast_as((2 * b, 1, d))?;
        let h = Tensor::cat(&[&geo, &x], 1)?;
        // [geo] sits at position 0, frames at 1..=T; camera tokens share their frame's position.
        let pos: Vec<f32> = (0..=t).map(|i| i as f32).collect();
        let head_dim = d / self.cfg.heads;
        let rope = Rope::new(&pos, head_dim, self.cfg.rope_base, x.device())?;
        let cam_rope = Rope::new(&pos[1..], head_dim, self.cfg.rope_base, x.device())?;
        let encode = |mut h: Tensor, cam: Tensor| -> Result<Tensor> {
            for layer in &self.layers {
                h = layer.forward(&h, &cam, &rope, &cam_rope, train)?;
            }
            Ok(h)
        };
        let h = if fused::applies(&h, train) {
            fused::both_halves(|i| encode(h.narrow(0, i * b, b)?, cam.narrow(0, i * b, b)?))?
        } else {
            encode(h, cam)?
        };
        // The [geo] token's clip-level summary is broadcast back onto every frame.
        let frames = h.narrow(1, 1, t)?.broadcast_add(&h.narrow(1, 0, 1)?)?;
        let o = self.head.forward_t(&frames, train)?; // [2B, T, 2]
        Tensor::cat(&[o.narrow(0, 0, b)?, o.narrow(0, b, b)?], 2)
    }
}

/// ê = max(exp(o) − 1, 0) in mm from the network output o = log(1 + ê).
pub fn errors_from_output(o: &Tensor) -> Result<Tensor> {
    (o.exp()? - 1.0)?.relu()
}

/// L_MSE = (1/|V|) Σ_{(t,h)∈V} ‖log(1+ê^h_t) − log(1+e^h_t)‖² (paper eq. qn_mse). `pred`,
/// `target` [B,T,4] in log space; `valid` [B,T,2] marks annotated frame–hand pairs (0/1).
pub fn qn_mse_loss(pred: &Tensor, target: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let (b, t, _) = pred.dims3()?;
    let sq = (pred - target)?.sqr()?.reshape((b, t, 2, 2))?.sum(3)?; // per (t, h)
    let n = valid.sum_all()?.maximum(1.0)?;
    (sq * valid)?.sum_all()?.div(&n)
}

/// L_W = (1/N) Σ_i |sort_i(log(1+ê)) − sort_i(log(1+e))| over the N valid frame–hand–component
/// entries of the batch (paper eq. qn_wasserstein). The sort is differentiable: candle's
/// `sort_last_dim` gathers, and the gradient scatters back to each entry's original position.
pub fn qn_wasserstein_loss(pred: &Tensor, target: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let idx = valid_entries(valid)?;
    if idx.dim(0)? == 0 {
        return pred.sum_all()?.affine(0.0, 0.0);
    }
    let pick = |x: &Tensor| -> Result<Tensor> {
        x.flatten_all()?
            .index_select(&idx, 0)?
            .unsqueeze(0)?
            .contiguous()
    };
    let (ps, _) = pick(pred)?.sort_last_dim(true)?;
    let (ts, _) = pick(&target.detach())?.sort_last_dim(true)?;
    (ps - ts)?.abs()?.mean_all()
}

/// L_QN = L_MSE + λ_W · L_W (paper eq. qn_loss; λ_W = 1.0).
pub fn qn_loss(pred: &Tensor, target: &Tensor, valid: &Tensor, lambda_w: f64) -> Result<Tensor> {
    qn_mse_loss(pred, target, valid)? + (qn_wasserstein_loss(pred, target, valid)? * lambda_w)?
}

/// Flat indices into [B,T,4] of the components of valid (t, h) pairs.
fn valid_entries(valid: &Tensor) -> Result<Tensor> {
    let v = valid.flatten_all()?.to_vec1::<f32>()?;
    let idx: Vec<u32> = v
        .iter()
        .enumerate()
        .filter(|(_, x)| **x > 0.5)
        .flat_map(|(i, _)| [2 * i as u32, 2 * i as u32 + 1])
        .collect();
    let n = idx.len();
    Tensor::from_vec(idx, n, valid.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn wasserstein_is_the_sorted_l1_and_its_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        // One frame, one valid hand → 2 entries per frame; 3 frames → 6 pooled entries (the
        // right hand of each frame is invalid and must be ignored).
        let p: Vec<f32> = vec![0.9, 0.1, 5.0, 5.0, 0.4, 0.7, 5.0, 5.0, 0.2, 1.3, 5.0, 5.0];
        let t: Vec<f32> = vec![0.5, 0.0, 9.0, 9.0, 1.0, 0.3, 9.0, 9.0, 0.6, 0.8, 9.0, 9.0];
        let valid = Tensor::from_vec(vec![1f32, 0.0, 1.0, 0.0, 1.0, 0.0], (1, 3, 2), &dev).unwrap();
        let pred =
            Var::from_tensor(&Tensor::from_vec(p.clone(), (1, 3, 4), &dev).unwrap()).unwrap();
        let target = Tensor::from_vec(t.clone(), (1, 3, 4), &dev).unwrap();
        let loss = qn_wasserstein_loss(pred.as_tensor(), &target, &valid).unwrap();
        // Closed form: sort both pooled sets and average |difference|.
        let pick = |v: &[f32]| -> Vec<f32> {
            let mut x: Vec<f32> = (0..3).flat_map(|f| [v[4 * f], v[4 * f + 1]]).collect();
            x.sort_by(f32::total_cmp);
            x
        };
        let expect: f32 = pick(&p)
            .iter()
            .zip(pick(&t))
            .map(|(a, b)| (a - b).abs())
            .sum::<f32>()
            / 6.0;
        assert!((loss.to_scalar::<f32>().unwrap() - expect).abs() < 1e-6);
        // Central finite differences of the same loss, entry by entry.
        let grad = loss
            .backward()
            .unwrap()
            .get(&pred)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let f = |v: &[f32]| {
            let x = Tensor::from_vec(v.to_vec(), (1, 3, 4), &dev).unwrap();
            qn_wasserstein_loss(&x, &target, &valid)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        for i in 0..p.len() {
            let h = 1e-3;
            let (mut up, mut dn) = (p.clone(), p.clone());
            up[i] += h;
            dn[i] -= h;
            let fd = (f(&up) - f(&dn)) / (2.0 * h);
            assert!(
                (fd - grad[i]).abs() < 1e-3,
                "entry {i}: autograd {} vs finite difference {fd}",
                grad[i]
            );
        }
        assert!(
            grad.iter()
                .enumerate()
                .filter(|(i, _)| i % 4 >= 2)
                .all(|(_, g)| *g == 0.0),
            "invalid entries get no gradient"
        );
    }

    #[test]
    fn mse_counts_only_valid_pairs() {
        let dev = Device::Cpu;
        let pred = Tensor::zeros((1, 2, 4), candle_core::DType::F32, &dev).unwrap();
        let target = Tensor::from_vec(
            vec![1f32, 2.0, 100.0, 100.0, 3.0, 0.0, 100.0, 100.0],
            (1, 2, 4),
            &dev,
        )
        .unwrap();
        let valid = Tensor::from_vec(vec![1f32, 0.0, 1.0, 0.0], (1, 2, 2), &dev).unwrap();
        // (1² + 2²) + (3² + 0²) over 2 valid pairs = 7.
        assert!(
            (qn_mse_loss(&pred, &target, &valid)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                - 7.0)
                .abs()
                < 1e-6
        );
    }
}
