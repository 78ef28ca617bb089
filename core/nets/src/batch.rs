//! The tensors both networks take, built from clips (`clip`): quality-network inputs and
//! training batches, denoiser conditioning and features, GT errors as the network predicts them.

use crate::clip::WorldClip;
use crate::denoiser::{Conditioning, DenoiserConfig};
use crate::normalization::Normalization;
use crate::quality_net::QnInputs;
use crate::train::QualityBatch;
use candle_core::{Device, Result, Tensor};
use stablehand_geometry::HandModel;
use stablehand_geometry::camera::CAMERA_DIM;
use stablehand_geometry::state::{HAND_DIM, STATE_DIM};

/// Stack per-clip rows into a [B, T, width] tensor.
fn stack(rows: Vec<Vec<f32>>, t: usize, width: usize, device: &Device) -> Result<Tensor> {
    let b = rows.len();
    Tensor::from_vec(rows.concat(), (b, t, width), device)
}

/// Quality-network inputs of a batch of equal-length clips: ȳ [B,T,108], δ [B,T,2], g [B,T,9].
pub fn quality_inputs(clips: &[&WorldClip], device: &Device) -> Result<(Tensor, Tensor, Tensor)> {
    let t = clips[0].frames();
    let obs = stack(
        clips.iter().map(|c| WorldClip::rows(&c.obs)).collect(),
        t,
        STATE_DIM,
        device,
    )?;
    let det = stack(
        clips
            .iter()
            .map(|c| {
                c.detected
                    .iter()
                    .flat_map(|d| d.map(|x| f32::from(u8::from(x))))
                    .collect()
            })
            .collect(),
        t,
        2,
        device,
    )?;
    let cam = stack(
        clips
            .iter()
            .map(|c| {
                c.camera
                    .iter()
                    .flat_map(|g| g.to_features())
                    .map(|v| v as f32)
                    .collect()
            })
            .collect(),
        t,
        CAMERA_DIM,
        device,
    )?;
    Ok((obs, det, cam))
}

/// The inputs a quality network reading `inputs` takes: (obs, δ, context) of
/// [`quality_inputs`] for the paper's, of [`crate::evidence::evidence_inputs`] for the evidence.
pub fn qn_inputs(
    inputs: QnInputs,
    clips: &[&WorldClip],
    device: &Device,
) -> Result<(Tensor, Tensor, Tensor)> {
    match inputs {
        QnInputs::Paper => quality_inputs(clips, device),
        QnInputs::Evidence => crate::evidence::evidence_inputs(clips, device),
    }
}

/// A quality-network training batch: targets log(1 + e) and the valid (t, h) mask.
pub fn quality_batch(
    inputs: QnInputs,
    clips: &[&WorldClip],
    model: &dyn HandModel,
    device: &Device,
) -> Result<QualityBatch> {
    let (obs, detected, context) = qn_inputs(inputs, clips, device)?;
    let t = clips[0].frames();
    let (mut target, mut valid) = (Vec::new(), Vec::new());
    for c in clips {
        for e in c.errors(model) {
            target.extend(e.map(|x| x.map_or(0.0, |v| v.ln_1p() as f32)));
            valid.extend([e[0].is_some(), e[2].is_some()].map(|v| f32::from(u8::from(v))));
        }
    }
    let b = clips.len();
    Ok(QualityBatch {
        obs,
        detected,
        context,
        target_log1p: Tensor::from_vec(target, (b, t, 4), device)?,
        valid: Tensor::from_vec(valid, (b, t, 2), device)?,
    })
}

