"""The equations stage on real (fast) runs: modes, files, exact refits, pdflatex, C code."""

from __future__ import annotations

import ctypes
import json
import shutil
import subprocess

import numpy as np
import pytest
import torch
from helpers import copy_run

from symctl import cli
from symctl.cli import main
from symctl.pipeline.equations import FORMATS, export_equations, rethreshold
from symctl.runs import load_surrogate, read_run
from symctl.surrogate import load_model
from symctl.symbolic import LatentModel, to_latex_document
from symctl.symbolic.to_casadi import evaluate, generate_c, latent_jacobians, latent_map


@pytest.fixture
def run_copy(po_run, tmp_path):
    """A private copy: the stage writes into the run directory."""
    return copy_run(po_run, tmp_path)


def test_deployed_model_is_written_with_its_provenance(run_copy):
    result = export_equations(run_copy)
    assert result.mode == "deployed" and result.threshold == 0.15
    stored = LatentModel.from_json((run_copy / "latent_model.json").read_text())
    assert stored == result.latent
    np.testing.assert_array_equal(
        stored.coefficients, LatentModel.from_model(load_surrogate(run_copy)).coefficients
    )
    metrics = json.loads((run_copy / "metrics.json").read_text())["threshold"]
    p = stored.provenance
    assert (p["mode"], p["surrogate"], p["preset"], p["seed"]) == (
        "deployed",
        "surrogate",
        "burgers-po-k5-paper",
        0,
    )
    assert p["one_step_error_sparse"] == metrics["one_step_error_after"]
    tex = (run_copy / "equations.tex").read_text()
    assert tex.startswith("% deployed sparse model of run at threshold 0.15")
    assert "\\begin{align}" in tex and "$$" in (run_copy / "equations.md").read_text()


def test_refit_at_the_runs_threshold_repeats_training_exactly(po_run):
    model, result = rethreshold(read_run(po_run), 0.15)
    saved = load_surrogate(po_run).state_dict()
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, saved[name]), name
    assert result.threshold == 0.15


def test_another_threshold_refits_and_says_so(run_copy, po_run):
    result = export_equations(run_copy, threshold_value=0.01)
    assert result.mode == "refit"
    assert result.latent.provenance["surrogate"] == "surrogate-threshold-0.01"
    refit = load_model(run_copy / "surrogate-threshold-0.01")
    np.testing.assert_array_equal(
        LatentModel.from_model(refit).coefficients, result.latent.coefficients
    )
    kept = np.abs(result.latent.coefficients[result.latent.coefficients != 0])
    assert not result.latent.provenance["converged"] or np.all(kept >= 0.01)
    stored = LatentModel.from_json((run_copy / "latent_model.json").read_text())
    assert stored.provenance["threshold"] == 0.01 and stored.provenance["mode"] == "refit"
    assert (run_copy / "surrogate-threshold-0.01" / "surrogate.json").is_file()
    assert "model refit of run at threshold 0.01" in (run_copy / "equations.tex").read_text()
    # the deployed surrogate is untouched
    np.testing.assert_array_equal(
        load_surrogate(run_copy).xi.detach().numpy(),
        load_surrogate(po_run).xi.detach().numpy(),
    )


def test_display_only_hides_terms_and_leaves_the_model(run_copy):
    deployed = export_equations(run_copy).latent
    result = export_equations(run_copy, threshold_value=10.0, display_only=True)
    assert result.mode == "display"
    np.testing.assert_array_equal(result.latent.coefficients, deployed.coefficients)
    assert "printout only" in result.label()
    assert all(line.endswith("= 0") for line in result.render("text").splitlines()[1:])
    assert json.loads(result.render("json"))["terms"] == []
    assert not (run_copy / "surrogate-threshold-10").exists()


