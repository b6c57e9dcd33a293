#!/usr/bin/env bash
# Set up (scripts/setup.sh), then run the main job: the classical baselines on every
# evaluation case of both PDEs; Dyna-style PPO on the surrogate (burgers-fo-k5 at the paper's
# full budget of 2,400 real steps, about 70 s); the run's sparse latent equations, their
# equilibria and stability; and the benchmark of PPO, the latent NMPC, the linear MPC, LQR
# and the classical controllers on the real PDE. The run directory is runs/quickstart (kept
# out of git); a finished one is moved aside to runs/quickstart.previous.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
run=runs/quickstart
if [ -e "$run" ]; then
    rm -rf "$run.previous"
    mv "$run" "$run.previous"
fi
.venv/bin/symctl baselines "$@"
.venv/bin/symctl train burgers-fo-k5 --out "$run" --seed 0
.venv/bin/symctl equations "$run"
.venv/bin/symctl analyze "$run"
.venv/bin/symctl benchmark "$run"
