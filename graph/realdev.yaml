# The real-motion development evaluation: real two-hand mocap on a real egocentric head
# trajectory, observed through an estimator-noise model (`stablehand realdev build`, whose
# builder states the model), read back through the release-cache ingest. The method (embedded
# default or WEIGHTS) beside the SLAM-projection baselines; every protocol in metrics.json, the
# `release` one is the issue's yardstick. A development set from CC BY-NC material: never train
# on it, never commit what it writes.
#   stablehand realdev build --out out/realdev
#   stablehand run graph/realdev.yaml [--set DEV=out/realdev --set OUT=out/realdev/eval --set WEIGHTS=DIR]
# The second, frozen observation model (`realdev build --model b`) is y-up: add --set GRAVITY=0,-1,0.
graph: realdev
nodes:
  - id: ingest
    kind: ingest
    args: ["--release", "${DEV:-out/realdev}", "--camera", "${DEV:-out/realdev}/camera"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-0,0,-1}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
  - id: quality
    kind: quality
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "stablehand", "--steps", "${STEPS:-20}",
           "--temperature", "${TEMPERATURE:-0}"]
    inputs:
      world: { from: world/world, queue: 4 }
      q: { from: quality/q, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # The no-learning pipeline: the interpolated observation through the sampler's output stage
  # (swaps undone, gaps bridged in the walking body's frame, depth prior, smoother), no network:
  # the row the method has to beat, first after it in the report.
  - id: no_learning
    kind: baseline
    args: ["--output-stage", "true"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # The same sampler trusting every detected observation (q ≡ 1 where a hand is seen) through
  # the same output stage: what the learned quality has to add to.
  - id: trust_all
    kind: sampler
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "median_q", "--median-q", "1,1,1,1",
           "--output-stage", "true", "--name", "trust_all", "--steps", "${STEPS:-20}"]
    inputs:
      world: { from: world/world, queue: 4 }
      q: { from: quality/q, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: slam
    kind: baseline
    args: ["--fill", "hold"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: slam_interp
    kind: baseline
    args: ["--fill", "interp"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # Ablation: the baseline through the sampler's output smoother alone (no prior, no quality).
  - id: slam_interp_smoothed
    kind: baseline
    args: ["--fill", "interp", "--smooth-hz", "2", "--method", "slam_projection_interp_smoothed"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # Ablation: gaps interpolated in the camera frame (a missing hand moves on with the head).
  - id: slam_interp_camera
    kind: baseline
    args: ["--fill", "interp", "--carry", "camera", "--method", "slam_projection_interp_camera"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # Ablation: gaps interpolated in the frame of the camera centre's translation, without the
  # prior, the trust region or the smoother.
  - id: slam_interp_translation
    kind: baseline
    args: ["--fill", "interp", "--carry", "translation", "--method", "slam_projection_interp_translation"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  # Ablation: the same in the walking body's frame (`world::walking_body`, the sampler's default
  # gap frame).
  - id: slam_interp_walk
    kind: baseline
    args: ["--fill", "interp", "--carry", "walk", "--method", "slam_projection_interp_walk"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/realdev/eval}", "--note", "Real-motion development set (ManipNet mocap on an Aria head trajectory, our estimator-noise model); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      obs: { from: ingest/obs, queue: 4 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
      trust_all: { from: trust_all/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
      slam_projection_interp: { from: slam_interp/motion, queue: 8 }
      slam_projection_interp_smoothed: { from: slam_interp_smoothed/motion, queue: 8 }
      slam_projection_interp_camera: { from: slam_interp_camera/motion, queue: 8 }
      slam_projection_interp_translation: { from: slam_interp_translation/motion, queue: 8 }
      slam_projection_interp_walk: { from: slam_interp_walk/motion, queue: 8 }
