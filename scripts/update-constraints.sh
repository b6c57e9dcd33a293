#!/usr/bin/env bash
# Re-pin constraints.txt on purpose: install symctl with its development tools into a fresh
# virtual environment at the newest releases pyproject.toml's ranges allow (PyTorch held at
# its CPU build), and write what was installed. Review the diff, run the test command, and
# commit the new pins together with any change they need.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$python" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install --quiet torch==2.13.0
"$tmp/venv/bin/python" -m pip install --quiet --editable ".[dev]"
{
    sed -n '/^#/p' constraints.txt
    "$tmp/venv/bin/python" -m pip freeze --exclude-editable | sed 's/+cpu$//'
    "$tmp/venv/bin/python" -m pip index versions setuptools 2>/dev/null \
        | sed -n 's/^setuptools (\(.*\))$/setuptools==\1  # the build backend of symctl itself/p'
} > "$tmp/constraints.txt"
mv "$tmp/constraints.txt" constraints.txt
git diff --stat -- constraints.txt
