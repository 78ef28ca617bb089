# The quality network alone on the real-motion development set: ρ(q̂, q) per channel, the
# deciles of predicted error and the calibration figures (the metrics node's quality section),
# in about a second per set, for comparing quality networks without running the samplers. SLAM
# projection is the one method scored beside it. Never train on the set.
#   stablehand realdev build --out out/realdev [--model b --seed S]
#   stablehand run graph/realdev-quality.yaml [--set DEV=out/realdev --set OUT=out/realdev/quality
#     --set WEIGHTS=DIR --set GRAVITY=0,-1,0 (model b)]
graph: realdev-quality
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
  - id: slam_interp
    kind: baseline
    args: ["--fill", "interp"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/realdev/quality}", "--note", "The quality network on the real-motion development set (ManipNet mocap on an Aria head trajectory, our estimator-noise model); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      obs: { from: ingest/obs, queue: 4 }
      slam_projection_interp: { from: slam_interp/motion, queue: 8 }
