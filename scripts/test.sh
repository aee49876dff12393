#!/usr/bin/env bash
# The whole test suite (lint included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/ruff check python tests scripts
# two workers for the two cores, a file per worker at a time (module fixtures built once;
# the session ones are shared under a lock, tests/conftest.py)
.venv/bin/python -m pytest -q -n 2 --dist loadfile "$@"
