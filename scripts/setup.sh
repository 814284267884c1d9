#!/usr/bin/env bash
# One-time set-up of this machine for a3rnn-edge; safe to re-run (each step is skipped when done).
#  - the Cortex-M7 Rust target
#  - Debian packages: the simulator's GL libraries, QEMU for the Cortex-M7 firmware, Slurm for the sweep tests
#  - the simulator's Python venv (robosuite/mujoco, h5py for `a3 import`; pinned in host-tools/plant/requirements.txt)
set -euo pipefail
cd "$(dirname "$0")/.."

# A build of the workspace takes about 5 GiB under target/ (plus 1 GiB of venv): say so up front rather than
# fail mid-link with "No space left on device".
need_gib=7
free_gib=$(( $(df -Pk . | awk 'NR==2 {print $4}') / 1024 / 1024 ))
if [ "$free_gib" -lt "$need_gib" ]; then
    echo "setup: only ${free_gib} GiB free on $(df -P . | awk 'NR==2 {print $6}'); the build needs about ${need_gib} GiB." >&2
    echo "setup: free some space (e.g. old clones' target/ folders, or 'cargo clean' in one) and re-run." >&2
    exit 1
fi

if ! rustup target list --installed | grep -q '^thumbv7em-none-eabihf$'; then
    echo "setup: adding Rust target thumbv7em-none-eabihf"
    rustup target add thumbv7em-none-eabihf
fi

# GL for the simulator; QEMU for the Cortex-M7 firmware; fontconfig/freetype + a font for plot text;
# llvm-objdump + ar to check the Cortex-M7 step has no floating point; a single-node Slurm (slurm-wlm, munge)
# for the sweep tests (`scripts/slurm-local.sh`).
APT_PKGS="libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 qemu-system-arm pkg-config libfontconfig-dev libfreetype-dev fonts-dejavu-core llvm binutils slurm-wlm munge"
missing=""
for p in $APT_PKGS; do
    dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "setup: installing Debian packages:$missing"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq || true
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi

if [ -f host-tools/plant/requirements.txt ]; then
    VENV="${A3_VENV:-$PWD/.venv}"
    if [ ! -f "$VENV/.a3-ready" ] || ! cmp -s host-tools/plant/requirements.txt "$VENV/.a3-ready"; then
        echo "setup: creating the simulator venv at $VENV (robosuite, mujoco; a few minutes once)"
        python3 -m venv "$VENV"
        "$VENV/bin/pip" install -q --disable-pip-version-check -r host-tools/plant/requirements.txt
        cp host-tools/plant/requirements.txt "$VENV/.a3-ready"
    fi
fi
echo "setup: ok"
