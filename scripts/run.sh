#!/usr/bin/env bash
# The main job of a3rnn-edge (README.md): the committed default model (models/default/) is flashed into a flash
# image and the firmware process drives the simulated Panda in closed loop at trained and held-out cube places,
# the f32 model of the same checkpoint beside it; the session is recorded and replayed bit-exactly.
# Does its own set-up. `bash scripts/run.sh --pipeline` runs the whole pipeline instead (collect → train →
# quantize → flash → verify; scripts/pipeline.sh). Knobs: EPISODES (3), HELD_OUT (2).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--pipeline" ]; then
    exec bash scripts/pipeline.sh
fi
bash scripts/setup.sh
export A3_VENV="${A3_VENV:-$PWD/.venv}"
cargo build --release -p a3 --bin a3 -p a3rnn-firmware-sim --bin firmware-sim
A3=target/release/a3
mkdir -p runs
$A3 flash models/default/model.a3b --image runs/flash.bin
$A3 verify --image runs/flash.bin --checkpoint models/default/ckpt.safetensors \
    --episodes "${EPISODES:-3}" --held-out-episodes "${HELD_OUT:-2}" --record runs/session.mcap --frames runs/verify-frames
$A3 replay runs/session.mcap --image runs/flash.bin
echo "run.sh: open runs/session.mcap in Foxglove with the layout docs/foxglove-layout.json (Layouts → Import):" \
    "the camera with /attention, joint targets fixed vs f32, the gripper, the per-tick cost. Whole pipeline: bash scripts/run.sh --pipeline"
