# Training from the streams: a synthetic corpus → world frame → the train node, which fits the
# quality network, then the denoiser on the frozen network's q̂ (paper order), with checkpoints
# and --resume. The CPU-sized defaults below are what produced the numbers in the README.
#   stablehand run graph/train.yaml --set OUT=out/weights [--set CLIPS=96 --set DIT_STEPS=3000]
# FINGER_WANDER (radians) and DIGIT_WANDER (of a full grip; `synth --help`) give the corpus's
# fingers their own motion (0: grips only); DIFFICULTY the corpus's preset (`synth --help`).
graph: train
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-96}", "--seed", "${SEED:-100}",
           "--difficulty", "${DIFFICULTY:-medium}",
           "--finger-wander", "${FINGER_WANDER:-0}", "--digit-wander", "${DIGIT_WANDER:-0}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: train
    kind: train
    args: ["--out", "${OUT:-out/weights}", "--preset", "${PRESET:-small}",
           "--qn-steps", "${QN_STEPS:-400}", "--dit-steps", "${DIT_STEPS:-3000}",
           "--batch", "${BATCH:-8}", "--window", "${WINDOW:-64}", "--lr", "${LR:-1e-3}",
           "--warmup", "${WARMUP:-100}", "--dit-start", "${DIT_START:-clean}",
           "--dit-augment", "${DIT_AUGMENT:-1}",
           "--checkpoint-every", "250"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
