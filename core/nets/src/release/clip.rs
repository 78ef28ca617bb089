//! One clip through the release's inference (spec §1, §4–§8), from the observation stream's
//! per-frame data to world-frame hand states: the QN's camera-frame input, the lifted world
//! proposal, the residual translation base, normalisation with its "any hand detected" rule,
//! the window-relative head features, the quality maps, the gate, the solve, and back.

use super::sampler::{self, SolveInputs};
use super::{DitInputs, HandDit, QnInputs, QualityGate, ReleaseQualityNet};
use candle_core::{Device, Result, Tensor, bail};
use stablehand_geometry::state::HandState;
use stablehand_geometry::state::{STATE_DIM, THETA};
use stablehand_geometry::translation_base::{BaseConfig, accepted, base_of_accepted};
use stablehand_geometry::{Mat3, Vec3};

/// Per-hand block width of the 108-d state.
const HAND: usize = stablehand_geometry::state::HAND_DIM;

/// What the release needs of a clip, per frame (camera-frame proposals in the project layout
/// [p 3, r6 columns, θ 45] with the estimator's raw rotation columns; the canonical camera
/// `cam_feats` = [R_wc columns 0–1, centre]).
#[derive(Clone, Debug)]
pub struct ClipInputs {
    pub pose_cam: Vec<[[f32; HAND]; 2]>,
    pub detected: Vec<[bool; 2]>,
    pub confidence: Vec<[f32; 2]>,
    pub cam_feats: Vec<[f32; 9]>,
    pub depth: Option<Vec<[[f32; 3]; 2]>>,
    pub visual: Option<Vec<[Vec<f32>; 2]>>,
    pub scene: Option<Vec<Vec<f32>>>,
    /// [left 10 ; right 10].
    pub betas: [f32; 20],
}

impl ClipInputs {
    pub fn frames(&self) -> usize {
        self.pose_cam.len()
    }
}

/// The checkpoint's pipeline settings from `args.json` (spec §7).
#[derive(Clone, Debug)]
pub struct ClipSettings {
    pub base: Option<BaseConfig>,
    pub anchor_conf_min: f64,
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    /// σ = [σ_w, σ_f, σ_w, σ_f] (mm).
    pub sigma: [f32; 4],
    pub steps: usize,
}

/// Project layout [p, r6, θ] → release layout [r6, θ, transl] (transl = p: no J0 without MANO).
fn to_release(block: &[f32; HAND]) -> [f32; HAND] {
    let mut out = [0f32; HAND];
    out[..6].copy_from_slice(&block[3..9]);
    out[6..51].copy_from_slice(&block[THETA]);
    out[51..].copy_from_slice(&block[..3]);
    out
}

/// Gram–Schmidt of two 3-vectors as columns (`+eps` in the norms).
fn decode(a: [f32; 3], b: [f32; 3], eps: f32) -> Mat3 {
    let v = |x: [f32; 3]| Vec3::new(f64::from(x[0]), f64::from(x[1]), f64::from(x[2]));
    let (a, b) = (v(a), v(b));
    let b1 = a / (a.norm() + f64::from(eps));
    let b2 = b - b1 * b1.dot(&b);
    let b2 = b2 / (b2.norm() + f64::from(eps));
    Mat3::from_columns(&[b1, b2, b1.cross(&b2)])
}

fn camera(g: &[f32; 9], eps: f32) -> (Mat3, Vec3) {
    (
        decode([g[0], g[1], g[2]], [g[3], g[4], g[5]], eps),
        Vec3::new(f64::from(g[6]), f64::from(g[7]), f64::from(g[8])),
    )
}

/// `proposal_cam` [T,108] (the QN input, spec §3.6): each hand's camera-frame block in the
/// release layout, zero where undetected.
pub fn proposal_cam(c: &ClipInputs) -> Vec<f32> {
    let mut out = vec![0f32; c.frames() * STATE_DIM];
    for (t, frame) in c.pose_cam.iter().enumerate() {
        for h in 0..2 {
            if c.detected[t][h] {
                out[t * STATE_DIM + h * HAND..t * STATE_DIM + (h + 1) * HAND]
                    .copy_from_slice(&to_release(&frame[h]));
            }
        }
    }
    out
}

