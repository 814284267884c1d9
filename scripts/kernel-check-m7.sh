#!/usr/bin/env bash
# The runtime's Cortex-M DSP kernels against its portable kernels, bit for bit, under QEMU (mps2-an500, Cortex-M7),
# and their instructions per MAC under -icount shift=0 (the README's "DSP kernels" table). kernel-check-m7/ is its
# own workspace (thumb only, own lockfile). Exits non-zero on the first mismatch, printing the case.
# Extra arguments go to cargo.
set -euo pipefail
cd "$(dirname "$0")/.."
target_dir="${CARGO_TARGET_DIR:-$PWD/target}"
cargo build --locked --release --manifest-path kernel-check-m7/Cargo.toml --target thumbv7em-none-eabihf \
    --target-dir "$target_dir" "$@"
exec timeout 300 qemu-system-arm -M mps2-an500 -nographic -monitor none -serial none -icount shift=0 \
    -semihosting-config enable=on,target=native -kernel "$target_dir/thumbv7em-none-eabihf/release/kernel-check-m7"
