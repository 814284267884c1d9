#!/usr/bin/env bash
# The test command of a3rnn-edge (README.md). Does its own set-up, then:
# format, lints, every test, the Cortex-M7 build of the runtime on its own, and the docs.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export A3_VENV="${A3_VENV:-$PWD/.venv}"

echo "== cargo fmt"
cargo fmt --all --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "== Cortex-M7 firmware (firmware-m7/: its own workspace, thumb only): fmt, clippy"
cargo fmt --manifest-path firmware-m7/Cargo.toml --check
cargo clippy --manifest-path firmware-m7/Cargo.toml --target thumbv7em-none-eabihf --release --lib --bins --examples -- -D warnings
echo "== cargo test (tests/tests/qemu_m7.rs builds firmware-m7 and checks it bit-exact against the host under QEMU)"
cargo test --workspace
echo "== runtime for Cortex-M7 (own invocation, so host features cannot leak in)"
cargo build -p a3rnn-runtime --target thumbv7em-none-eabihf --release
cargo build -p a3rnn-firmware-sim --lib --target thumbv7em-none-eabihf --release
bash scripts/check-no-std.sh
echo "== no floating point in the fixed-point step on Cortex-M7 (and the check can fail)"
python3 scripts/check-no-float.py target/thumbv7em-none-eabihf/release/liba3rnn_runtime.rlib
if python3 scripts/check-no-float.py target/thumbv7em-none-eabihf/release/liba3rnn_runtime.rlib 'JointIo11from_bounds' >/dev/null; then
    echo "check-no-float passed a function that uses floats: the check is broken" >&2
    exit 1
fi
echo "== DSP kernels == portable kernels, bit for bit, under QEMU Cortex-M7 (and their insns/MAC)"
bash scripts/kernel-check-m7.sh
echo "== panic paths left in the Cortex-M7 firmware may only shrink (budget/m7-panic-paths.txt; and the check can fail)"
bash scripts/build-m7.sh
python3 scripts/check-panic-paths.py target/thumbv7em-none-eabihf/release/firmware-m7
if PANIC_PATHS_FILE=/dev/null python3 scripts/check-panic-paths.py target/thumbv7em-none-eabihf/release/firmware-m7 >/dev/null 2>&1; then
    echo "check-panic-paths passed against an empty list: the check is broken" >&2
    exit 1
fi
echo "== Cortex-M7 budget: per-tick instructions, RAM, flash of the default model under QEMU (budget/m7.toml)"
bash scripts/budget.sh
echo "== docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps
echo "== all tests passed"
