#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the main job: the classical baselines on every
# evaluation case of both PDEs, then the whole pipeline on burgers-fo-k5-predictive (the
# paper's burgers-fo-k5 at its full budget of 2,400 real steps, with the surrogate started
# from the least-squares model of the data, so that it keeps its actuators): Dyna-style PPO
# on the surrogate, the sparse latent equations,
# their equilibria and stability, the benchmark of PPO, the latent NMPC, the linear MPC, LQR
# and the classical controllers on the real PDE, and the report
# (runs/quickstart/report/report.md and index.html). About 3 minutes on 2 cores. The run
# directory is kept out of git; a previous one is moved aside to runs/quickstart.previous.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
run=runs/quickstart
if [ -e "$run" ]; then
    rm -rf "$run.previous"
    mv "$run" "$run.previous"
fi
.venv/bin/symctl baselines "$@"
.venv/bin/symctl run burgers-fo-k5-predictive --out "$run" --seed 0
