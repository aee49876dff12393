#!/usr/bin/env bash
# Installs everything ecogear needs on a fresh Debian 12 machine (run as root) into a project
# virtual environment, .venv (Debian's python3 refuses system-wide pip, PEP 668). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_pkgs=(cmake gcc g++ gcc-arm-linux-gnueabihf libc6-dev-armhf-cross binutils-arm-linux-gnueabihf
          qemu-user cppcheck clang libclang-rt-14-dev valgrind file python3-venv
          gcc-aarch64-linux-gnu libc6-dev-arm64-cross binutils-aarch64-linux-gnu
          gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)
missing=()
for p in "${apt_pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if [ ${#missing[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
VPY=.venv/bin/python
# The venv's own pip (Python 3.11's, 23.2) takes 90 s to resolve the test extras against
# the package indexes; a current one 55 s. --no-compile: the bytecode of the 13,000
# installed modules (75 s) is left to the first import of the modules a run uses.
"$VPY" -m pip install -q "pip>=25"
# torch first, pinned: this spec takes the local CPU build; anything else may pull CUDA.
"$VPY" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null \
  || "$VPY" -m pip install -q --no-compile torch==2.13.0
"$VPY" -m pip install -q --no-compile -e ".[test]"
