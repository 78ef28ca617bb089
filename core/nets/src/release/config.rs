//! The release family's configuration: what the checkpoint's tensor shapes say (spec §3.7) and
//! what only `args.json` says (the stage order and the flags that change the graph), with the
//! released sizes as presets (spec §3.1, §3.6).

use super::weights::StateDict;
use candle_core::{Result, bail};
use serde::Serialize;
use stablehand_geometry::state::HAND_DIM;

/// Width of one attention head in every release model.
pub const HEAD_DIM: usize = 64;
/// Rotary channels at the start of each DiT head (half-split), spec §3.3.
pub const ROTARY_DIM: usize = 32;

/// A cross-attention stage of a DiT block, in `cross_attn_order`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Cross {
    Scene,
    Head,
    Obs,
}

impl Cross {
    pub fn name(self) -> &'static str {
        match self {
            Cross::Scene => "scene",
            Cross::Head => "head",
            Cross::Obs => "obs",
        }
    }
}

/// Switches of the training code the release refuses when set (`utils/model_util.py`).
pub const UNSUPPORTED: &[&str] = &[
    "action_feat_dim",
    "action_in_dit",
    "use_skeleton_token",
    "use_mask_signal",
    "presence_head",
    "q_adaln_perhand",
    "detection_aware_attn",
    "dit_depth_cond_dim",
    "qn_cam_ca_dim",
    "qn_cross_hand_attention",
    "qn_delta_dim",
    "qn_depth_drop_abs",
    "qn_geo_layernorm",
    "qn_kpt2d_dim",
    "qn_proposal_trans_layernorm",
    "qn_reproj_dim",
    "qn_scene_feat_dim",
    "qn_visual_layernorm",
    "qn_visual_perhand",
    "qn_visual_proj_dim",
];

/// The training namespace of a checkpoint (`args.json`, a flat JSON object). Absent keys take
/// the release code's defaults.
#[derive(Clone, Debug, Default)]
pub struct ReleaseArgs {
    pub raw: serde_json::Map<String, serde_json::Value>,
}

