# Calibrating a trained pair's wrist bandwidth σ_W on clips in the release cache layout with
# ground truth (your own held-out clips, never the evaluation set): as graph/calibrate.yaml, on
# `ingest --release`. The calibrate node solves every clip at multiples of the paper's σ̂_W
# (eq. deploy_sigma), picks the smallest σ_W within TOLERANCE of the lowest W-MPJPE — under the
# `release` protocol, the one release-layout evaluations (graph/realdev.yaml) are judged by — and writes
# calibration.json beside the weights, which the quality and sampler nodes then use.
#   stablehand run graph/calibrate-release.yaml --set DEV=HELD_OUT_DIR --set WEIGHTS=out/weights-own [--set GRAVITY=0,-1,0]
# `stablehand realdev loo` runs it on a fresh noise draw of each fold's six training takes.
graph: calibrate-release
nodes:
  - id: ingest
    kind: ingest
    args: ["--release", "${DEV}", "--camera", "${DEV}/camera"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-0,0,-1}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
  - id: calibrate
    kind: calibrate
    args: ["--weights", "${WEIGHTS}", "--scales", "${SCALES:-1,2,4,8,16,32}",
           "--steps", "${STEPS:-20}", "--tolerance", "${TOLERANCE:-0.01}",
           "--protocol", "${PROTOCOL:-release}"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
