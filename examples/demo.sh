#!/usr/bin/env bash
# The main job (`make demo`): each system on its embedded defaults, with the models shipped in the repo.
set -euo pipefail
cd "$(dirname "$0")/.."
DLROBO=.venv/bin/dlrobo
OUT=${DEMO_OUT:-out/demo}
mkdir -p "$OUT"

echo "== plugins (tasks and backends found through entry points)"
$DLROBO plugins

echo "== SAPIEN on the CPU: one RGB-D frame from the simulated PR2's head Kinect"
.venv/bin/python examples/render_frame.py "$OUT" --robot pr2

echo "== grasp: two-stage deep detection on a shipped Kinect-like frame of a held-out object (batched fast path)"
$DLROBO grasp detect --rgb plugins/grasp/models/sample_rgb.png --depth plugins/grasp/models/sample_depth.png \
  --background plugins/grasp/models/sample_background.png --png "$OUT/grasp_detect.png" --json "$OUT/grasp_detect.json"

echo "== grasp: the same frame through a modern generative grasp network (GR-ConvNet kind), a detector plug-in"
$DLROBO grasp detect --rgb plugins/grasp/models/sample_rgb.png --depth plugins/grasp/models/sample_depth.png \
  --background plugins/grasp/models/sample_background.png --detector grconvnet \
  --png "$OUT/grasp_detect_grconvnet.png" --json "$OUT/grasp_detect_grconvnet.json"

echo "== grasp: score maps of Baxter's two gripper settings (Fig. 2.10): the detector constrained to each"
for setting in wide thin; do
  $DLROBO grasp detect --rgb plugins/grasp/models/sample_rgb.png --depth plugins/grasp/models/sample_depth.png \
    --background plugins/grasp/models/sample_background.png --robot baxter --setting "$setting" \
    --score-map "$OUT/grasp_scores_baxter-$setting.png"
done

echo "== grasp: the articulated PR2 executes detected grasps on objects new to the detector (sec. 2.8's protocol);"
echo "   its first trial as a picture strip and an MP4 (head camera, closing, lifted)"
$DLROBO grasp run --robot pr2 --trials 3 --distinct 3 --json "$OUT/grasp_run.json" --film "$OUT"

echo "== avoid: obstacle map of a shipped frame, belief propagation as spiking neurons on the chip emulator"
$DLROBO avoid detect plugins/avoid/models/sample_frame.png --compute neurochip --png "$OUT/avoid_detect.png" --json "$OUT/avoid_detect.json"

echo "== avoid: the simulated AirRobot, over MAVLink, sees a pole, picks a manoeuvre and flies it (sec. 4.6.2)"
$DLROBO avoid fly --obstacle poles --trials 1 --results "$OUT" --json "$OUT/avoid_fly.json"

echo "== cut: the shipped DeepMPC model predicts 0.5 s of a held-out simulated PR2 cut from its past and future forces"
$DLROBO cut predict --png "$OUT/cut_predict.png" --json "$OUT/cut_predict.json"

echo "== cut: DeepMPC cuts a potato on the simulated PR2 (optimisation process + 1 kHz control process, real time)"
$DLROBO cut run --material potato --png "$OUT/cut_run.png" --json "$OUT/cut_run.json"

echo "== composition check: a task refuses a backend that lacks what it needs (exit 2 expected)"
if $DLROBO avoid fly --robot pr2; then echo "unexpected success" >&2; exit 1; else test $? -eq 2; fi

echo "demo done: pictures in $OUT"
