"""The notebooks (jupytext percent scripts) run end to end in their fast mode."""

from __future__ import annotations

import runpy
from pathlib import Path

import matplotlib
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.setenv("SYMCTL_FAST", "1")
    namespace = runpy.run_path(str(path), run_name="__main__")
    assert namespace["FAST"] is True


def test_notebooks_are_jupytext_percent_scripts():
    import jupytext

    assert NOTEBOOKS
    for path in NOTEBOOKS:
        notebook = jupytext.read(path)
        kinds = {cell.cell_type for cell in notebook.cells}
        assert kinds == {"markdown", "code"}, path