impl ReleaseArgs {
    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        match serde_json::from_str(text) {
            Ok(serde_json::Value::Object(raw)) => Ok(Self { raw }),
            Ok(_) => Err("args.json is not a JSON object".into()),
            Err(e) => Err(format!("args.json is not valid JSON: {e}")),
        }
    }

    /// A boolean flag (absent or null → false; `0`/`1` accepted as argparse writes them).
    pub fn flag(&self, key: &str) -> Result<bool> {
        match self.raw.get(key) {
            None | Some(serde_json::Value::Null) => Ok(false),
            Some(serde_json::Value::Bool(b)) => Ok(*b),
            Some(serde_json::Value::Number(n)) if n.as_i64().is_some() => Ok(n.as_i64() != Some(0)),
            Some(other) => bail!("args.json: '{key}' should be true or false, found {other}"),
        }
    }

    pub fn string(&self, key: &str) -> Result<Option<String>> {
        match self.raw.get(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(serde_json::Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => bail!("args.json: '{key}' should be a string, found {other}"),
        }
    }

    pub fn number(&self, key: &str) -> Result<Option<f64>> {
        match self.raw.get(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(serde_json::Value::Number(n)) => Ok(n.as_f64()),
            Some(other) => bail!("args.json: '{key}' should be a number, found {other}"),
        }
    }

    /// The options the release itself refuses (`utils/model_util.py`), each named.
    pub fn check_supported(&self) -> Result<()> {
        let must_be = |key: &str, want: &str| -> Result<()> {
            match self.string(key)? {
                Some(v) if v != want => bail!(
                    "args.json: {key} = {v:?} is not supported by the release (only {want:?})"
                ),
                _ => Ok(()),
            }
        };
        must_be("trans_residual_frame", "world")?;
        must_be("trans_base_edge_mode", "clamp")?;
        must_be("fm_pred_type", "v")?;
        match self.string("qn_arch")?.as_deref() {
            Some("transformer_cam_state") => {}
            other => bail!(
                "args.json: qn_arch = {other:?}; the release supports only \"transformer_cam_state\""
            ),
        }
        if let Some(g) = self.number("q_granularity")?
            && g.trunc() != 2.0
        {
            bail!("args.json: q_granularity = {g}; the release supports only 2");
        }
        let on: Vec<&str> = UNSUPPORTED
            .iter()
            .copied()
            .filter(|k| self.truthy(k))
            .collect();
        if !on.is_empty() {
            bail!(
                "args.json: options the release does not support are set: {}",
                on.join(", ")
            );
        }
        if self.flag("qn_da3_depth_layernorm")? {
            bail!("args.json: qn_da3_depth_layernorm = true is not supported by the release");
        }
        match self.string("vit_obs_mode")?.as_deref() {
            None | Some("") | Some("perhand") => {}
            Some(m) => {
                bail!("args.json: vit_obs_mode = {m:?}; the release supports \"\" and \"perhand\"")
            }
        }
        if self.flag("vit_obs_missing_token")?
            && self.string("vit_obs_mode")?.as_deref() != Some("perhand")
        {
            bail!("args.json: vit_obs_missing_token needs vit_obs_mode = \"perhand\"");
        }
        match self.string("tcanon_mano_left")?.as_deref() {
            None | Some("patched") | Some("official") => {}
            Some(m) => bail!(
                "args.json: tcanon_mano_left = {m:?}; the release supports \"patched\" and \"official\""
            ),
        }
        Ok(())
    }

    /// Python truthiness of a value (`0`, `false`, `""`, null and absent are false).
    fn truthy(&self, key: &str) -> bool {
        match self.raw.get(key) {
            None | Some(serde_json::Value::Null) => false,
            Some(serde_json::Value::Bool(b)) => *b,
            Some(serde_json::Value::Number(n)) => n.as_f64() != Some(0.0),
            Some(serde_json::Value::String(s)) => !s.is_empty(),
            Some(serde_json::Value::Array(a)) => !a.is_empty(),
            Some(serde_json::Value::Object(o)) => !o.is_empty(),
        }
    }

    /// The data-pipeline options this port implements only at the released values (the
    /// harness does not need them; `graph/release.yaml` does): each other value is refused,
    /// named, rather than run differently from the release.
    pub fn check_pipeline(&self) -> Result<()> {
        if self.flag("proposal_orient_flip")? {
            bail!(
                "args.json: proposal_orient_flip = true (row-6D world proposals) is not implemented"
            );
        }
        if self.flag("da3_no_r_w2d")? {
            bail!("args.json: da3_no_r_w2d = true (no 90° camera roll) is not implemented");
        }
        if self.raw.contains_key("use_da3_train") && !self.flag("use_da3_train")? {
            bail!(
                "args.json: use_da3_train = false (the GT camera instead of the estimated one) is not implemented: the graph always passes --camera"
            );
        }
        match self.string("tcanon_hand_convention")?.as_deref() {
            None | Some("legacy") | Some("cols_unified") => {}
            Some(c) => bail!(
                "args.json: tcanon_hand_convention = {c:?} is not implemented (legacy and cols_unified are)"
            ),
        }
        match self.raw.get("gravity_canonical") {
            Some(serde_json::Value::Null) => {
                bail!("args.json: gravity_canonical = null (no canonical frame) is not implemented")
            }
            _ => Ok(()),
        }
    }

    /// The QN's own checks: error-mode output, two components per hand.
    pub fn check_quality_net(&self) -> Result<()> {
        if let Some(mode) = self.string("qn_output_mode")?
            && mode != "error"
        {
            bail!("args.json: qn_output_mode = {mode:?}; the release QN must be \"error\"");
        }
        if let Some(g) = self.number("q_granularity")?
            && g != 2.0
        {
            bail!("args.json: q_granularity = {g}; the release QN must be 2");
        }
        Ok(())
    }

    /// `cross_attn_order` as stages: a permutation of scene, action, head, obs (as the release
    /// asserts); `action` is dropped, `scene` kept only with a scene encoder.
    pub fn cross_order(&self, scene: bool) -> Result<Vec<Cross>> {
        let order = self
            .string("cross_attn_order")?
            .unwrap_or_else(|| "scene,action,head,obs".into());
        let parts: Vec<&str> = order
            .split(',')
            .map(str::trim)
            .filter(|p| !p.is_empty())
            .collect();
        let mut sorted = parts.clone();
        sorted.sort_unstable();
        if sorted != ["action", "head", "obs", "scene"] {
            bail!(
                "args.json: cross_attn_order {order:?} must name each of scene, action, head, obs exactly once"
            );
        }
        Ok(parts
            .into_iter()
            .filter_map(|p| match p {
                "scene" if scene => Some(Cross::Scene),
                "head" => Some(Cross::Head),
                "obs" => Some(Cross::Obs),
                _ => None,
            })
            .collect())
    }
}

/// `HandDiTModel` (spec §3.1–3.4).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DitConfig {
    pub layers: usize,
    pub heads: usize,
    /// Scene token width S; 0 = no scene encoder or scene stage.
    pub scene_dim: usize,
    /// Width of the per-frame quality input of `q_embed` (4 = per component, 2 = per hand, 0 = off).
    pub q_adaln_dim: usize,
    /// The per-hand effective time appended to each token's input.
    pub eff_t: bool,
    /// Add the crop embedding (`no_crop_embed` off; `crop_proj` is stored either way).
    pub crop_embed: bool,
    /// Offset RoPE positions by `crop_info[0, 2]` (`no_tarope` off; RoPE itself always runs).
    pub rope_offset: bool,
    /// `betas_embed` starts with a LayerNorm(20).
    pub betas_ln: bool,
    pub ff_inner: usize,
    pub cross: Vec<Cross>,
}

