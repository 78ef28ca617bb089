# The same recording of a synthetic corpus, for tests/realdev/predictability.py's FIT: how far
# a reader of the cues fitted on a training family ranks a development set's errors.
#   stablehand run tests/realdev/record-synth.yaml --set OUT=out/rec/family.mcap
#     [--set CLIPS=160 --set SEED=500 --set DIFFICULTY=family]
graph: record-synth
nodes:
  - id: ingest
    kind: ingest
    args: ["--synth", "${CLIPS:-160}", "--seed", "${SEED:-500}", "--difficulty", "${DIFFICULTY:-family}"]
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    inputs:
      obs: { from: ingest/obs, queue: 4 }
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
record: { path: "${OUT:-out/rec/family.mcap}", topics: [ingest/obs, world/world] }
