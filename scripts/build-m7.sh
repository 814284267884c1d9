#!/usr/bin/env bash
# Build the Cortex-M7 firmware (firmware-m7/: its own workspace, thumbv7em-none-eabihf, release = opt-level 3,
# fat LTO) into this repository's target folder, where `host_tools::link::locate_m7_binary` (`--target qemu-m7`)
# finds it: target/thumbv7em-none-eabihf/release/firmware-m7. Extra arguments go to cargo (e.g. --features panic-free).
set -euo pipefail
cd "$(dirname "$0")/.."
exec cargo build --release --manifest-path firmware-m7/Cargo.toml --target thumbv7em-none-eabihf \
    --target-dir "${CARGO_TARGET_DIR:-$PWD/target}" "$@"
