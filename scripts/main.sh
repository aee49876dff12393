#!/usr/bin/env bash
# The main job, end to end on every vehicle preset; results land in results/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/ecogear-demo --out results --readme README.md --docs docs "$@"
