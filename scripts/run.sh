#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the main job: the classical baselines on every
# evaluation case of both PDEs, then Dyna-style PPO on the surrogate (burgers-fo-k5 at the
# paper's full budget of 2,400 real steps, a few minutes), evaluated with the same protocol.
# The run directory is runs/quickstart (kept out of git).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/symctl baselines "$@"
.venv/bin/symctl train burgers-fo-k5 --out runs/quickstart --seed 0
.venv/bin/symctl evaluate --policy runs/quickstart
