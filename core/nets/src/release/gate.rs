//! `QualityGatedConditioning` of the release (spec §3.5): per hand and frame, the normalised
//! world proposal block and the (LayerNormed, projected) visual feature go through the
//! observation MLP, and the token is blended with a learned null token by the hand's quality.

use super::config::GateConfig;
use crate::layers::{InitKind, LayerNorm, Linear, Mlp, linear};
use candle_core::{D, DType, Result, Tensor};
use candle_nn::VarBuilder;
use stablehand_geometry::state::HAND_DIM;

/// Below this max |raw visual feature| a hand-frame counts as having no feature (spec §3.5).
const MISSING_AT: f32 = 1e-6;

#[derive(Clone, Debug)]
pub struct QualityGate {
    cfg: GateConfig,
    vit_ln: Option<LayerNorm>,
    visual_proj: Option<Linear>,
    vit_missing: Option<Tensor>,
    null_token: Tensor,
    obs_encoder: Mlp,
}

impl QualityGate {
    pub fn new(cfg: &GateConfig, vb: VarBuilder) -> Result<Self> {
        let x = InitKind::Xavier;
        Ok(Self {
            vit_ln: (cfg.visual > 0)
                .then(|| LayerNorm::new(cfg.visual, vb.pp("vit_ln")))
                .transpose()?,
            visual_proj: (cfg.proj > 0)
                .then(|| linear(cfg.visual, cfg.proj, true, x, vb.pp("visual_proj")))
                .transpose()?,
            vit_missing: cfg
                .missing_token
                .then(|| vb.get(cfg.visual_width(), "vit_missing"))
                .transpose()?,
            // Stored (and so loaded) even when `no_quality_cond_gate` leaves it unused.
            null_token: vb.get(cfg.dim, "null_token")?,
            obs_encoder: Mlp::new(
                HAND_DIM + cfg.visual_width(),
                cfg.dim,
                cfg.dim,
                false,
                x,
                vb.pp("obs_encoder"),
            )?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &GateConfig {
        &self.cfg
    }

    /// `proposal` [B,T,108] (normalised world proposal), `q_hand` [B,T,2] (per-hand mean
    /// quality), `visual` [B,T,2,V] → observation tokens [B,2T,D], left frames then right.
    pub fn forward(
        &self,
        proposal: &Tensor,
        q_hand: &Tensor,
        visual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let mut tokens = Vec::with_capacity(2);
        for hand in 0..2 {
            let mut input = vec![proposal.narrow(2, HAND_DIM * hand, HAND_DIM)?];
            if let Some(ln) = &self.vit_ln {
                let Some(raw) = visual else {
                    candle_core::bail!(
                        "this checkpoint's quality gate takes visual features (V = {}); none given",
                        self.cfg.visual
                    );
                };
                let raw = raw.narrow(2, hand, 1)?.squeeze(2)?.contiguous()?; // [B,T,V]
                let mut v = ln.forward(&raw, false)?;
                if let Some(p) = &self.visual_proj {
                    v = p.forward_t(&v, false)?;
                }
                if let Some(missing) = &self.vit_missing {
                    let present = raw
                        .abs()?
                        .max_keepdim(D::Minus1)?
                        .gt(MISSING_AT as f64)?
                        .to_dtype(DType::F32)?; // [B,T,1]
                    let absent = (1.0 - &present)?;
                    v = (v.broadcast_mul(&present)? + absent.broadcast_mul(missing)?)?;
                }
                input.push(v);
            }
            let e = self
                .obs_encoder
                .forward_t(&Tensor::cat(&input, D::Minus1)?.contiguous()?, false)?;
            tokens.push(if self.cfg.gated {
                let q = q_hand.narrow(2, hand, 1)?; // [B,T,1]
                (e.broadcast_mul(&q)? + (1.0 - q)?.broadcast_mul(&self.null_token)?)?
            } else {
                e
            });
        }
        Tensor::cat(&tokens, 1)
    }
}
