# The default inference pipeline: synthetic clips → world frame → quality network → quality-aware
# flow-matching sampler, with the SLAM-projection baseline beside it → metrics, the Parquet
# motion dataset and an MCAP recording. Every node is its own process; every edge is iceoryx2
# shared memory.
#   stablehand run graph/infer.yaml [--set CLIPS=24 --set OUT=out/demo --set WEIGHTS=DIR]
graph: infer
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-7}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: quality
    kind: quality
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: { from: world/world, queue: 4, schema: world_observations }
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
  - id: slam
    kind: baseline
    args: ["--fill", "hold"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/demo}", "--note", "Synthetic evaluation set (stablehand synth); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      obs: { from: ingest/obs, queue: 4 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
  - id: parquet
    kind: parquet
    args: ["--out", "${OUT:-out/demo}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
# An MCAP recording of the run: Arrow channels for these streams, Foxglove pose channels for
# the motion; `stablehand node ingest --mcap FILE` replays its observations.
record: { path: "${OUT:-out/demo}/run.mcap", topics: [ingest/obs, quality/q, sampler/motion, slam/motion] }
