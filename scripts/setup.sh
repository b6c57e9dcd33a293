#!/usr/bin/env bash
# Create the project's virtual environment (.venv) if missing and install symctl with its
# development tools. constraints.txt makes pip take the CPU build of PyTorch.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$python" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --constraint constraints.txt --editable ".[dev]"
