# An external node written in Python on the node SDK (graph/examples/python_quality.py, 20 lines;
# the SDK is graph/python: `pip install ./graph/python`, or PYTHONPATH as below) replacing the quality network: it reads world observations and publishes the quality stream,
# which the built-in Parquet writer stores. The Python node sits on its own host entry, so its
# edges are Zenoh (explicit loopback endpoints); the rest talk iceoryx2.
#   stablehand run graph/examples/python-quality.yaml --set OUT=out/python-quality
graph: python-quality
hosts:
  main: { zenoh: "tcp/127.0.0.1:${MAIN_PORT:-7490}" }
  py: { zenoh: "tcp/127.0.0.1:${PY_PORT:-7495}" }
nodes:
  - id: ingest
    kind: ingest
    host: main
    args: ["--synth", "${CLIPS:-4}", "--seed", "${SEED:-7}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    host: main
    inputs:
      obs: ingest/obs
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: pyquality
    exec: python3
    args: ["${EXAMPLES:-${GRAPH_DIR:-graph/examples}}/python_quality.py"]
    env: { PYTHONPATH: "${SDK:-${GRAPH_DIR:-graph/examples}/../python}" }
    host: py
    inputs:
      world: { from: world/world, queue: 8 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: slam
    kind: baseline
    host: main
    inputs:
      world: world/world
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: parquet
    kind: parquet
    host: main
    args: ["--out", "${OUT:-out/python-quality}"]
    inputs:
      world: world/world
      q: { from: pyquality/q, queue: 8 }
      slam_projection: slam/motion
