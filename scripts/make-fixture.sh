#!/usr/bin/env bash
# Re-record tests/fixtures/session-default.mcap: a short `a3 verify` session of the committed default model
# (models/default/model.a3b) on the simulated Panda, which tests/tests/session_replay.rs replays bit-exactly.
# Run it whenever models/default/model.a3b changes.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export A3_VENV="${A3_VENV:-$PWD/.venv}"
cargo build --release -p a3 --bin a3 -p a3rnn-firmware-sim --bin firmware-sim
A3=target/release/a3
mkdir -p runs tests/fixtures
$A3 flash models/default/model.a3b --image runs/flash-fixture.bin
$A3 verify --image runs/flash-fixture.bin --checkpoint models/default/ckpt.safetensors \
    --episodes 1 --held-out-episodes 1 --ticks 10 --record tests/fixtures/session-default.mcap
$A3 replay tests/fixtures/session-default.mcap --image runs/flash-fixture.bin
