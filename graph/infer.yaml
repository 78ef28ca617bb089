# The default inference pipeline (nodes land with the pipeline issue; `stablehand graph check`
# validates this file today). Run: stablehand run graph/infer.yaml --set CLIPS=data/eval
graph: infer
nodes:
  - id: ingest
    kind: ingest
    args: ["--clips", "${CLIPS}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB, history: 1 }
      control: { schema: control, max_bytes: 4KiB }
  - id: world
    kind: world
    inputs:
      obs: { from: ingest/obs, queue: 4, policy: lossless }
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: quality
    kind: quality
    inputs:
      world: { from: world/world, queue: 4, policy: lossless, schema: world_observations }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    inputs:
      world: { from: world/world, queue: 4, policy: lossless }
      q: { from: quality/q, queue: 4, policy: lossless }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    inputs:
      motion: sampler/motion
      world: world/world
    outputs:
      rows: { schema: metrics, max_bytes: 64KiB }
  - id: parquet
    kind: parquet
    inputs:
      motion: { from: sampler/motion, queue: 16, policy: lossless }
      q: { from: quality/q, queue: 16, policy: lossless }
record: { path: "out/demo/run.mcap", topics: [ingest/obs, quality/q, sampler/motion] }