/// The learned features a denoiser of `cfg` takes, for a batch of equal-length clips: scene
/// [B,T,S] when S > 0 and visual [B,T,2,V] when V > 0, zeros for a clip without them (the
/// release's convention for a missing feature). A clip whose features have another width is
/// an error naming it.
pub fn feature_inputs(
    clips: &[&WorldClip],
    cfg: &DenoiserConfig,
    device: &Device,
) -> Result<(Option<Tensor>, Option<Tensor>)> {
    let t = clips[0].frames();
    // [B, T, k·w] from each clip's per-frame vectors (k per frame), zeros where a clip has none.
    let per_clip =
        |what: &str, w: usize, k: usize, get: &dyn Fn(&WorldClip) -> Option<Vec<&[f32]>>| {
            let mut rows = Vec::with_capacity(clips.len());
            for c in clips {
                rows.push(match get(c) {
                    Some(v) => {
                        if let Some(f) = v.iter().find(|f| f.len() != w) {
                            candle_core::bail!(
                                "clip '{}': {what} features are {} wide, the denoiser takes {w}",
                                c.id,
                                f.len()
                            );
                        }
                        v.concat()
                    }
                    None => vec![0.0; t * k * w],
                });
            }
            stack(rows, t, k * w, device)
        };
    let scene = (cfg.scene_dim > 0)
        .then(|| {
            per_clip("scene", cfg.scene_dim, 1, &|c| {
                c.features
                    .scene
                    .as_ref()
                    .map(|v| v.iter().map(Vec::as_slice).collect())
            })
        })
        .transpose()?;
    let visual = (cfg.visual_dim > 0)
        .then(|| {
            per_clip("visual", cfg.visual_dim, 2, &|c| {
                c.features
                    .visual
                    .as_ref()
                    .map(|v| v.iter().flatten().map(Vec::as_slice).collect())
            })?
            .reshape((clips.len(), t, 2, cfg.visual_dim))
        })
        .transpose()?;
    Ok((scene, visual))
}

/// Denoiser inputs in normalised state space: x₁ (normalised GT) and the conditioning, with the
/// observation zeroed (after normalisation) where a hand is undetected.
pub fn denoiser_inputs(
    clips: &[&WorldClip],
    norm: &Normalization,
    cfg: &DenoiserConfig,
    device: &Device,
) -> Result<(Tensor, Conditioning)> {
    let t = clips[0].frames();
    let (obs, det, camera) = quality_inputs(clips, device)?;
    let x1 = norm.normalize(&stack(
        clips.iter().map(|c| WorldClip::rows(&c.gt)).collect(),
        t,
        STATE_DIM,
        device,
    )?)?;
    let mask = broadcast_detected(&det)?;
    let obs = (norm.normalize(&obs)? * mask)?;
    let (scene, visual) = feature_inputs(clips, cfg, device)?;
    Ok((
        x1,
        Conditioning {
            camera,
            obs,
            scene,
            visual,
        },
    ))
}

/// δ [B,T,2] → a [B,T,108] mask over each hand's 54 channels.
pub fn broadcast_detected(det: &Tensor) -> Result<Tensor> {
    let idx: Vec<u32> = (0..STATE_DIM).map(|c| (c / HAND_DIM) as u32).collect();
    det.contiguous()?
        .index_select(&Tensor::from_vec(idx, STATE_DIM, det.device())?, 2)
}

/// The frozen quality network's ê (mm) for a batch of clips: [clip][frame] → [L_W, L_F, R_W, R_F].
pub fn predicted_errors(
    qn: &crate::QualityNet,
    clips: &[&WorldClip],
    device: &Device,
) -> Result<Vec<Vec<[f64; 4]>>> {
    let (obs, detected, context) = qn_inputs(qn.config().inputs, clips, device)?;
    let o = qn.forward(
        &crate::QualityInput {
            obs: &obs,
            detected: &detected,
            context: &context,
        },
        false,
    )?;
    let e = crate::quality_net::errors_from_output(&o)?.to_vec3::<f32>()?;
    Ok(e.into_iter()
        .map(|c| {
            c.into_iter()
                .map(|f| [f[0] as f64, f[1] as f64, f[2] as f64, f[3] as f64])
                .collect()
        })
        .collect())
}

