//! `sampler`: the quality-aware flow-matching solve per clip (windows of the training length,
//! blended back into one trajectory), driven by the q of `--method`:
//!
//! | method | q̃ |
//! |---|---|
//! | `stablehand` | the quality network's q̂ (the `q` input) |
//! | `standard_fm` | 0 everywhere (plain conditional flow matching, Table 3) |
//! | `scalar_q` | one q per hand: the mean of its wrist and finger q̂ |
//! | `binary_q` | the detection flag δ |
//! | `median_q` | the median q̂ per component, over the clip (`--median-q` fixes it per corpus) |
//! | `oracle_q` | q from the GT errors (eqs. e_W, e_F with the σ the quality node uses) |

use super::Skipped;
use super::convert::{motion_rows, release_clip, world_clip_of_world_rows};
use crate::weights::WeightsArg;
use anyhow::{Result, bail};
use candle_core::Device;
use stablehand_geometry::HandState;
use stablehand_geometry::skeleton::{OpenSkeleton, Side};
use stablehand_geometry::state::STATE_DIM;
use stablehand_graph::node::NodeContext;
use stablehand_nets::clip::WorldClip;
use stablehand_nets::infer::Pipeline;
use stablehand_quality::{binary_quality, hand_errors, predicted_quality};
use stablehand_schemas::rows::{Observation, QualityRow, WorldObservation};
use std::path::PathBuf;
use std::process::ExitCode;

/// Which q drives the solve (the table in the module docs); the name is the method's in the
/// motion rows, the metrics and the Parquet directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum Method {
    Stablehand,
    StandardFm,
    ScalarQ,
    BinaryQ,
    MedianQ,
    OracleQ,
}

/// The name graphs give the sampler that trusts every detected observation (`--method
/// median_q --median-q 1,1,1,1 --output-stage true --name trust_all`): what the learned quality
/// has to add to.
pub const TRUST_ALL: &str = "trust_all";

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Stablehand => "stablehand",
            Method::StandardFm => "standard_fm",
            Method::ScalarQ => "scalar_q",
            Method::BinaryQ => "binary_q",
            Method::MedianQ => "median_q",
            Method::OracleQ => "oracle_q",
        }
    }

    /// The method of this name, if it is one of the sampler's.
    pub fn named(name: &str) -> Option<Self> {
        use clap::ValueEnum;
        Self::value_variants()
            .iter()
            .copied()
            .find(|m| m.name() == name)
    }
}

