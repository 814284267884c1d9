#!/usr/bin/env bash
# The main job of a3rnn-edge (README.md): demonstrations → training → closed loop in the simulator.
# Does its own set-up. EPOCHS (default 400), SEED (0) and VARIANT (a3rnn) may be set in the environment.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export A3_VENV="${A3_VENV:-$PWD/.venv}"
EPOCHS="${EPOCHS:-400}"
SEED="${SEED:-0}"
VARIANT="${VARIANT:-a3rnn}"
RUN="runs/${VARIANT}-s${SEED}"

cargo build --release -p a3rnn-host-tools --bin a3
A3=target/release/a3
mkdir -p runs
[ -f runs/demos.mcap ] || $A3 collect --out runs/demos.mcap --frames runs/demo-frames --json
$A3 train --data runs/demos.mcap --variant "$VARIANT" --epochs "$EPOCHS" --seed "$SEED" --out "$RUN" \
    --threads 2 --ckpt-every 25 --snapshot-epochs "0,10,50,100,200,300,$EPOCHS" --json
$A3 eval --checkpoint "$RUN/ckpt.safetensors" --episodes 3 --held-out-episodes 2 --json
