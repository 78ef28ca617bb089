# The recording tests/realdev/predictability.py reads: a development set's observations and world
# stream (ingest → world → MCAP), no network run.
#   stablehand run tests/realdev/record.yaml --set DEV=out/realdev --set OUT=out/rec/a0.mcap
#     [--set GRAVITY=0,-1,0 (model b)]
graph: record-realdev
nodes:
  - id: ingest
    kind: ingest
    args: ["--release", "${DEV:-out/realdev}", "--camera", "${DEV:-out/realdev}/camera"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    args: ["--gravity", "${GRAVITY:-0,0,-1}"]
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
record: { path: "${OUT:-out/rec/dev.mcap}", topics: [ingest/obs, world/world] }
