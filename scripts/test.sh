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
echo "== a single-node Slurm for the sweep tests (host-tools/a3/tests/experiment_cli.rs runs a sweep through it)"
bash scripts/slurm-local.sh start
export SLURM_CONF=${A3_SLURM_DIR:-/tmp/a3-slurm}/slurm.conf A3_SLURM=1
trap 'bash scripts/slurm-local.sh stop' EXIT
echo "== cargo test (host-tools/a3/tests/qemu_m7.rs builds firmware-m7 and checks it bit-exact against the host under QEMU)"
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
echo "== the Cortex-M7 step and the whole firmware are panic-free at link time (and the proof can fail)"
# panic_free_step (boot's checks, Plan::new, step) and panic_free (the whole firmware: boot, link, step, safety,
# bench) have a panic handler that calls a symbol nothing defines, so their release builds (opt-level 3, fat LTO)
# link only if no panic path is left. Feature deliberate-panic adds one index the compiler cannot prove: that build
# must fail to link, on that symbol. When a proof fails, scripts/check-panic-paths.py says where (its docs).
pf_log=$(mktemp)
for pf in panic_free_step:a3rnn_firmware_m7_step_has_a_panic_path panic_free:a3rnn_firmware_m7_has_a_panic_path; do
    ex=${pf%%:*}
    undef=${pf#*:}
    if bash scripts/build-m7.sh --example "$ex" --features deliberate-panic >"$pf_log" 2>&1; then
        echo "$ex linked with a deliberate out-of-bounds index: the link-time proof is broken" >&2
        exit 1
    fi
    grep -q "undefined symbol: $undef" "$pf_log" || { cat "$pf_log" >&2; echo "$ex (deliberate-panic) failed for another reason" >&2; exit 1; }
    if ! bash scripts/build-m7.sh --example "$ex" >"$pf_log" 2>&1; then
        cat "$pf_log" >&2
        echo "$ex does not link: a panic path is left (scripts/check-panic-paths.py shows where)" >&2
        exit 1
    fi
    echo "$ex links: no panic path"
done
rm -f "$pf_log"
echo "== Cortex-M7 budget: per-tick instructions, RAM, flash of the default model under QEMU (budget/m7.toml)"
bash scripts/budget.sh
bash scripts/budget.sh --canary
echo "== docs"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps
echo "== all tests passed"
