#!/usr/bin/env bash
# Set up (scripts/setup.sh, and the Debian packages of scripts/system-packages.sh), then run the checks: lint and docstrings (ruff), types (mypy),
# and the test suite (pytest on two processes). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/system-packages.sh
.venv/bin/ruff check symctl tests benchmarks notebooks
.venv/bin/ruff format --check symctl tests benchmarks notebooks
.venv/bin/mypy
# two pytest processes on two cores: one BLAS and torch thread each, not two apiece
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
.venv/bin/python -m pytest -n 2 --durations=15 "$@"
