#!/usr/bin/env bash
# The Cortex-M7 budget (budget/m7.toml): boots the firmware under QEMU on the default model and checks the
# per-tick instructions, RAM and flash against the file (fails on more than 2 % growth of any figure), printing
# every figure beside the CMSIS-NN comparison. `scripts/budget.sh --update` rewrites the file with the
# measured figures: do that on purpose and give the reason in the commit. `scripts/budget.sh --canary` checks the
# check: it builds the firmware with feature budget-canary (black frames cost ~3 M instructions more in the bench)
# and succeeds only if the budget then FAILS on feed_worst_insns, the worst case over the frame corpus.
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
    "") ;;
    --update) export A3_BUDGET_UPDATE=1 ;;
    --canary)
        log=$(mktemp)
        if A3_BUDGET_FEATURES=budget-canary cargo test --workspace --test m7_budget -- --ignored --nocapture >"$log" 2>&1; then
            cat "$log" >&2; rm -f "$log"
            echo "budget.sh --canary: the budget passed a firmware whose black frames are ~3 M instructions slower: the worst case is not measured" >&2
            exit 1
        fi
        if ! grep -q "feed_worst_insns: " "$log"; then
            cat "$log" >&2; rm -f "$log"
            echo "budget.sh --canary: the budget failed, but not on feed_worst_insns" >&2
            exit 1
        fi
        grep "^budget feed_worst_insns" "$log" || true
        rm -f "$log"
        echo "budget.sh --canary: ok (the slow black frame is caught by feed_worst_insns)"
        exit 0 ;;
    *) echo "usage: scripts/budget.sh [--update | --canary]" >&2; exit 64 ;;
esac
# --workspace: the same feature set as the test command's `cargo test --workspace`, so nothing is rebuilt.
exec cargo test --workspace --test m7_budget -- --ignored --nocapture
