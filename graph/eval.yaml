# The paper's comparison (Tables 1 and 3) on one evaluation set: the method, the SLAM-projection
# baselines (gaps held / interpolated), and the ablations of the quality signal — standard flow
# matching (q̃ ≡ 0), one scalar q per hand, the binary detection mask as q, a constant median q,
# and the oracle q from GT errors. Each is its own sampler process on the same streams; the
# metrics node writes one table (report.md) and metrics.json.
#   stablehand run graph/eval.yaml --set WEIGHTS=out/weights [--set CLIPS=24 --set OUT=out/eval]
graph: eval
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-8}", "--seed", "${SEED:-7}"]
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
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  # One sampler per method: `each:` makes a node per item, `{each}` replaced in its id and args.
  - id: "{each}"
    each: [stablehand, standard_fm, scalar_q, binary_q, median_q, oracle_q]
    kind: sampler
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "{each}", "--steps", "${STEPS:-20}", "--temperature", "${TEMPERATURE:-0}"]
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
  - id: slam_interp
    kind: baseline
    args: ["--fill", "interp"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/eval}", "--note", "Synthetic evaluation set (stablehand synth); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      obs: { from: ingest/obs, queue: 4 }
      no_learning: { from: no_learning/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
      slam_projection_interp: { from: slam_interp/motion, queue: 8 }
      stablehand: { from: stablehand/motion, queue: 8 }
      standard_fm: { from: standard_fm/motion, queue: 8 }
      scalar_q: { from: scalar_q/motion, queue: 8 }
      binary_q: { from: binary_q/motion, queue: 8 }
      median_q: { from: median_q/motion, queue: 8 }
      oracle_q: { from: oracle_q/motion, queue: 8 }
