//! Where a corpus comes from: the source flags that `ingest` reads clips from and `dataset
//! status` counts clips of, one set for both so that they always agree (a flattened clap group;
//! exactly one source is given).

use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone, Debug)]
pub struct Corpus {
    /// A directory of clip files (`*.npz`, as written by `stablehand synth`), or an
    /// object-store prefix of them (`s3://bucket/corpus`; credentials from the environment).
    #[arg(long, group = "source", value_name = "DIR|URL")]
    pub clips: Option<PathBuf>,
    /// This many clips of the synthetic corpus (with `--seed`).
    #[arg(long, group = "source")]
    pub synth: Option<usize>,
    /// A release data directory or object-store prefix: `<DIR>/clips_gt/<clip>.npz` (GT and
    /// camera), proposals from `<DIR>/wilor/<clip>.npz` (or `--wilor`) where present.
    #[arg(long, group = "source", value_name = "DIR|URL")]
    pub release: Option<PathBuf>,
    /// Hand landmarks from any upstream estimator: `*.json` files (or one file), 21
    /// camera-frame 3D keypoints per detected hand with handedness and score
    /// (`stablehand_data::landmarks` documents the layout), fitted with the open skeleton.
    #[arg(long, group = "source")]
    pub landmarks: Option<PathBuf>,
    /// Two-hand optical mocap: one take per subdirectory, `leftHand.bvh[.gz]` +
    /// `rightHand.bvh[.gz]` (the ManipNet layout), fitted per frame with the open skeleton (the
    /// fit's residual is reported per take). Ground truth only: no hand is detected.
    #[arg(long, group = "source")]
    pub bvh: Option<PathBuf>,
    /// Raw ARCTIC sequences: `*.mano.npy` (with `*.egocam.dist.npy` beside each) under DIR.
    #[arg(long, group = "source")]
    pub arctic: Option<PathBuf>,
    /// HOT3D-Clips shards: the `*.tar` files in DIR.
    #[arg(long, group = "source")]
    pub hot3d: Option<PathBuf>,
    /// Project Aria MPS output: one recording's folder (`hand_tracking/`, `slam/`), or a
    /// directory of such folders, one clip each (`stablehand_data::aria` says what is read). Its
    /// world is z-up: run the world node with `--gravity 0,0,-1`.
    #[arg(long, group = "source")]
    pub aria: Option<PathBuf>,
    /// The observations of an MCAP recording (`record:` in a graph file), replayed.
    #[arg(long, group = "source")]
    pub mcap: Option<PathBuf>,
    /// The recorded topic of `--mcap`.
    #[arg(long, default_value = "ingest/obs", requires = "mcap")]
    pub topic: String,
    /// Seed of the synthetic corpus.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

impl Corpus {
    /// The source's path, if it has one, with its flag.
    pub fn path(&self) -> Option<(&'static str, &Path)> {
        [
            ("--clips", &self.clips),
            ("--release", &self.release),
            ("--landmarks", &self.landmarks),
            ("--bvh", &self.bvh),
            ("--arctic", &self.arctic),
            ("--hot3d", &self.hot3d),
            ("--aria", &self.aria),
            ("--mcap", &self.mcap),
        ]
        .into_iter()
        .find_map(|(flag, p)| p.as_deref().map(|p| (flag, p)))
    }

    /// The source as given on the command line, e.g. `--hot3d DIR` or `--synth 24`.
    pub fn describe(&self) -> String {
        match (self.synth, self.path()) {
            (Some(n), _) => format!("--synth {n}"),
            (None, Some((flag, p))) => format!("{flag} {}", p.display()),
            (None, None) => "the source".into(),
        }
    }
}
