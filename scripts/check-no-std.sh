#!/usr/bin/env bash
# Fails if `std` or `alloc` appears anywhere in the runtime's dependency tree for the MCU target.
set -euo pipefail
cd "$(dirname "$0")/.."
tree=$(cargo tree -p a3rnn-runtime --target thumbv7em-none-eabihf -e normal,build -e features --prefix none)
if echo "$tree" | grep -E '"(std|alloc)"' ; then
    echo "check-no-std: the runtime's dependency tree enables std or alloc (above)" >&2
    exit 1
fi
echo "check-no-std: no std, no alloc in the runtime's tree"
