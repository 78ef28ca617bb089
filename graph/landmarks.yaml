# Your upstream estimator's hand landmarks (JSON files: per frame, per detected hand, 21
# camera-frame 3D keypoints with handedness and score; the layout is in data/README.md) through the
# inference graph: the open skeleton fitted per hand track, world frame, quality network, the
# sampler and the no-learning pipeline beside it, the Parquet motion dataset, and the report —
# what the run produced per method when the takes carry no ground truth.
#   stablehand run graph/landmarks.yaml --set LANDMARKS=DIR --set OUT=out/landmarks
#   stablehand dataset status out/landmarks/dataset --landmarks DIR
graph: landmarks
nodes:
  - id: ingest
    kind: ingest
    args: ["--landmarks", "${LANDMARKS}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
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
    args: ["--out", "${OUT:-out/landmarks}", "--note", "Your own landmarks (${LANDMARKS})."]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
  - id: parquet
    kind: parquet
    args: ["--out", "${OUT:-out/landmarks}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      no_learning: { from: no_learning/motion, queue: 8 }
