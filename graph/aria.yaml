# A Project Aria recording's Machine Perception Services output (MPS: hand tracking, the
# closed-loop trajectory and the online calibration; data/src/aria.rs says what is read) through
# the inference graph: the landmarks in the RGB camera's frame fitted with the open skeleton, the
# world frame (Aria's world is z-up), quality network, the sampler and the no-learning pipeline
# beside it, the Parquet motion dataset, and the report of what the run produced. ARIA is one
# recording's MPS folder (hand_tracking/, slam/) or a directory of them, one clip each.
#   stablehand run graph/aria.yaml --set ARIA=DIR --set OUT=out/aria
#   stablehand dataset status out/aria/dataset --aria DIR
graph: aria
nodes:
  - id: ingest
    kind: ingest
    args: ["--aria", "${ARIA}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "0,0,-1"]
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
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "stablehand", "--steps", "${STEPS:-20}"]
    inputs:
      world: { from: world/world, queue: 4 }
      q: { from: quality/q, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: no_learning
    kind: baseline
    args: ["--output-stage", "true"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    args: ["--out", "${OUT:-out/aria}", "--note", "Project Aria MPS hand tracking (${ARIA})."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
  - id: parquet
    kind: parquet
    args: ["--out", "${OUT:-out/aria}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
