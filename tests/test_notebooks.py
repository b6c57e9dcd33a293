"""The notebooks (jupytext percent scripts) run end to end in their fast mode, check what they
show with their own assertions, and print what their models hold."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import matplotlib
import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))


def _run(path: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    matplotlib.use("Agg")
    monkeypatch.setenv("SYMCTL_FAST", "1")
    namespace = runpy.run_path(str(path), run_name="__main__")
    assert namespace["FAST"] is True
    return namespace


@pytest.mark.slow
def test_the_sparsity_notebook_prints_each_deployed_models_count(monkeypatch, capsys):
    namespace = _run(NOTEBOOKS[0].with_name("xi_sparsity.py"), monkeypatch)
    printed = {
        (preset, int(seed)): (int(active), int(size))
        for preset, seed, active, size in re.findall(
            r"^(\S+) +seed (\d+): +(\d+) of (\d+) terms deployed", capsys.readouterr().out, re.M
        )
    }
    runs, deployed = namespace["runs"], namespace["deployed"]
    expected = {
        (info.config.name, info.seed): (
            int((deployed[d].coefficients != 0).sum()),
            deployed[d].coefficients.size,
        )
        for d, info in runs.items()
    }
    assert len(expected) == 4 and printed == expected


@pytest.mark.slow
def test_the_pipeline_notebook_prints_its_runs_numbers(monkeypatch, capsys):
    namespace = _run(NOTEBOOKS[0].with_name("pipeline.py"), monkeypatch)
    out = capsys.readouterr().out
    result, nmpc = namespace["result"], namespace["nmpc"]
    assert re.search(rf"^{result.fom_interactions} real steps;", out, re.M)
    assert f"NMPC solves {nmpc.n_solves} failures {nmpc.n_failures}" in out
    for name, score in namespace["train_scores"].items():
        assert f"{name:5s} train {score:9.4g}" in out


def test_the_environments_notebook_runs(monkeypatch):
    namespace = _run(NOTEBOOKS[0].with_name("environments.py"), monkeypatch)
    assert set(namespace["scores"]) == {"zero", "p"}


def test_every_notebook_is_tested_and_a_jupytext_percent_script():
    import jupytext

    assert {p.stem for p in NOTEBOOKS} == {"environments", "pipeline", "xi_sparsity"}
    for path in NOTEBOOKS:
        notebook = jupytext.read(path)
        kinds = {cell.cell_type for cell in notebook.cells}
        assert kinds == {"markdown", "code"}, path