impl DitConfig {
    /// The released size: 8 layers × 8 heads (D 512), scene width `scene_dim`, modality tokens
    /// with per-component q, stages scene, head, obs.
    pub fn released(scene_dim: usize) -> Self {
        Self {
            layers: 8,
            heads: 8,
            scene_dim,
            q_adaln_dim: 4,
            eff_t: true,
            crop_embed: true,
            rope_offset: true,
            betas_ln: false,
            ff_inner: 4 * 512,
            cross: if scene_dim > 0 {
                vec![Cross::Scene, Cross::Head, Cross::Obs]
            } else {
                vec![Cross::Head, Cross::Obs]
            },
        }
    }

    pub fn dim(&self) -> usize {
        self.heads * HEAD_DIM
    }

    /// Modulation triples (shift, scale, gate) per block: self-attention 0, the cross stages
    /// 1.. in their order, the feed-forward last (spec §3.3).
    pub fn stages(&self) -> usize {
        2 + self.cross.len()
    }

    /// Self-configuration from the `model` state_dict (spec §3.7) and `args.json`.
    pub fn from_weights(sd: &StateDict, args: &ReleaseArgs) -> Result<Self> {
        let dims = |name: &str| -> Result<&[usize]> {
            sd.shape(name).ok_or_else(|| {
                candle_core::Error::Msg(format!("{}: missing tensor '{name}'", sd.source))
            })
        };
        let layers = (0..)
            .take_while(|i| sd.contains(&format!("transformer_blocks.{i}.attn1.to_q.weight")))
            .count();
        if layers == 0 {
            bail!(
                "{}: no transformer_blocks.*: not a HandDiTModel state_dict",
                sd.source
            );
        }
        let d = sd.dim("transformer_blocks.0.attn1.to_q.weight", 0)?;
        if d % HEAD_DIM != 0 {
            bail!(
                "{}: width {d} is not a multiple of the head width {HEAD_DIM}",
                sd.source
            );
        }
        if !sd.contains("wrist_proj_in.weight") {
            bail!(
                "{}: no wrist_proj_in.weight: only the modality-token DiT (4 tokens per frame) is supported",
                sd.source
            );
        }
        let eff_t = match sd.dim("wrist_proj_in.weight", 1)? {
            10 => true,
            9 => false,
            n => bail!(
                "{}: wrist_proj_in.weight takes {n} inputs (9 or 10 expected)",
                sd.source
            ),
        };
        let q_adaln_dim = sd.opt_dim("q_embed.0.weight", 1)?.unwrap_or(0);
        if !matches!(q_adaln_dim, 0 | 4) {
            bail!(
                "{}: q_embed takes {q_adaln_dim} qualities per frame; release inference feeds 4 (q_adaln with use_percomp_q)",
                sd.source
            );
        }
        let scene_dim = sd.opt_dim("scene_encoder.0.weight", 0)?.unwrap_or(0);
        let betas_ln = sd
            .shape("betas_embed.0.weight")
            .is_some_and(|s| s.len() == 1);
        let ff_inner = sd.dim("transformer_blocks.0.ff.w1.weight", 0)?;
        let cfg = Self {
            layers,
            heads: d / HEAD_DIM,
            scene_dim,
            q_adaln_dim,
            eff_t: eff_t && !args.flag("no_eff_t")?,
            crop_embed: !args.flag("no_crop_embed")?,
            rope_offset: !args.flag("no_tarope")?,
            betas_ln,
            ff_inner,
            cross: args.cross_order(scene_dim > 0)?,
        };
        let table = dims("transformer_blocks.0.scale_shift_table")?;
        if table != [1, 1, 3 * cfg.stages(), d] {
            bail!(
                "{}: transformer_blocks.0.scale_shift_table is {table:?}, expected [1, 1, {}, {d}] for {} stages",
                sd.source,
                3 * cfg.stages(),
                cfg.stages()
            );
        }
        Ok(cfg)
    }
}

/// `QualityGatedConditioning` (spec §3.5).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GateConfig {
    pub dim: usize,
    /// Raw visual width V (0 = no visual input).
    pub visual: usize,
    /// Visual projection width P (0 = none: the LayerNormed feature goes in as is).
    pub proj: usize,
    pub missing_token: bool,
    /// Gate the tokens by quality (`no_quality_cond_gate` off).
    pub gated: bool,
}

