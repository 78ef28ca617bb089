# The inference pipeline split across two machines: capture (ingest, world, baseline, metrics,
# Parquet) and gpu (quality network, sampler). Edges inside a host are iceoryx2 shared memory;
# edges between hosts are Zenoh with explicit endpoints (no scouting). Start one launcher per
# machine, each with the addresses of both:
#   capture$ stablehand run graph/two-hosts.yaml --host capture --set CAPTURE=10.0.0.2 --set GPU=10.0.0.3
#   gpu$     stablehand run graph/two-hosts.yaml --host gpu     --set CAPTURE=10.0.0.2 --set GPU=10.0.0.3
# (the n-th node of a host that publishes across hosts listens on the host's port + n).
# A node that fails starts both hosts' nodes again (every clip once); run a killed launcher
# again with the same command to resume.
# To require Zenoh authentication on the link, add (secrets stay in files, one user per host):
#   auth: { user: capture, password_file: /etc/stablehand/zenoh.pw, dictionary_file: /etc/stablehand/zenoh-users }
# and, to keep the graph's keys to its own users when the dictionary lists more, `users: [capture, gpu]`.
# For TLS on the link, write the endpoints as "tls/…" and add (certificates naming both addresses):
#   tls: { ca: /etc/stablehand/ca.pem, certificate: /etc/stablehand/node.pem, key: /etc/stablehand/node.key, mutual: true }
graph: two-hosts
hosts:
  capture: { zenoh: "tcp/${CAPTURE:-127.0.0.1}:${CAPTURE_PORT:-7447}" }
  gpu: { zenoh: "tcp/${GPU:-127.0.0.1}:${GPU_PORT:-7457}" }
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
    host: gpu
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: { from: world/world, queue: 4 }
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    host: gpu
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
    args: ["--out", "${OUT:-out/two-hosts}", "--note", "Synthetic evaluation set (stablehand synth); not a benchmark result."]
    inputs:
      world: { from: world/world, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
  - id: parquet
    kind: parquet
    host: capture
    args: ["--out", "${OUT:-out/two-hosts}/dataset"]
    inputs:
      world: { from: world/world, queue: 8 }
      q: { from: quality/q, queue: 8 }
      stablehand: { from: sampler/motion, queue: 8 }
      slam_projection: { from: slam/motion, queue: 8 }
