# Your upstream hand estimator in Python (graph/examples/python_estimator.py, on the node SDK
# graph/python: `pip install ./graph/python`, or PYTHONPATH as below) as the graph's source: it
# publishes 21-keypoint hand landmarks, the built-in `fit` node fits the open skeleton to them,
# and the rest is the inference graph unchanged — world frame, quality network, sampler, the
# SLAM-projection baseline beside it, the Parquet motion dataset. The Python node sits on its
# own host entry, so its edge is Zenoh (loopback endpoints); the rest talk iceoryx2.
#   stablehand run graph/examples/python-estimator.yaml --set LANDMARKS=DIR --set OUT=out/estimator
graph: python-estimator
hosts:
  main: { zenoh: "tcp/127.0.0.1:${MAIN_PORT:-7500}" }
  py: { zenoh: "tcp/127.0.0.1:${PY_PORT:-7505}" }
nodes:
  - id: estimator
    exec: python3
    args: ["${EXAMPLES:-${GRAPH_DIR:-graph/examples}}/python_estimator.py", "${LANDMARKS}"]
    env: { PYTHONPATH: "${SDK:-${GRAPH_DIR:-graph/examples}/../python}" }
    host: py
    outputs:
      landmarks: { schema: landmarks, max_bytes: 1MiB }
  - id: fit
    kind: fit
    host: main
    inputs:
      landmarks: { from: estimator/landmarks, queue: 8 }
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    host: main
    inputs:
      obs: fit/obs
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: quality
    kind: quality
    host: main
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: world/world
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    host: main
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "stablehand", "--steps", "${STEPS:-20}"]
    inputs:
      world: world/world
      q: quality/q
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: slam
    kind: baseline
    host: main
    args: ["--fill", "interp"]
    inputs:
      world: world/world
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: parquet
    kind: parquet
    host: main
    args: ["--out", "${OUT:-out/estimator}/dataset"]
    inputs:
      world: world/world
      q: quality/q
      stablehand: sampler/motion
      slam_projection_interp: slam/motion
