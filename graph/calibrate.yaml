# Calibrating a trained pair's deployment bandwidth σ_W (q̂ = exp(−ê/σ)) on clips with ground
# truth that are not the evaluation set: the calibrate node solves every clip at multiples of the
# paper's σ̂_W (eq. deploy_sigma), picks the lowest W-MPJPE (the paper's selection rule for σ) and
# writes calibration.json beside the weights. The embedded default was calibrated with:
#   stablehand run graph/calibrate.yaml --set WEIGHTS=data/weights/small   (seed 8, 24 clips)
graph: calibrate
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-24}", "--seed", "${SEED:-8}", "--difficulty", "${DIFFICULTY:-medium}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-none}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 2MiB }
  - id: calibrate
    kind: calibrate
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--scales", "${SCALES:-1,1.5,2,3,4,6,8}",
           "--steps", "${STEPS:-20}", "--tolerance", "${TOLERANCE:-0.01}"]
    inputs:
      world: { from: world/world, queue: 4 }
      obs: { from: ingest/obs, queue: 4 }