/// The world proposal [T][108] (spec §3.6, literally): R_world columns = R_wc · raw camera
/// columns, transl = R_wc·t_cam + c, θ copied; zero where undetected.
pub fn world_proposal(c: &ClipInputs) -> Vec<[f32; STATE_DIM]> {
    (0..c.frames())
        .map(|t| {
            let (r_wc, centre) = camera(&c.cam_feats[t], 1e-8);
            let mut x = [0f32; STATE_DIM];
            for h in 0..2 {
                if !c.detected[t][h] {
                    continue;
                }
                let b = to_release(&c.pose_cam[t][h]);
                let col =
                    |k: usize| Vec3::new(f64::from(b[k]), f64::from(b[k + 1]), f64::from(b[k + 2]));
                let tr = col(51);
                let world = [r_wc * col(0), r_wc * col(3), r_wc * tr + centre];
                let o = h * HAND;
                for (k, v) in world[0].iter().chain(world[1].iter()).enumerate() {
                    x[o + k] = *v as f32;
                }
                x[o + 6..o + 51].copy_from_slice(&b[6..51]);
                for k in 0..3 {
                    x[o + 51 + k] = world[2][k] as f32;
                }
            }
            x
        })
        .collect()
}

/// The residual base [T][2] of spec §7 from the world proposal's translations: accepted frames
/// start with conf > 0, then the flip guard and `anchor_conf_min` where each keeps a frame.
pub fn residual_base(
    proposal: &[[f32; STATE_DIM]],
    confidence: &[[f32; 2]],
    cfg: &BaseConfig,
    anchor_conf_min: f64,
) -> Vec<[[f32; 3]; 2]> {
    let wrists: Vec<[Option<Vec3>; 2]> = proposal
        .iter()
        .zip(confidence)
        .map(|(x, c)| {
            std::array::from_fn(|h| {
                let o = h * HAND + 51;
                (c[h] > 0.0)
                    .then(|| Vec3::new(f64::from(x[o]), f64::from(x[o + 1]), f64::from(x[o + 2])))
            })
        })
        .collect();
    let mut acc = accepted(&wrists, cfg);
    if anchor_conf_min > 0.0 {
        for h in 0..2 {
            let keep = |t: usize| f64::from(confidence[t][h]) >= anchor_conf_min;
            if (0..acc.len()).any(|t| acc[t][h].is_some() && keep(t)) {
                for (t, a) in acc.iter_mut().enumerate() {
                    if !keep(t) {
                        a[h] = None;
                    }
                }
            }
        }
    }
    base_of_accepted(&acc, cfg)
        .into_iter()
        .map(|b| b.map(|v| [v.x as f32, v.y as f32, v.z as f32]))
        .collect()
}

/// Window-relative head features [T][9] (spec §8, the release's composition literally):
/// rows 0–1 of R_wc(0)·R_wc(t)ᵀ and R_wc(0)·(c_t − c₀).
pub fn head_features(cam_feats: &[[f32; 9]]) -> Vec<[f32; 9]> {
    // Row-decoding the column 6D gives M_t = R_wc(t)ᵀ (F.normalize: eps 1e-12).
    let m = |g: &[f32; 9]| camera(g, 0.0).0.transpose();
    let Some(first) = cam_feats.first() else {
        return vec![];
    };
    let (m0, c0) = (m(first), camera(first, 0.0).1);
    cam_feats
        .iter()
        .map(|g| {
            let rel = m0.transpose() * m(g);
            let t = m0.transpose() * (camera(g, 0.0).1 - c0);
            let mut out = [0f32; 9];
            for k in 0..3 {
                out[k] = rel[(0, k)] as f32;
                out[3 + k] = rel[(1, k)] as f32;
                out[6 + k] = t[k] as f32;
            }
            out
        })
        .collect()
}

