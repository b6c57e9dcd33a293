#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the main job: the classical baselines on every
# evaluation case of both PDEs, then the whole pipeline on burgers-fo-nu001-k5 (Burgers at
# nu = 0.01, fully observed; Dyna-style PPO at the k5 budget of 2,400 real steps on the
# AE+SINDy-C surrogate fitted by output error, which conserves the field's mean, with a
# Kalman filter fitted to the data between the sensors and the policy):
# the training, the sparse latent equations, their equilibria and stability, the benchmark
# of PPO, the latent NMPC, the linear MPC, LQR and the classical controllers on the real PDE,
# and the report (runs/quickstart/report/report.md and index.html). A few minutes on 2
# cores. The run directory is kept out of git; a previous one is moved aside to
# runs/quickstart.previous.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
run=runs/quickstart
if [ -e "$run" ]; then
    rm -rf "$run.previous"
    mv "$run" "$run.previous"
fi
.venv/bin/symctl baselines "$@"
.venv/bin/symctl run burgers-fo-nu001-k5 --out "$run" --seed 0
