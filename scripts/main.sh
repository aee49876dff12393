#!/usr/bin/env bash
# The main job, end to end on the default configuration; results land in results/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
ecogear-demo --out results --readme README.md "$@"
