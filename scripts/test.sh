#!/usr/bin/env bash
# The whole test suite (lint included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/ruff check python tests scripts
.venv/bin/python -m pytest -q "$@"
