# The inference pipeline over a fleet: ingest, the world frame, the baseline and the writers on
# one host (capture); the quality network and the sampler on a replica set of two others (gpu1,
# gpu2). Each clip of world/world goes to one live replica (at most two in flight each, the least
# loaded first); a replica that dies has its unfinished clips finished by the other, one that
# starts late begins taking clips when it is up; the writers get every clip once. Start one
# launcher per host, each with every address:
#   capture$ stablehand run graph/fleet.yaml --host capture --set CAPTURE=10.0.0.2 --set GPU1=10.0.0.3 --set GPU2=10.0.0.4
#   gpu1$    stablehand run graph/fleet.yaml --host gpu1    --set CAPTURE=10.0.0.2 --set GPU1=10.0.0.3 --set GPU2=10.0.0.4
#   gpu2$    stablehand run graph/fleet.yaml --host gpu2    --set CAPTURE=10.0.0.2 --set GPU1=10.0.0.3 --set GPU2=10.0.0.4
# More workers: add hosts to `workers` (and their launchers). See graph/README.md, "Replica sets".
graph: fleet
hosts:
  capture: { zenoh: "tcp/${CAPTURE:-127.0.0.1}:${CAPTURE_PORT:-7447}" }
  gpu1: { zenoh: "tcp/${GPU1:-127.0.0.1}:${GPU1_PORT:-7457}" }
  gpu2: { zenoh: "tcp/${GPU2:-127.0.0.1}:${GPU2_PORT:-7467}" }
  workers: { replicas: [gpu1, gpu2] }
nodes:
  - id: ingest
    kind: ingest
    host: capture
    args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-7}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    host: capture
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: quality
    kind: quality
    host: workers
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    host: workers
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "stablehand", "--steps", "${STEPS:-20}", "--temperature", "${TEMPERATURE:-0}"]
    inputs:
      world: { from: world/world, queue: 4 }
      q: { from: quality/q, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: slam
    kind: baseline
    host: capture
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: metrics
    kind: metrics
    host: capture
    args: ["--out", "${OUT:-out/fleet}", "--note", "Synthetic evaluation set (stablehand synth); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
  - id: parquet
    kind: parquet
    host: capture
    args: ["--out", "${OUT:-out/fleet}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
