#!/usr/bin/env bash
# The Cortex-M7 budget (budget/m7.toml): boots the firmware under QEMU on the default model and checks the
# per-tick instructions, RAM and flash against the file (fails on more than 2 % growth of any figure), printing
# every figure beside the CMSIS-NN comparison. `scripts/budget.sh --update` rewrites the file with the
# measured figures: do that on purpose and give the reason in the commit.
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
    "") ;;
    --update) export A3_BUDGET_UPDATE=1 ;;
    *) echo "usage: scripts/budget.sh [--update]" >&2; exit 64 ;;
esac
# --workspace: the same feature set as the test command's `cargo test --workspace`, so nothing is rebuilt.
exec cargo test --workspace --test m7_budget -- --ignored --nocapture
