#!/usr/bin/env bash
# Every test of the project: the host workspace (gptd-core, the simulator, the trainer, the
# end-to-end and firmware-agreement tests), the no_std core for Cortex-M4F, and the
# on-target firmware tests under QEMU. Installs missing tools first (scripts/setup.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

echo "== host workspace tests (release)"
cargo test --workspace --release

echo "== gptd-core for thumbv7em-none-eabihf"
cargo build -p gptd-core --target thumbv7em-none-eabihf --release

echo "== firmware on-target tests (QEMU mps2-an386)"
(cd firmware && cargo test --release)