/// q̂ [B,T,4] as a tensor from per-frame quality rows.
pub fn quality_tensor(q: &[Vec<[f64; 4]>], device: &Device) -> Result<Tensor> {
    let t = q[0].len();
    let flat: Vec<f32> = q
        .iter()
        .flatten()
        .flat_map(|r| r.map(|v| v as f32))
        .collect();
    Tensor::from_vec(flat, (q.len(), t, 4), device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clip::Features;
    use crate::clip::tests::clip;
    use stablehand_geometry::OpenSkeleton;

    #[test]
    fn features_follow_windows_and_padding_into_the_conditioning() {
        let mut c = clip();
        c.features = Features {
            scene: Some((0..6).map(|t| vec![t as f32, 1.0, 2.0]).collect()),
            visual: Some(
                (0..6)
                    .map(|t| [vec![t as f32, 0.5], vec![-1.0, t as f32]])
                    .collect(),
            ),
            confidence: None,
        };
        let cfg = DenoiserConfig {
            scene_dim: 3,
            visual_dim: 2,
            ..DenoiserConfig::small()
        };
        // Frames 2..6, padded to 6: the last two frames are zeros.
        let w = c.window(2, 4).padded(6);
        let plain = clip();
        let (scene, visual) = feature_inputs(&[&w, &plain], &cfg, &Device::Cpu).unwrap();
        let scene = scene.unwrap().to_vec3::<f32>().unwrap();
        assert_eq!(scene[0][0], vec![2.0, 1.0, 2.0]);
        assert_eq!(scene[0][3], vec![5.0, 1.0, 2.0]);
        assert_eq!(scene[0][4], vec![0.0; 3]);
        assert_eq!(
            scene[1],
            vec![vec![0.0; 3]; 6],
            "a clip without features gets zeros"
        );
        let visual = visual.unwrap();
        assert_eq!(visual.dims(), &[2, 6, 2, 2]);
        let v = visual.get(0).unwrap().to_vec3::<f32>().unwrap();
        assert_eq!(v[1], vec![vec![3.0, 0.5], vec![-1.0, 3.0]]);
        // The small preset takes no features; a wrong width is refused with the clip named.
        assert!(matches!(
            feature_inputs(&[&w], &DenoiserConfig::small(), &Device::Cpu).unwrap(),
            (None, None)
        ));
        let wide = DenoiserConfig {
            scene_dim: 4,
            ..cfg
        };
        let err = feature_inputs(&[&w], &wide, &Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(err.contains("c[2..6]") && err.contains("scene"), "{err}");
    }

    #[test]
    fn batches_have_the_documented_shapes() {
        let c = clip();
        let b = quality_batch(QnInputs::Paper, &[&c, &c], &OpenSkeleton, &Device::Cpu).unwrap();
        assert_eq!(b.obs.dims(), &[2, 6, 108]);
        assert_eq!(b.context.dims(), &[2, 6, 9]);
        let e = quality_batch(QnInputs::Evidence, &[&c, &c], &OpenSkeleton, &Device::Cpu).unwrap();
        assert_eq!(e.context.dims(), &[2, 6, 32]);
        assert_eq!(b.target_log1p.dims(), &[2, 6, 4]);
        assert_eq!(b.valid.to_vec3::<f32>().unwrap()[0][2], vec![1.0, 0.0]);
        let norm = Normalization {
            mean: vec![0.5; 108],
            std: vec![2.0; 108],
        };
        let (x1, cond) =
            denoiser_inputs(&[&c], &norm, &DenoiserConfig::small(), &Device::Cpu).unwrap();
        assert_eq!(x1.dims(), &[1, 6, 108]);
        let o = cond.obs.to_vec3::<f32>().unwrap();
        assert!(
            o[0][2][54..].iter().all(|&v| v == 0.0),
            "undetected hand stays zero after normalisation"
        );
        assert!(o[0][2][..54].iter().any(|&v| v != 0.0));
    }
}
