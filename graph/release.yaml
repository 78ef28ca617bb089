# The authors' released checkpoints on the official caches, end to end: release caches
# (clips_gt + WiLoR proposals + estimated camera + depth signal + visual and scene features) →
# canonical frame → released quality network → released DiT (one whole-clip pass per clip, 20
# Euler steps from t_start) beside the SLAM-projection baselines → metrics (every protocol;
# the `release` one is the authors') and the Parquet motion dataset.
#   stablehand run graph/release.yaml --set DATA=data/hot3d --set CKPT=save/dit_hot3d \
#       [--set QN=save/qn/model.pt --set GRAVITY=0,-1,0 --set SIGMA=auto --set OUT=out/release]
# Cache directories default to the release layout under DATA (each checkpoint's args.json names
# them: wilor_dir, da3_train_dir, depth_signal_dir, visual_feat_dir, scene_feat_dir). σ defaults to
# the checkpoint's benchmark (gravity_canonical); ARCTIC also needs GRAVITY=0,0,-1. Joints are scored with the open skeleton (MANO is not shipped).
graph: release
nodes:
  - id: ingest
    kind: ingest
    args: ["--release", "${DATA}", "--wilor", "${WILOR:-${DATA}/wilor}",
           "--camera", "${CAMERA:-${DATA}/vggt_cam}", "--depth", "${DEPTH:-${DATA}/depth_signal}",
           "--visual", "${VISUAL:-${DATA}/visual}", "--scene", "${SCENE:-${DATA}/scene}"]
    outputs:
      obs: { schema: observations, max_bytes: 16MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-0,-1,0}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 16MiB }
  - id: quality
    kind: quality
    args: ["--release", "${CKPT}", "--release-qn", "${QN:-${CKPT}/../qn/model.pt}", "--sigma", "${SIGMA:-auto}"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    args: ["--release", "${CKPT}", "--steps", "${STEPS:-20}", "--seed", "${SEED:-42}"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
      q: { from: quality/q, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # The no-learning pipeline (the interpolated observation through the output stage, no
  # network): the row the method has to beat.
  - id: no_learning
    kind: baseline
    args: ["--output-stage", "true"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: slam
    kind: baseline
    args: ["--fill", "interp"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/release}", "--note", "Released checkpoints on the release caches; joints from the open skeleton, not MANO."]
    inputs:
      world: { from: world/world, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
      slam_projection_interp: { from: slam/motion, queue: 8 }
  - id: parquet
    kind: parquet
    args: ["--out", "${OUT:-out/release}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection_interp: { from: slam/motion, queue: 8 }