impl GateConfig {
    pub fn released(dim: usize, visual: usize, proj: usize) -> Self {
        Self {
            dim,
            visual,
            proj,
            missing_token: true,
            gated: true,
        }
    }

    /// The visual part of the observation encoder's input.
    pub fn visual_width(&self) -> usize {
        if self.proj > 0 {
            self.proj
        } else {
            self.visual
        }
    }

    pub fn from_weights(sd: &StateDict, args: &ReleaseArgs) -> Result<Self> {
        let enc = [
            sd.dim("obs_encoder.0.weight", 0)?,
            sd.dim("obs_encoder.0.weight", 1)?,
        ];
        let visual = sd.opt_dim("vit_ln.weight", 0)?.unwrap_or(0);
        let proj = sd.opt_dim("visual_proj.weight", 0)?.unwrap_or(0);
        let cfg = Self {
            dim: enc[0],
            visual,
            proj,
            missing_token: sd.contains("vit_missing"),
            gated: !args.flag("no_quality_cond_gate")?,
        };
        let want = HAND_DIM + cfg.visual_width();
        if enc[1] != want {
            bail!(
                "{}: obs_encoder.0.weight takes {} inputs; {HAND_DIM} + visual {} = {want} expected",
                sd.source,
                enc[1],
                cfg.visual_width()
            );
        }
        Ok(cfg)
    }
}

/// `QualityNetworkTransformer` (spec §3.6). Per hand and frame its input is [proposal_cam
/// block 54 ; visual V (zeros at inference) ; camera feature ; depth signal ; confidence].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct QnConfig {
    pub d_model: usize,
    pub heads: usize,
    pub layers: usize,
    pub ff: usize,
    pub visual: usize,
    pub cam: usize,
    pub depth: usize,
    /// The raw confidence is the last input (`qn_no_det_flag` off).
    pub det_flag: bool,
}

impl QnConfig {
    pub fn released() -> Self {
        Self {
            d_model: 256,
            heads: 4,
            layers: 4,
            ff: 1024,
            visual: 0,
            cam: 9,
            depth: 3,
            det_flag: true,
        }
    }

    pub fn input(&self) -> usize {
        HAND_DIM + self.visual + self.cam + self.depth + usize::from(self.det_flag)
    }

    pub fn from_weights(sd: &StateDict, args: &ReleaseArgs) -> Result<Self> {
        if !sd.contains("input_proj.0.weight") {
            bail!(
                "{}: missing tensor 'input_proj.0.weight': not a release QN",
                sd.source
            );
        }
        let inp = [
            sd.dim("input_proj.0.weight", 0)?,
            sd.dim("input_proj.0.weight", 1)?,
        ];
        let count = |key: &str, default: usize| -> Result<usize> {
            match args.number(key)? {
                Some(v) if v >= 0.0 && v.fract() == 0.0 => Ok(v as usize),
                Some(v) => bail!("args.json: {key} = {v} is not a non-negative integer"),
                None => Ok(default),
            }
        };
        let cam = count("qn_cam_feat_dim", 9)?;
        let depth = count("qn_da3_depth_dim", 0)?;
        let det_flag = !args.flag("qn_no_det_flag")?;
        let fixed = HAND_DIM + cam + depth + usize::from(det_flag);
        let Some(visual) = inp[1].checked_sub(fixed) else {
            bail!(
                "{}: input_proj.0.weight takes {} inputs, fewer than {HAND_DIM} + camera {cam} + depth {depth} + confidence {} of args.json",
                sd.source,
                inp[1],
                usize::from(det_flag)
            );
        };
        if let Some(v) = args.number("visual_dim")?
            && v as usize != visual
        {
            bail!(
                "{}: input_proj.0.weight implies a visual width {visual}, args.json visual_dim is {v}",
                sd.source
            );
        }
        let layers = (0..)
            .take_while(|i| sd.contains(&format!("encoder.layers.{i}.self_attn.in_proj_weight")))
            .count();
        let d_model = inp[0];
        let heads = count("qn_heads", 4)?;
        if layers == 0 || heads == 0 || d_model % heads != 0 {
            bail!(
                "{}: {layers} encoder layers of width {d_model} with {heads} heads: not a release QN",
                sd.source
            );
        }
        match sd.shape("q_head.2.weight") {
            Some([2, _]) => {}
            Some(s) => bail!(
                "{}: q_head.2.weight is {s:?}; the release QN has 2 outputs per hand (qn_output_percomp)",
                sd.source
            ),
            None => bail!("{}: missing tensor 'q_head.2.weight'", sd.source),
        }
        Ok(Self {
            d_model,
            heads,
            layers,
            ff: sd
                .opt_dim("encoder.layers.0.linear1.weight", 0)?
                .unwrap_or(4 * d_model),
            visual,
            cam,
            depth,
            det_flag,
        })
    }
}
