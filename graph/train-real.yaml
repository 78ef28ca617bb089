# The real-motion recipe (an experiment, not the embedded default): graph/train.yaml on a corpus
# of real-like estimators (`--difficulty real`: per-run depth re-locks, finger under-articulation,
# loose confidence, knobs randomised per clip), each clip in its canonical gravity-aligned frame
# (the synthetic world is z-up), so the weights do not depend on the world's convention. Use the
# result with a graph whose world node canonicalises too (graph/realdev.yaml does). 34 min on 2
# cores (QN 33 s, DiT 34 min; 2026-12-22); measured results in the README ("Results on real
# motion").
#   stablehand run graph/train-real.yaml --set OUT=out/weights-real
#   stablehand run graph/calibrate.yaml --set WEIGHTS=out/weights-real --set DIFFICULTY=real \
#     --set GRAVITY=0,0,-1                    (σ_W on held-out synthetic clips, never on real ones)
graph: train-real
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-256}", "--seed", "${SEED:-100}", "--difficulty", "${DIFFICULTY:-real}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "0,0,-1"]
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
