#!/usr/bin/env bash
# Create the project's virtual environment (.venv) if missing and install symctl with its
# development tools, every package at the release constraints.txt pins (the CPU build of
# PyTorch among them). PIP_CONSTRAINT also reaches pip's isolated build of symctl itself.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$python" -m venv .venv
fi
PIP_CONSTRAINT="$PWD/constraints.txt" .venv/bin/python -m pip install --quiet --editable ".[dev]"
