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
# the package indexes, a current one 55 s. (Not --no-compile, though it installs 75 s
# faster: with PYTHONDONTWRITEBYTECODE set, as on this machine, nothing would ever be
# compiled but on every import, and torch's import takes 20 s instead of 3.)
"$VPY" -m pip install -q "pip>=25"
# torch first, pinned: this spec takes the local CPU build; anything else may pull CUDA.
"$VPY" -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null \
  || "$VPY" -m pip install -q torch==2.13.0
"$VPY" -m pip install -q -e ".[test]"
# ecogear's own bytecode, once: with PYTHONDONTWRITEBYTECODE set (as on this machine) every
# CLI process would compile the package from source again (0.2 s each, some 150 in the suite)
"$VPY" -m compileall -q python >/dev/null
