//! `QualityNetworkTransformer` of the release (spec §3.6): per hand, a sequence [geo token,
//! frame tokens] through a pre-norm Transformer encoder without positional encoding (fused
//! q/k/v `in_proj`, exact GELU, no final norm); each frame's output plus the geo token's goes
//! through `q_head` to log1p(error in mm) for the wrist and the fingers. Both hands share the
//! weights; the output is [L_w, L_f, R_w, R_f].

use super::config::QnConfig;
use crate::fused;
use crate::layers::{InitKind, LayerNorm, Linear, Mlp, linear};
use candle_core::{D, Result, Tensor};
use candle_nn::VarBuilder;
use stablehand_geometry::state::HAND_DIM;

#[derive(Clone, Debug)]
struct EncoderLayer {
    in_proj: Linear,
    out_proj: Linear,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    heads: usize,
}

impl EncoderLayer {
    fn new(cfg: &QnConfig, vb: VarBuilder) -> Result<Self> {
        let (d, x) = (cfg.d_model, InitKind::Xavier);
        let attn = vb.pp("self_attn");
        let in_proj = Linear::from_parts(
            attn.get((3 * d, d), "in_proj_weight")?,
            Some(attn.get(3 * d, "in_proj_bias")?),
        )?;
        Ok(Self {
            in_proj,
            out_proj: linear(d, d, true, x, attn.pp("out_proj"))?,
            linear1: linear(d, cfg.ff, true, x, vb.pp("linear1"))?,
            linear2: linear(cfg.ff, d, true, x, vb.pp("linear2"))?,
            norm1: LayerNorm::new(d, vb.pp("norm1"))?,
            norm2: LayerNorm::new(d, vb.pp("norm2"))?,
            heads: cfg.heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let qkv = self
            .in_proj
            .forward_t(&self.norm1.forward(x, false)?, false)?;
        let a = if fused::applies(&qkv, false) {
            fused::self_attention(&qkv, &qkv, self.heads)?
        } else {
            let d = x.dim(D::Minus1)?;
            super::attention(
                &qkv.narrow(2, 0, d)?,
                &qkv.narrow(2, d, d)?,
                &qkv.narrow(2, 2 * d, d)?,
                self.heads,
            )?
        };
        let x = (x + self.out_proj.forward_t(&a, false)?)?;
        let h = self
            .linear1
            .forward_t(&self.norm2.forward(&x, false)?, false)?;
        let h = if fused::applies(&h, false) {
            fused::gelu(&h)?
        } else {
            h.gelu_erf()?
        };
        x + self.linear2.forward_t(&h, false)?
    }
}

/// The inputs of one batch. Shapes: `proposal_cam` [B,T,108] (raw camera-frame proposal),
/// `confidence` [B,T,2], `cam_feats` [B,T,9], `depth` [B,T,2,3].
pub struct QnInputs<'a> {
    pub proposal_cam: &'a Tensor,
    pub confidence: &'a Tensor,
    pub cam_feats: &'a Tensor,
    pub depth: Option<&'a Tensor>,
}

#[derive(Clone, Debug)]
pub struct ReleaseQualityNet {
    cfg: QnConfig,
    input_proj: Mlp,
    geo_token: Tensor,
    layers: Vec<EncoderLayer>,
    q_head: Mlp,
}

impl ReleaseQualityNet {
    pub fn new(cfg: &QnConfig, vb: VarBuilder) -> Result<Self> {
        let (d, x) = (cfg.d_model, InitKind::Xavier);
        Ok(Self {
            input_proj: Mlp::new(cfg.input(), d, d, false, x, vb.pp("input_proj"))?,
            geo_token: vb.get((1, 1, d), "geo_token")?,
            layers: (0..cfg.layers)
                .map(|i| EncoderLayer::new(cfg, vb.pp(format!("encoder.layers.{i}"))))
                .collect::<Result<_>>()?,
            q_head: Mlp::new(d, d / 2, 2, false, x, vb.pp("q_head"))?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &QnConfig {
        &self.cfg
    }

    /// The raw output o [B,T,4] = log1p(error mm) for [L_w, L_f, R_w, R_f].
    pub fn forward(&self, inp: &QnInputs) -> Result<Tensor> {
        let (b, t, _) = inp.proposal_cam.dims3()?;
        let dev = inp.proposal_cam.device();
        let mut hands = Vec::with_capacity(2);
        for hand in 0..2 {
            let mut parts = vec![inp.proposal_cam.narrow(2, HAND_DIM * hand, HAND_DIM)?];
            if self.cfg.visual > 0 {
                parts.push(Tensor::zeros(
                    (b, t, self.cfg.visual),
                    inp.proposal_cam.dtype(),
                    dev,
                )?);
            }
            if self.cfg.cam > 0 {
                parts.push(inp.cam_feats.clone());
            }
            if self.cfg.depth > 0 {
                let Some(depth) = inp.depth else {
                    candle_core::bail!(
                        "this quality network takes a depth signal ({} per hand); none given",
                        self.cfg.depth
                    );
                };
                parts.push(depth.narrow(2, hand, 1)?.squeeze(2)?);
            }
            if self.cfg.det_flag {
                parts.push(inp.confidence.narrow(2, hand, 1)?);
            }
            hands.push(Tensor::cat(&parts, D::Minus1)?.contiguous()?);
        }
        // Both hands as one batch of 2B sequences [geo, f_0 … f_{T−1}].
        let x = self.input_proj.forward_t(&Tensor::cat(&hands, 0)?, false)?;
        let geo = self.geo_token.broadcast_as((2 * b, 1, self.cfg.d_model))?;
        let h = Tensor::cat(&[&geo.to_dtype(x.dtype())?, &x], 1)?;
        let encode = |mut h: Tensor| -> Result<Tensor> {
            for layer in &self.layers {
                h = layer.forward(&h)?;
            }
            Ok(h)
        };
        let h = if crate::fused::applies(&h, false) {
            crate::fused::both_halves(|i| encode(h.narrow(0, i * b, b)?))?
        } else {
            encode(h)?
        };
        let frames = h.narrow(1, 1, t)?.broadcast_add(&h.narrow(1, 0, 1)?)?;
        let o = self.q_head.forward_t(&frames.contiguous()?, false)?; // [2B,T,2]
        Tensor::cat(&[o.narrow(0, 0, b)?, o.narrow(0, b, b)?], D::Minus1)
    }
}
