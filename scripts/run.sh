#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the main job: every classical baseline on every
# evaluation case of both PDEs, printed as one table. Extra arguments go to `symctl baselines`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/symctl baselines "$@"