/// The result of one clip: world states (project layout, translation = MANO transl) and the
/// QN's error and quality per frame [L_w, L_f, R_w, R_f].
pub struct ClipOutput {
    pub states: Vec<[HandState; 2]>,
    pub error_mm: Vec<[f32; 4]>,
    pub quality: Vec<[f32; 4]>,
}

/// One value per frame and component [L_w, L_f, R_w, R_f].
pub type PerFrame = Vec<[f32; 4]>;

/// The release models of one checkpoint.
pub struct Release<'a> {
    /// Needed by [`Release::quality`] only.
    pub qn: Option<&'a ReleaseQualityNet>,
    pub dit: &'a HandDit,
    pub gate: &'a QualityGate,
    pub settings: &'a ClipSettings,
    pub device: Device,
}

fn tensor(v: Vec<f32>, shape: &[usize], dev: &Device) -> Result<Tensor> {
    Tensor::from_vec(v, shape, dev)
}

impl Release<'_> {
    /// QN error and quality per frame (spec §4).
    pub fn quality(&self, c: &ClipInputs) -> Result<(PerFrame, PerFrame)> {
        let t = c.frames();
        let dev = &self.device;
        let Some(qn) = self.qn else {
            bail!("no quality network loaded");
        };
        let cfg = qn.config();
        let depth = match (&c.depth, cfg.depth) {
            (_, 0) => None,
            (Some(d), 3) => Some(tensor(
                d.iter().flatten().flatten().copied().collect(),
                &[1, t, 2, 3],
                dev,
            )?),
            (Some(_), n) => {
                bail!("the quality network takes {n} depth cues per hand; the clip has 3")
            }
            (None, _) => {
                bail!("the release quality network needs the depth-signal cache (ingest --depth)")
            }
        };
        let o = qn.forward(&QnInputs {
            proposal_cam: &tensor(proposal_cam(c), &[1, t, STATE_DIM], dev)?,
            confidence: &tensor(
                c.confidence.iter().flatten().copied().collect(),
                &[1, t, 2],
                dev,
            )?,
            cam_feats: &tensor(
                c.cam_feats.iter().flatten().copied().collect(),
                &[1, t, 9],
                dev,
            )?,
            depth: depth.as_ref(),
        })?;
        let o: Vec<f32> = o.flatten_all()?.to_vec1()?;
        // The release refuses a clip whose QN output is not finite.
        if let Some(i) = o.iter().position(|v| !v.is_finite()) {
            bail!(
                "the quality network's output is not finite at frame {}",
                i / 4
            );
        }
        let (e, q) = sampler::quality_from_output(&o, self.settings.sigma);
        let four = |v: &[f32]| -> Vec<[f32; 4]> {
            v.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
        };
        Ok((four(&e), four(&q)))
    }

    /// The whole clip: quality (or `q` given, [T][4]), then the solve from `noise` [108·T]
    /// (channel-major, as `randn(1,108,T)`), back to world states.
    pub fn run(&self, c: &ClipInputs, q: Option<&[[f32; 4]]>, noise: &[f32]) -> Result<ClipOutput> {
        let t = c.frames();
        let s = self.settings;
        let dev = &self.device;
        if noise.len() != STATE_DIM * t {
            bail!(
                "noise has {} values, the clip needs {STATE_DIM} × {t}",
                noise.len()
            );
        }
        let (error_mm, quality) = match q {
            Some(q) => (vec![[0.0; 4]; t], q.to_vec()),
            None => self.quality(c)?,
        };
        // World proposal, residual base, normalisation (spec §6–§7).
        let mut prop = world_proposal(c);
        let base = match &s.base {
            Some(cfg) => residual_base(&prop, &c.confidence, cfg, s.anchor_conf_min),
            None => vec![[[0.0; 3]; 2]; t],
        };
        for (f, x) in prop.iter_mut().enumerate() {
            for h in 0..2 {
                if c.confidence[f][h] > 0.0 {
                    for k in 0..3 {
                        x[h * HAND + 51 + k] -= base[f][h][k];
                    }
                }
            }
        }
        let mut norm = vec![0f32; t * STATE_DIM];
        for (f, x) in prop.iter().enumerate() {
            if c.confidence[f][0] + c.confidence[f][1] > 0.0 {
                for k in 0..STATE_DIM {
                    norm[f * STATE_DIM + k] = (x[k] - s.mean[k]) / (s.std[k] + 1e-12);
                }
            }
        }
        let q_frame = tensor(quality.iter().flatten().copied().collect(), &[1, t, 4], dev)?;
        let q_hand = sampler::per_hand(&q_frame)?; // [1,T,2]
        let visual = match (&c.visual, self.gate.config().visual) {
            (_, 0) => None,
            (Some(v), w) => {
                let flat: Vec<f32> = v.iter().flatten().flatten().copied().collect();
                if flat.len() != t * 2 * w {
                    bail!(
                        "visual features of width {} per hand; the checkpoint takes {w}",
                        flat.len() / (2 * t).max(1)
                    );
                }
                Some(tensor(flat, &[1, t, 2, w], dev)?)
            }
            (None, w) => bail!(
                "the checkpoint's quality gate takes visual features (V = {w}): ingest --visual"
            ),
        };
        let norm_t = tensor(norm, &[1, t, STATE_DIM], dev)?;
        let obs_tokens = self.gate.forward(&norm_t, &q_hand, visual.as_ref())?;
        let scene = match (&c.scene, self.dit.config().scene_dim) {
            (_, 0) => None,
            (Some(sc), w) => {
                let flat: Vec<f32> = sc.iter().flatten().copied().collect();
                if flat.len() != t * w {
                    bail!(
                        "scene features of width {}; the checkpoint takes {w}",
                        flat.len() / t.max(1)
                    );
                }
                Some(tensor(flat, &[1, t, w], dev)?)
            }
            (None, w) => bail!("the checkpoint takes scene features (S = {w}): ingest --scene"),
        };
        let cond = DitInputs {
            crop_info: tensor(vec![0.0, 1.0, 0.0], &[1, 3], dev)?,
            head_motion: tensor(head_features(&c.cam_feats).concat(), &[1, t, 9], dev)?,
            obs_tokens,
            scene,
            betas: tensor(c.betas.to_vec(), &[1, 20], dev)?,
            q_per_frame: q_frame.clone(),
        };
        let x_prop = norm_t.transpose(1, 2)?.contiguous()?;
        let q_dim = sampler::per_channel(&q_frame)?;
        let sol = sampler::solve(
            self.dit,
            &SolveInputs {
                x_proposal: &x_prop,
                q_dim: &q_dim,
                q_hand: &q_hand.transpose(1, 2)?.contiguous()?,
                noise: &tensor(noise.to_vec(), &[1, STATE_DIM, t], dev)?,
                cond: &cond,
            },
            s.steps,
            false,
        )?;
        // De-normalise, add the base back, release layout → project layout (spec §6, §7).
        let x: Vec<f32> = sol.x_final.squeeze(0)?.t()?.flatten_all()?.to_vec1()?;
        let states = (0..t)
            .map(|f| {
                std::array::from_fn(|h| {
                    let mut v = [0f64; HAND];
                    for (k, o) in v.iter_mut().enumerate() {
                        let i = h * HAND + k;
                        *o = f64::from(x[f * STATE_DIM + i] * (s.std[i] + 1e-12) + s.mean[i]);
                    }
                    for k in 0..3 {
                        v[51 + k] += f64::from(base[f][h][k]);
                    }
                    HandState::from_release(&v, &Vec3::zeros())
                })
            })
            .collect();
        Ok(ClipOutput {
            states,
            error_mm,
            quality,
        })
    }
}
