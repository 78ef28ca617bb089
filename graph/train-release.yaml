# Train both networks on your own data in the release cache layout (`clips_gt/` ground truth,
# `wilor/` the estimator's proposals, `camera/` the estimated cameras: ../shared/specs/datasets.md
# §3; `stablehand realdev build` writes it from mocap), each clip in its canonical gravity-aligned
# frame (GRAVITY: the source world's gravity, z-up `0,0,-1` by default). The weights then run in
# any graph whose world node canonicalises alike (graph/realdev.yaml does). The training node
# checkpoints as it goes: the same command resumes a stopped run.
#   stablehand run graph/train-release.yaml --set DATA=DIR --set OUT=out/weights-own
# A quality network that reads the evidence (camera-frame observation, cues, the estimator's
# confidence; docs/results.md, "The quality network on real motion") trains with
#   --set QN_INPUTS=evidence --set QN_AUGMENT=0 --set QN_STEPS=2000
# The denoiser trains from the sampler's own start on the finger channels (the observation where
# q̂ trusts it, not the clean motion) and the paper's on the wrists: DIT_START=fingers, the
# default here since it beat the paper's start on PA over the seven leave-one-take-out folds,
# level on W and WA (docs/results.md); --set DIT_START=clean is the paper's path, observation the
# sampler's on all.
graph: train-release
nodes:
  - id: ingest
    kind: ingest
    args: ["--release", "${DATA}", "--camera", "${DATA}/camera"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-0,0,-1}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
  - id: train
    kind: train
    args: ["--out", "${OUT:-out/weights}", "--preset", "${PRESET:-small}",
           "--qn-steps", "${QN_STEPS:-400}", "--dit-steps", "${DIT_STEPS:-2500}",
           "--batch", "${BATCH:-8}", "--window", "${WINDOW:-64}", "--lr", "${LR:-1e-3}",
           "--warmup", "${WARMUP:-100}", "--qn-inputs", "${QN_INPUTS:-paper}",
           "--qn-augment", "${QN_AUGMENT:-1}", "--dit-start", "${DIT_START:-fingers}",
           "--dit-augment", "${DIT_AUGMENT:-1}",
           "--checkpoint-every", "250"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
