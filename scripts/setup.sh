#!/usr/bin/env bash
# Installs what a fresh machine lacks to build and test everything: the Cortex-M target,
# QEMU and the ARM binutils (firmware tests, sizes), and flip-link (the firmware's linker,
# which turns a stack overflow into an immediate fault). Idempotent: it only installs what
# is missing.
set -euo pipefail

need_apt=()
command -v qemu-system-arm >/dev/null 2>&1 || need_apt+=(qemu-system-arm)
command -v arm-none-eabi-size >/dev/null 2>&1 || need_apt+=(binutils-arm-none-eabi)
if ((${#need_apt[@]})); then
    echo "setup: installing ${need_apt[*]}"
    sudo_cmd=()
    [ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
    "${sudo_cmd[@]}" apt-get update -qq
    DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
fi

if ! rustup target list --installed | grep -qx thumbv7em-none-eabihf; then
    echo "setup: adding the thumbv7em-none-eabihf target"
    rustup target add thumbv7em-none-eabihf
fi
for component in rustfmt clippy; do
    rustup component list --installed | grep -q "^$component" || rustup component add "$component"
done

if ! command -v flip-link >/dev/null 2>&1; then
    echo "setup: installing flip-link"
    cargo install flip-link --version 0.1.12 --locked
fi