/// The quality-aware flow-matching sampler: the denoiser solved per clip from the quality-aware
/// start, then the output stage (`world`, `q` in; `motion` out).
#[derive(clap::Parser)]
pub struct Args {
    /// Trained weights (`qn/`, `dit/` as `stablehand train` writes them; default: the embedded
    /// pair), or `none` for a graph that runs the baselines only. A path that holds no trained
    /// pair is an error.
    #[arg(long, default_value = crate::weights::DEFAULT)]
    weights: WeightsArg,
    /// Which q drives the solve (see the table in the module docs).
    #[arg(long, value_enum, default_value = "stablehand")]
    method: Method,
    /// The method's name on the motion rows, in the metrics and the Parquet directory
    /// (default: `--method`'s), for two runs of one method in a graph (e.g. two temperatures).
    #[arg(long)]
    name: Option<String>,
    /// ODE steps.
    #[arg(long, default_value_t = 20)]
    steps: usize,
    /// Scale of the start noise ε: 1 draws ε ~ N(0, I) as the paper does; 0 (the default) starts
    /// at q̃ ⊙ ȳ, a deterministic solve that scores lower errors on our synthetic set.
    #[arg(long, default_value_t = 0.0)]
    temperature: f64,
    #[command(flatten)]
    stage: super::output_stage::StageArgs,
    /// Noise seed (per clip: seed + FNV-1a of the clip id, so a clip's noise is the same
    /// whichever worker, shard or restart computes it).
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// The bandwidth `oracle_q` turns the true errors into q with, `WRIST_MM,FINGERS_MM`
    /// (default: the weights' σ, as the quality node uses): e.g. the corpus's own σ = p80(e)/ln 10
    /// that the metrics report gives (`σ (mm)` in its quality section). The trust region's
    /// radius −σ ln q is then the true error whatever σ is.
    #[arg(long, value_delimiter = ',')]
    oracle_sigma: Option<Vec<f64>>,
    /// A fixed per-corpus median q for `median_q`: `LW,LF,RW,RF`.
    #[arg(long, value_delimiter = ',')]
    median_q: Option<Vec<f64>>,
    /// A released DiT checkpoint directory (`save/dit_hot3d/`): solve as the official release
    /// does (inputs `world`, `obs`, `q`; method `stablehand` only; ε ~ N(0, I) seeded with
    /// `--seed` per clip — our generator, not torch's, so the noise differs from PyTorch's).
    #[arg(long)]
    release: Option<PathBuf>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// The per-frame q of `method` for clip `w`, given the network's q̂.
fn method_quality(
    method: Method,
    w: &WorldClip,
    q_hat: &[[f64; 4]],
    sigma: &stablehand_quality::Sigma,
    fixed_median: Option<&[f64]>,
) -> Vec<[f64; 4]> {
    let t = w.frames();
    match method {
        Method::Stablehand => q_hat.to_vec(),
        Method::StandardFm => vec![[0.0; 4]; t],
        Method::ScalarQ => q_hat
            .iter()
            .map(|q| {
                let (l, r) = ((q[0] + q[1]) / 2.0, (q[2] + q[3]) / 2.0);
                [l, l, r, r]
            })
            .collect(),
        Method::BinaryQ => w.detected.iter().map(binary_quality).collect(),
        Method::MedianQ => {
            let m: [f64; 4] = match fixed_median {
                Some(m) => std::array::from_fn(|c| m[c]),
                None => std::array::from_fn(|c| {
                    median(&mut q_hat.iter().map(|q| q[c]).collect::<Vec<_>>())
                }),
            };
            w.detected
                .iter()
                .map(|d| std::array::from_fn(|c| if d[c / 2] { m[c] } else { 0.0 }))
                .collect()
        }
        Method::OracleQ => (0..t)
            .map(|f| {
                let e: [f64; 4] = std::array::from_fn(|c| {
                    let side = if c < 2 { Side::Left } else { Side::Right };
                    let h = side.index();
                    hand_errors(&OpenSkeleton, side, &[], &w.obs[f][h], &w.gt[f][h])
                        .map_or(f64::INFINITY, |e| e[c % 2])
                });
                predicted_quality(&e, &w.detected[f], sigma)
            })
            .collect(),
    }
}

/// One clip's motion from a sampler path: the predicted states, nothing (no weights: the clip
/// ends empty for this method), or why the clip is skipped.
enum Solved {
    Motion(Vec<[Option<HandState>; 2]>),
    Empty,
    Skip(String),
}

/// A clip's quality rows as q per frame, when there is one for every frame.
fn full_quality(
    clip: &str,
    q: Option<&[QualityRow]>,
    frames: usize,
) -> Result<Vec<[f32; 4]>, String> {
    match q.filter(|q| q.len() == frames) {
        Some(q) => Ok(q.iter().map(|r| r.quality).collect()),
        None => Err(format!("clip '{clip}': no quality for every frame")),
    }
}

/// The node's loop, the same for both paths: each clip of `world` with its quality rows (and
/// its `obs` rows where that input is wired) solved by `solve` and sent as `name`'s motion; a
/// clip `solve` cannot take is reported and skipped, an `Err` of `solve` ends the node.
fn serve(
    mut ctx: NodeContext,
    name: &str,
    mut solve: impl FnMut(
        &str,
        &[WorldObservation],
        Option<&[QualityRow]>,
        Option<&[Observation]>,
    ) -> Result<Solved>,
) -> Result<ExitCode> {
    let mut world = ctx.input("world")?;
    let mut q_in = ctx.input("q")?;
    let mut obs = super::convert::optional_input(&mut ctx, "obs")?;
    let mut out = ctx.output("motion")?;
    let mut skipped = Skipped::default();
    while let Some((clip, rows)) = world.next_clip_rows::<WorldObservation>()? {
        let q_rows = q_in.take_clip_rows::<QualityRow>(&clip)?;
        let obs_rows = super::convert::take_observations(&mut obs, &clip)?;
        match solve(&clip, &rows, q_rows.as_deref(), obs_rows.as_deref())? {
            Solved::Motion(pred) => out.send_rows(&motion_rows(&clip, name, &pred))?,
            Solved::Empty => {}
            Solved::Skip(e) => {
                skipped.report(ctx.id(), e);
                continue;
            }
        }
        out.end_clip(&clip)?;
    }
    out.end()?;
    Ok(skipped.exit(ctx.id()))
}

/// The release path: one whole-clip pass of the released DiT per clip (`release::clip`).
fn run_release(a: &Args, dir: &std::path::Path, ctx: NodeContext) -> Result<ExitCode> {
    if a.method != Method::Stablehand {
        bail!(
            "--release runs the released method only; --method {} needs project weights",
            a.method.name()
        );
    }
    if a.steps == 0 {
        bail!("--steps must be at least 1");
    }
    anyhow::ensure!(
        ctx.input_names().iter().any(|n| n == "obs"),
        "{}: --release reads the `obs` input (the camera-frame proposals)",
        ctx.id()
    );
    let opts = crate::release::LoadOptions::sampler(a.steps);
    let model = crate::release::load_model(dir, &opts, &Device::Cpu)?;
    let release = model.release();
    let name = a.name.as_deref().unwrap_or(a.method.name());
    serve(ctx, name, |clip, rows, q, obs| {
        let result = release_clip(clip, obs.unwrap_or_default(), rows).and_then(|c| {
            let q = full_quality(clip, q, rows.len())?;
            // torch.manual_seed(seed) before every clip, as the release does.
            let mut rng = stablehand_rng::Rng::new(a.seed);
            let noise: Vec<f32> = (0..STATE_DIM * rows.len())
                .map(|_| rng.normal() as f32)
                .collect();
            release
                .run(&c, Some(&q), &noise)
                .map_err(|e| format!("clip '{clip}': {e}"))
        });
        Ok(match result {
            Ok(o) => Solved::Motion(o.states.into_iter().map(|s| s.map(Some)).collect()),
            Err(e) => Solved::Skip(e),
        })
    })
}

/// Before the graph starts: the weights are there (the release path checks its own).
pub fn preflight(a: &Args) -> Result<()> {
    if a.release.is_none() {
        a.weights.checked()?;
    }
    Ok(())
}

pub fn run(a: Args) -> Result<ExitCode> {
    let ctx = NodeContext::from_env()?;
    if let Some(dir) = &a.release {
        return run_release(&a, dir, ctx);
    }
    a.stage.check()?;
    if a.median_q.as_ref().is_some_and(|m| m.len() != 4) {
        bail!("--median-q takes four values LW,LF,RW,RF");
    }
    let oracle_sigma = match a.oracle_sigma.as_deref() {
        None => None,
        Some(&[w, f]) if w > 0.0 && f > 0.0 => Some(stablehand_quality::Sigma {
            wrist_mm: w,
            fingers_mm: f,
        }),
        Some(v) => bail!("--oracle-sigma takes two bandwidths > 0, WRIST_MM,FINGERS_MM; got {v:?}"),
    };
    let trained = a.weights.open(ctx.id())?;
    let name = a
        .name
        .clone()
        .unwrap_or_else(|| a.method.name().to_string());
    serve(ctx, &name, |clip, rows, q_rows, _| {
        let w = match world_clip_of_world_rows(clip, rows) {
            Ok(w) => w,
            Err(e) => return Ok(Solved::Skip(e)),
        };
        let Some(t) = &trained else {
            // Nothing to solve with; the clip ends empty for this method.
            return Ok(Solved::Empty);
        };
        let q_hat: Vec<[f64; 4]> = match full_quality(clip, q_rows, w.frames()) {
            Ok(q) => q.iter().map(|q| q.map(f64::from)).collect(),
            Err(e) => return Ok(Solved::Skip(e)),
        };
        let sigma = oracle_sigma.unwrap_or(t.sigma);
        let q = method_quality(a.method, &w, &q_hat, &sigma, a.median_q.as_deref());
        // The ablations keep the paper's sampler unless asked: their own q on every frame
        // (binary stays binary), no trust region, no smoothing.
        let on = a
            .stage
            .output_stage
            .unwrap_or(a.method == Method::Stablehand);
        let p = Pipeline {
            stage: a.stage.stage(on, rows),
            sigma,
            ..t.pipeline(a.steps, a.temperature)
        };
        let seed = a
            .seed
            .wrapping_add(stablehand_graph::shard::fnv1a(clip.as_bytes()));
        let states = p.solve(&w, &q, seed)?;
        Ok(Solved::Motion(crate::eval::from_states(&states)))
    })
}
