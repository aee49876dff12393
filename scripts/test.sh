#!/usr/bin/env bash
# The whole test suite (lint included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
ruff check python tests
python3 -m pytest -q "$@"
