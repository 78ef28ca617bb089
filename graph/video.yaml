# Your own egocentric video through a real upstream estimator: MediaPipe Hands in a Python node
# (nodes/python/video_hands.py, on the node SDK graph/python) finds and lifts the hands of every
# frame, the built-in `fit` fits the open skeleton, and the rest is the inference graph: world
# frame, quality network, the sampler, the no-learning pipeline beside it, the Parquet motion
# dataset, the report (no ground truth: what the run produced, per method) and a Rerun recording
# per clip (nodes/python/rerun_sink.py: the video, the 2D landmarks, both hands' 3D joints per
# method, the camera, the quality). VIDEO is a video file or a directory of them (one clip each).
# A camera track is read from `<video stem>.camera.json` beside a video (or CAMERA=FILE for a single
# video); without one the camera is the world (the log says which). For a Project Aria recording with MPS output, write it with
#   stablehand aria camera-track MPS_DIR --timestamps FRAME_TIMES --out clip.camera.json
# and run with --set GRAVITY=0,0,-1 (Aria's world is z-up). MediaPipe needs an environment of its own (it pins numpy < 2):
#   python3 -m venv ~/.venvs/stablehand-video
#   ~/.venvs/stablehand-video/bin/pip install -r nodes/python/requirements-video.txt
#   stablehand run graph/video.yaml --set VIDEO=clip.mp4 --set PYTHON=~/.venvs/stablehand-video/bin/python
#     [--set FOV_DEG=100] [--set OUT=out/video]
graph: video
hosts:
  main: { zenoh: "tcp/127.0.0.1:${MAIN_PORT:-7520}" }
  py: { zenoh: "tcp/127.0.0.1:${PY_PORT:-7525}" }
nodes:
  - id: estimator
    exec: "${PYTHON:-python3}"
    args: ["${NODES:-${GRAPH_DIR:-graph}/../nodes/python}/video_hands.py", "${VIDEO}", "--fov-deg", "${FOV_DEG:-100}",
           "--landmarks-out", "${OUT:-out/video}/landmarks", "--camera", "${CAMERA:-}"]
    env: { PYTHONPATH: "${SDK:-${GRAPH_DIR:-graph}/python}" }
    host: py
    outputs:
      landmarks: { schema: landmarks, max_bytes: 4MiB }
  - id: fit
    kind: fit
    host: main
    inputs:
      landmarks: { from: estimator/landmarks, queue: 8 }
    outputs:
      obs: { schema: observations, max_bytes: 4MiB }
  - id: world
    kind: world
    host: main
    args: ["--gravity", "${GRAVITY:-none}"]
    inputs:
      obs: fit/obs
    outputs:
      world: { schema: world_observations, max_bytes: 4MiB }
  - id: quality
    kind: quality
    host: main
    args: ["--weights", "${WEIGHTS:-data/weights/small}"]
    inputs:
      world: world/world
      obs: fit/obs
    outputs:
      q: { schema: quality, max_bytes: 256KiB }
  - id: sampler
    kind: sampler
    host: main
    args: ["--weights", "${WEIGHTS:-data/weights/small}", "--method", "stablehand", "--steps", "${STEPS:-20}"]
    inputs:
      world: world/world
      q: quality/q
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: no_learning
    kind: baseline
    host: main
    args: ["--output-stage", "true"]
    inputs:
      world: world/world
    outputs:
      motion: { schema: motion, max_bytes: 4MiB }
  - id: parquet
    kind: parquet
    host: main
    args: ["--out", "${OUT:-out/video}/dataset"]
    inputs:
      world: world/world
      q: quality/q
      stablehand: sampler/motion
      no_learning: no_learning/motion
  - id: metrics
    kind: metrics
    host: main
    args: ["--out", "${OUT:-out/video}", "--note", "Your own video through MediaPipe Hands (no ground truth)."]
    inputs:
      world: world/world
      q: quality/q
      stablehand: sampler/motion
      no_learning: no_learning/motion
  - id: rerun
    exec: "${PYTHON:-python3}"
    args: ["${NODES:-${GRAPH_DIR:-graph}/../nodes/python}/rerun_sink.py", "--out", "${OUT:-out/video}/rerun", "--video", "${VIDEO}",
           "--intrinsics-dir", "${OUT:-out/video}/landmarks"]
    env: { PYTHONPATH: "${SDK:-${GRAPH_DIR:-graph}/python}" }
    host: py
    inputs:
      world: world/world
      q: quality/q
      stablehand: sampler/motion
      no_learning: no_learning/motion
