#!/usr/bin/env bash
# The whole pipeline of a3rnn-edge: demonstrations → training → quantize → flash → verify in closed loop.
# `bash scripts/run.sh --pipeline` runs it; `PUBLISH=1` then makes its model the committed default
# (models/default/: the checkpoint, the blob, the figures it reached). Does its own set-up. Environment knobs:
#   RECIPE  look (default): the named recipe that lifts the cube at the three trained places (README "Status"):
#           L_body alone, ticks 1..40 blind (own joint predictions fed back, first frame held), batch 1,
#           one thread (a run is reproducible for a given seed and thread count).
#           paper: the paper's method as model.md writes it (all loss terms, teacher forcing, batch 5).
#   EPOCHS  (look: 300, paper: 400), SEED (0), VARIANT (a3rnn).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export A3_VENV="${A3_VENV:-$PWD/.venv}"
RECIPE="${RECIPE:-look}"
SEED="${SEED:-0}"
VARIANT="${VARIANT:-a3rnn}"
case "$RECIPE" in
    look)
        EPOCHS="${EPOCHS:-300}"
        FLAGS=(--blind-ticks 40 --blind-frames --batch 1 --alpha 0 --beta 0 --threads 1)
        ;;
    paper)
        EPOCHS="${EPOCHS:-400}"
        FLAGS=(--threads 2)
        ;;
    *)
        echo "RECIPE must be look or paper, not '$RECIPE'" >&2
        exit 2
        ;;
esac
RUN="runs/${VARIANT}-${RECIPE}-s${SEED}"

cargo build --release -p a3 --bin a3 -p a3rnn-firmware-sim --bin firmware-sim
A3=target/release/a3
mkdir -p runs
# Record the demonstrations unless runs/demos.mcap is a finished, valid recording (`collect --check` says
# why not); collect replaces the file only with a finished recording of every demonstration asked for.
if [ -f runs/demos.mcap ] && ! $A3 collect --check --out runs/demos.mcap; then
    echo "run.sh: runs/demos.mcap is refused (reason above); recording the demonstrations again" >&2
    $A3 collect --out runs/demos.mcap --frames runs/demo-frames --json
elif [ ! -f runs/demos.mcap ]; then
    $A3 collect --out runs/demos.mcap --frames runs/demo-frames --json
fi
# RUN may already hold an earlier run: continue it if its checkpoint exists (same recipe, or the trainer refuses
# and names what differs), else start it.
RESUME=()
[ -f "$RUN/ckpt.safetensors" ] && RESUME=(--resume "$RUN/ckpt.safetensors")
$A3 train --data runs/demos.mcap --variant "$VARIANT" --epochs "$EPOCHS" --seed "$SEED" --out "$RUN" \
    "${FLAGS[@]}" "${RESUME[@]}" --ckpt-every 25 --snapshot-epochs "0,10,50,100,200,$EPOCHS" --json
$A3 eval --checkpoint "$RUN/ckpt.safetensors" --episodes 9 --held-out-episodes 4 --json
# The fixed-point controller: quantize (calibrated on the demonstrations), flash, verify with the firmware process.
$A3 quantize --checkpoint "$RUN/ckpt.safetensors" --calib runs/demos.mcap --out "$RUN/model.a3b" | tee "$RUN/quantize.txt"
$A3 flash "$RUN/model.a3b" --image "$RUN/flash.bin"
$A3 verify --image "$RUN/flash.bin" --checkpoint "$RUN/ckpt.safetensors" --episodes 9 --held-out-episodes 4 \
    --record "$RUN/session.mcap" | tee "$RUN/verify.txt"
if [ "${PUBLISH:-0}" = 1 ]; then
    mkdir -p models/default
    cp "$RUN/ckpt.safetensors" "$RUN/model.a3b" "$RUN/quantize.txt" "$RUN/verify.txt" models/default/
    echo "pipeline.sh: models/default/ now holds this run's model; re-record tests/fixtures/session-default.mcap with" \
        "bash scripts/make-fixture.sh and update models/default/README.md's figures" >&2
fi