def test_cli_prints_every_format(run_copy, capsys):
    assert cli.FORMATS == FORMATS
    for fmt in FORMATS:
        assert main(["equations", str(run_copy), "--format", fmt, "--precision", "5"]) == 0
        out = capsys.readouterr().out
        if fmt == "json":
            table = json.loads(out)
            latent = LatentModel.from_json((run_copy / "latent_model.json").read_text())
            assert table["mode"] == "deployed" and len(table["terms"]) == latent.active_terms
            for term in table["terms"]:  # full-precision coefficients, 1-based equations
                row = [list(e) for e in latent.exponents].index(term["exponents"])
                assert term["coefficient"] == latent.coefficients[row, term["equation"] - 1]
        else:
            assert "z_{x,1}(t+1)" in out


def test_cli_rejects_a_model_free_run_and_bad_arguments(
    po_baseline_run, tmp_path, capsys, run_copy
):
    assert main(["equations", str(po_baseline_run)]) == 2
    assert "model-free run" in capsys.readouterr().err
    assert main(["equations", str(run_copy), "--display-only"]) == 2
    assert "needs a threshold" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="2"):  # argparse refuses it before any work
        main(["equations", str(run_copy), "--threshold", "-1"])
    assert "argument --threshold: must be a finite number >= 0" in capsys.readouterr().err
    assert main(["equations", str(tmp_path / "missing")]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    (run_copy / "surrogate-dense" / "surrogate.json").unlink()
    assert main(["equations", str(run_copy), "--threshold", "0.3"]) == 2
    assert "surrogate" in capsys.readouterr().err


def _known_model() -> LatentModel:
    exponents = [[1, 0, 0], [0, 1, 0], [2, 0, 0], [1, 1, 0], [0, 0, 1], [3, 0, 1]]
    coefficients = [[0.9, 0.0], [-0.25, 0.0], [0.0, 0.0], [-0.688, 0.0], [1.5, 0.0], [0.01, 0.0]]
    return LatentModel(np.array(exponents), np.array(coefficients), 2, 1)


def _pdflatex(source: str, directory) -> subprocess.CompletedProcess:
    (directory / "doc.tex").write_text(source)
    return subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_latex_compiles_with_pdflatex(tmp_path, run_copy):
    assert shutil.which("pdflatex"), "pdflatex missing: scripts/system-packages.sh installs it"
    for i, source in enumerate(
        [
            to_latex_document(_known_model(), precision=4, title="Known model"),
            to_latex_document(LatentModel(np.eye(3, dtype=int), np.zeros((3, 2)), 2, 1)),
            "\\documentclass{article}\\usepackage{amsmath}\\begin{document}\n"
            + export_equations(run_copy).render("latex")
            + "\n\\end{document}\n",
        ]
    ):
        work = tmp_path / f"doc{i}"
        work.mkdir()
        done = _pdflatex(source, work)
        assert done.returncode == 0, done.stdout[-2000:]
        assert (work / "doc.pdf").stat().st_size > 1000
    broken = tmp_path / "broken"
    broken.mkdir()  # the check can fail: a malformed block does not compile
    bad = to_latex_document(_known_model()).replace("\\end{align}", "")
    assert _pdflatex(bad, broken).returncode != 0


def test_generated_c_compiles_and_matches(tmp_path):
    import casadi

    model = _known_model()
    functions = [latent_map(model), latent_jacobians(model)]
    generate_c(functions, tmp_path, "toy")
    library = tmp_path / "toy.so"
    done = subprocess.run(
        ["gcc", "-shared", "-fPIC", "-O1", str(tmp_path / "toy.c"), "-o", str(library)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "toy.h").is_file()
    ctypes.CDLL(str(library))  # a loadable shared object
    rng = np.random.default_rng(0)
    for f in functions:
        compiled = casadi.external(f.name(), str(library))
        for _ in range(5):
            z, u = rng.normal(size=2), rng.normal(size=1)
            for a, b in zip(evaluate(compiled, z, u), evaluate(f, z, u), strict=True):
                np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="C identifier"):
        generate_c(functions, tmp_path, "not-an-identifier")


def test_an_edited_model_drives_the_analysis_and_the_nmpc(run_copy, tmp_path, capsys):
    """One coefficient changed and one term added (outside the library) through sympy; the
    analysis linearises the edited map and the NMPC plans with it; without --model the
    run's deployed model comes back."""
    from symctl.control.nmpc import LatentNMPC
    from symctl.evaluation import evaluation_task
    from symctl.pipeline.control import build_controller, run_plant
    from symctl.pipeline.report import _equations_section
    from symctl.symbolic import from_sympy, symbols, to_sympy

    assert main(["equations", str(run_copy)]) == 0
    deployed = LatentModel.from_json((run_copy / "latent_model.json").read_bytes())
    assert main(["analyze", str(run_copy)]) == 0
    before = json.loads((run_copy / "analysis.json").read_text())
    (z1, z2), (u1, _) = symbols(deployed)
    rhs = to_sympy(deployed)
    coefficient = rhs[0].coeff(z1) if rhs[0].coeff(z1).is_number else 0
    rhs[0] = rhs[0] - coefficient * z1 + 0.5 * z1  # one coefficient changed
    rhs[1] = rhs[1] + 0.25 * z1 * u1  # one term added: a cross term, not in the library
    with pytest.raises(ValueError, match="outside the model's library"):
        from_sympy(rhs, deployed)
    edited = from_sympy(rhs, deployed, extend=True)
    path = tmp_path / "edited.json"
    path.write_text(edited.to_json())
    capsys.readouterr()
    assert main(["equations", str(run_copy), "--model", str(path), "--format", "text"]) == 0
    printed = capsys.readouterr().out
    assert "edited model (edited.json)" in printed and "0.250*z_{x,1}(t)*z_{u,1}(t)" in printed
    stored = LatentModel.from_json((run_copy / "latent_model.json").read_bytes())
    np.testing.assert_array_equal(stored.exponents, edited.exponents)
    np.testing.assert_array_equal(stored.coefficients, edited.coefficients)
    assert stored.provenance["mode"] == "edited" and stored.provenance["surrogate"] == "surrogate"
    section = _equations_section(stored)  # the report says what the model is
    assert (
        "An edited model (edited.json)" in section.blocks[0] and "not fitted" in section.blocks[0]
    )
    # the analysis: A's first row is the edited map's, and differs from the deployed one's
    assert main(["analyze", str(run_copy)]) == 0
    after = json.loads((run_copy / "analysis.json").read_text())
    point = after["equilibria"][0] if after["equilibria"] else after["fallback"]
    a = np.asarray(point["A"])
    assert a[0, 0] == pytest.approx(0.5, abs=1e-12)
    old = before["equilibria"][0] if before["equilibria"] else before["fallback"]
    assert np.asarray(old["A"])[0, 0] != pytest.approx(0.5, abs=1e-6)
    # the NMPC plans with the edited map, and acts differently from the deployed model's
    task = evaluation_task("burgers-po")
    nmpc = build_controller("nmpc", run_plant(run_copy), 5, None, task)
    assert isinstance(nmpc, LatentNMPC)
    x, u = np.array([0.3, -0.2]), np.array([0.4, 0.1])
    np.testing.assert_allclose(
        nmpc.plant.latent_map()(x, u).full().ravel(), edited.step(x, u), atol=1e-12
    )
    obs = np.full((1, task.n_obs), 0.5)
    acted = nmpc.predict(obs, None, np.ones(1, dtype=bool))[0]
    assert main(["equations", str(run_copy)]) == 0  # back to the deployed model
    again = build_controller("nmpc", run_plant(run_copy), 5, None, task)
    assert not np.allclose(acted, again.predict(obs, None, np.ones(1, dtype=bool))[0])
    bad = tmp_path / "bad.json"
    bad.write_text('{"not": "a model"}')
    assert main(["equations", str(run_copy), "--model", str(bad)]) == 2
    assert "is not a latent model file" in capsys.readouterr().err
    elsewhere = LatentModel(
        edited.exponents,
        edited.coefficients,
        edited.n_state,
        edited.n_control,
        {**edited.provenance, "surrogate": "surrogate-threshold-0.5"},
    )
    bad.write_text(elsewhere.to_json())  # edited from a refit the run does not hold
    assert main(["equations", str(run_copy), "--model", str(bad)]) == 2
    assert "names a surrogate 'surrogate-threshold-0.5'" in capsys.readouterr().err
