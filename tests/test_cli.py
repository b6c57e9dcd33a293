"""The command line end to end: what each option of ``symctl`` is for, checked in its files.

``symctl report``, ``equations --c-code``, ``equations --threshold``, ``run --threshold
--baseline``, ``evaluate --protocol paper``, ``sweep`` (local, and Ray on a cluster named by
``--address``) and ``aggregate`` (with ``--full-only``), each run through ``symctl.cli.main``.
The shared runs of ``conftest.py`` are only read; a test that writes works on a copy.
"""

from __future__ import annotations

import base64
import contextlib
import ctypes
import io
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers import (
    built_once,
    check_benchmark_table,
    copy_run,
    report_section,
    report_table,
    timeless,
)

from symctl.cli import main
from symctl.controllers import make_baseline
from symctl.evaluation import SEEDS, evaluate, evaluation_task
from symctl.pipeline import figures
from symctl.runs import load_buffer, load_surrogate, read_run, verify_run
from symctl.surrogate import load_model
from symctl.sweep import aggregate
from symctl.symbolic import LatentModel

# -- helpers ---------------------------------------------------------------------------------


def _symctl(capsys, *argv: object) -> SimpleNamespace:
    """Run ``symctl ARGV`` in this process; its exit status and what it printed."""
    code = main([str(a) for a in argv])
    printed = capsys.readouterr()
    return SimpleNamespace(code=code, out=printed.out, err=printed.err)


def _files(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file())


def _splitting_thresholds(run: Path, n: int) -> list[float]:
    """``n`` thresholds below the run's that split its dense model's smaller coefficients
    into ``n + 1`` groups (midpoints between neighbouring magnitudes)."""
    dense = np.abs(load_surrogate(run, dense=True).coefficients.detach().numpy())
    below = np.unique(
        dense[(dense > 0) & (dense < read_run(run).metrics["threshold"]["threshold"])]
    )
    assert len(below) > n, "the dense model has too few small coefficients to split"
    cuts = [len(below) * k // (n + 1) for k in range(1, n + 1)]
    return [float(f"{(below[i - 1] + below[i]) / 2:.6g}") for i in cuts]


def _mask(run: Path, name: str) -> np.ndarray:
    """The sparsity mask of one of the run's surrogates (``surrogate``, ``surrogate-dense``,
    ``surrogate-threshold-T``)."""
    return load_model(run / name).mask.numpy() > 0


def _dense_mask_at(run: Path, value: float) -> np.ndarray:
    """What thresholding the run's dense model at ``value`` keeps: ``|xi| >= value``."""
    dense = load_surrogate(run, dense=True)
    assert dense.fixed_columns == ()  # no imposed structure in these presets
    return (np.abs(dense.coefficients.detach().numpy()) >= value) & (dense.mask.numpy() > 0)


# -- symctl report ---------------------------------------------------------------------------


def test_presets_lists_every_preset_in_one_line_the_default_ones_first(capsys):
    from symctl import __version__
    from symctl.config import PRESETS, RENAMED

    assert main(["presets"]) == 0
    lines = capsys.readouterr().out.splitlines()
    listed = [line.split()[0] for line in lines[: len(PRESETS)]]
    assert sorted(listed) == sorted(PRESETS) and listed[0] == "burgers-fo-k5"
    assert all("real steps" in line for line in lines[: len(PRESETS)])
    assert "default Dyna method: autoencoders and SINDy-C fitted jointly" in lines[0]
    assert all(f"{old} -> {new}" in lines[-1] for old, new in RENAMED.items())
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"symctl {__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "symctl run burgers-fo-nu001-k5 --out DIR" in capsys.readouterr().out


@pytest.mark.slow
def test_report_regenerates_the_report_from_the_runs_files(po_pipeline, tmp_path, capsys):
    run = copy_run(po_pipeline, tmp_path)
    shutil.rmtree(run / "report")
    done = _symctl(capsys, "report", run)
    assert done.code == 0, done.err
    report = run / "report"
    assert done.out == f"wrote {report / 'report.md'} and {report / 'index.html'}\n"
    md, page = (report / "report.md").read_text(), (report / "index.html").read_text()
    # the report is derived from the run's files alone: the same documents as the pipeline's
    assert md == (po_pipeline / "report" / "report.md").read_text()
    assert page == (po_pipeline / "report" / "index.html").read_text()
    shown = re.findall(r"\]\(([^)]+\.png)\)", md)
    assert sorted(shown) == sorted(p.name for p in report.glob("*.png")) and len(shown) >= 6
    for name in shown:  # index.html embeds each figure of report.md, byte for byte
        assert base64.b64encode((report / name).read_bytes()).decode() in page
    benchmark = json.loads((run / "benchmark.json").read_text())
    check_benchmark_table(md, benchmark, page)


# -- symctl equations --c-code ---------------------------------------------------------------

_INT, _REAL = ctypes.c_longlong, ctypes.c_double  # casadi_int and casadi_real of the header
_REALS = ctypes.POINTER(_REAL)


def _nonzeros(sparsity) -> tuple[int, int, list[tuple[int, int]]]:
    """Shape and (row, column) of each stored entry of a CasADi compressed sparsity pattern:
    ``{nrow, ncol, 1}`` for a dense one, else ``{nrow, ncol, colind[ncol + 1], row[nnz]}``."""
    nrow, ncol = sparsity[0], sparsity[1]
    if sparsity[2] == 1:  # colind[0] is always 0: a 1 there marks the dense pattern
        return nrow, ncol, [(r, c) for c in range(ncol) for r in range(nrow)]
    colind = [sparsity[2 + c] for c in range(ncol + 1)]
    rows = [sparsity[3 + ncol + k] for k in range(colind[-1])]
    return nrow, ncol, [(rows[k], c) for c in range(ncol) for k in range(colind[c], colind[c + 1])]


def _call_c(library: ctypes.CDLL, name: str, *inputs: np.ndarray) -> list[np.ndarray]:
    """Call the generated C function ``name`` through CasADi's C interface; dense outputs."""

    def symbol(suffix: str, restype, *argtypes):
        function = getattr(library, name + suffix)
        function.restype, function.argtypes = restype, list(argtypes)
        return function

    n_in, n_out = symbol("_n_in", _INT)(), symbol("_n_out", _INT)()
    assert n_in == len(inputs)
    sizes = [_INT() for _ in range(4)]  # arg, res, iw, w
    assert symbol("_work", ctypes.c_int, *[ctypes.POINTER(_INT)] * 4)(*sizes) == 0
    sparsity_in = symbol("_sparsity_in", ctypes.POINTER(_INT), _INT)
    sparsity_out = symbol("_sparsity_out", ctypes.POINTER(_INT), _INT)
    args = (_REALS * max(sizes[0].value, n_in))()
    kept = []
    for i, x in enumerate(inputs):
        nrow, ncol, entries = _nonzeros(sparsity_in(i))
        values = np.reshape(np.asarray(x, np.float64), (nrow, ncol), order="F")
        kept.append((_REAL * len(entries))(*(values[r, c] for r, c in entries)))
        args[i] = ctypes.cast(kept[-1], _REALS)
    res = (_REALS * max(sizes[1].value, n_out))()
    outputs = []
    for j in range(n_out):
        nrow, ncol, entries = _nonzeros(sparsity_out(j))
        kept.append((_REAL * max(len(entries), 1))())
        res[j] = ctypes.cast(kept[-1], _REALS)
        outputs.append((nrow, ncol, entries, kept[-1]))
    iw, w = (_INT * max(sizes[2].value, 1))(), (_REAL * max(sizes[3].value, 1))()
    memory = symbol("_checkout", ctypes.c_int)()
    try:
        status = symbol(
            "", ctypes.c_int, ctypes.POINTER(_REALS), ctypes.POINTER(_REALS), ctypes.POINTER(_INT),
            _REALS, ctypes.c_int,
        )(args, res, iw, w, memory)  # fmt: skip
    finally:
        symbol("_release", None, ctypes.c_int)(memory)
    assert status == 0, f"{name} returned {status}"
    dense = []
    for nrow, ncol, entries, buffer in outputs:
        out = np.zeros((nrow, ncol))
        for k, (r, c) in enumerate(entries):
            out[r, c] = buffer[k]
        dense.append(out)
    return dense


def test_equations_c_code_compiles_and_computes_the_runs_model(po_run, tmp_path, capsys):
    assert shutil.which("gcc"), "gcc missing: scripts/system-packages.sh installs it"
    run = copy_run(po_run, tmp_path)
    assert not (run / "c").exists()
    done = _symctl(capsys, "equations", run, "--c-code")
    assert done.code == 0, done.err
    assert f"wrote latent_model.json, equations.tex, equations.md, c in {run}" in done.err
    source, header = run / "c" / "symctl_latent.c", run / "c" / "symctl_latent.h"
    manifest = json.loads((run / "MANIFEST.json").read_text())["files"]
    for path in (source, header):  # recorded as the equations stage's files
        assert manifest[str(path.relative_to(run))]["stage"] == "equations"
    verify_run(run)
    declared = re.findall(r"^int (\w+)\(const casadi_real\*\* arg", header.read_text(), re.M)
    assert declared == ["F", "J", "state_encode", "state_decode", "control_encode"]
    library_path = tmp_path / "symctl_latent.so"
    compiled = subprocess.run(
        ["gcc", "-shared", "-fPIC", "-O1", str(source), "-o", str(library_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert compiled.returncode == 0, compiled.stderr
    library = ctypes.CDLL(str(library_path))

    latent = LatentModel.from_json((run / "latent_model.json").read_text())
    model = load_surrogate(run).double()  # what the C code copies, evaluated in float64
    buffer = load_buffer(run)
    rng = np.random.default_rng(0)
    rows = rng.choice(len(buffer), size=4, replace=False)
    with torch.no_grad():
        x = torch.from_numpy(np.array(buffer.observations[rows]))
        u = torch.from_numpy(np.array(buffer.actions[rows]))
        z_x, z_u = model.encode(x), model.encode_control(u)
        x_back = model.decode(z_x)
    for k in range(len(rows)):
        (encoded,) = _call_c(library, "state_encode", x[k].numpy())
        np.testing.assert_allclose(encoded[:, 0], z_x[k].numpy(), rtol=1e-10, atol=1e-12)
        (decoded,) = _call_c(library, "state_decode", z_x[k].numpy())
        np.testing.assert_allclose(decoded[:, 0], x_back[k].numpy(), rtol=1e-10, atol=1e-12)
        (control,) = _call_c(library, "control_encode", u[k].numpy())
        np.testing.assert_allclose(control[:, 0], z_u[k].numpy(), rtol=1e-10, atol=1e-12)
        zx, zu = z_x[k].numpy(), z_u[k].numpy()
        (step,) = _call_c(library, "F", zx, zu)
        np.testing.assert_allclose(step[:, 0], latent.step(zx, zu), rtol=1e-12, atol=1e-14)
        a, b = _call_c(library, "J", zx, zu)
        assert a.shape == (latent.n_state, latent.n_state)
        assert b.shape == (latent.n_state, latent.n_control)
        h = 1e-6  # central differences of the latent model's own map
        for matrix, at, size in ((a, 0, latent.n_state), (b, 1, latent.n_control)):
            for i in range(size):
                e = np.zeros(size)
                e[i] = h
                plus = [zx + e, zu] if at == 0 else [zx, zu + e]
                minus = [zx - e, zu] if at == 0 else [zx, zu - e]
                slope = (latent.step(*plus) - latent.step(*minus)) / (2 * h)
                np.testing.assert_allclose(matrix[:, i], slope, rtol=1e-6, atol=1e-8)


# -- symctl equations --threshold ------------------------------------------------------------


def test_equations_threshold_refits_the_dense_model_with_the_mask_of_that_threshold(
    po_run, tmp_path, capsys
):
    run = copy_run(po_run, tmp_path)
    run_threshold = read_run(po_run).metrics["threshold"]["threshold"]
    deployed = LatentModel.from_model(load_surrogate(po_run))
    deployed_mask = _mask(po_run, "surrogate")
    low, high = _splitting_thresholds(po_run, 2)
    expected = {t: _dense_mask_at(po_run, t) for t in (low, high)}
    # the three thresholds keep different terms (else the refit could not be told apart)
    assert expected[low].sum() > expected[high].sum() > deployed_mask.sum()
    masks = {}
    for value in (low, high):
        done = _symctl(capsys, "equations", run, "--threshold", value, "--format", "json")
        assert done.code == 0, done.err
        printed = json.loads(done.out)
        latent = LatentModel.from_json((run / "latent_model.json").read_text())
        p = latent.provenance
        assert printed["mode"] == p["mode"] == "refit"
        assert p["threshold"] == value and p["surrogate"] == f"surrogate-threshold-{value:g}"
        assert f"equations.md, {p['surrogate']} in {run}" in done.err  # it says what it wrote
        assert printed["label"].startswith(f"model refit of run at threshold {value:g}")
        assert len(printed["terms"]) == latent.active_terms
        refit = load_model(run / p["surrogate"])
        np.testing.assert_array_equal(
            latent.coefficients, LatentModel.from_model(refit).coefficients
        )  # latent_model.json is the refit surrogate's model
        mask = refit.mask.numpy() > 0
        if p["refit_rounds"] == 1:  # one round (the fast budget): exactly |dense xi| >= value
            np.testing.assert_array_equal(mask, expected[value])
        else:  # later rounds only remove terms
            assert not np.any(mask & ~expected[value])
        assert np.all(latent.coefficients[~mask] == 0)
        # what the code guarantees of the refit coefficients: "converged" says whether all
        # kept ones are still at least the threshold after the refit
        assert p["converged"] == bool(np.all(np.abs(latent.coefficients[mask]) >= value))
        assert not np.array_equal(latent.coefficients, deployed.coefficients)
        assert (
            p["one_step_error_dense"]
            == read_run(po_run).metrics["threshold"]["one_step_error_before"]
        )
        masks[value] = mask
    # a larger threshold never keeps more terms: the masks are nested
    assert not np.any(masks[high] & ~masks[low]) and not np.any(deployed_mask & ~masks[high])
    # the run's own threshold is no refit: the deployed model, as training left it
    done = _symctl(capsys, "equations", run, "--threshold", run_threshold, "--format", "json")
    assert done.code == 0 and json.loads(done.out)["mode"] == "deployed"
    again = LatentModel.from_json((run / "latent_model.json").read_text())
    np.testing.assert_array_equal(again.coefficients, deployed.coefficients)
    assert not (run / f"surrogate-threshold-{run_threshold:g}").exists()


# -- symctl run --threshold --baseline -------------------------------------------------------


@pytest.mark.slow
def test_run_with_a_threshold_and_a_baseline(
    po_run, po_baseline_run, tmp_path, capsys, monkeypatch
):
    (value,) = _splitting_thresholds(po_run, 1)
    curves = []  # what the report's learning curve was drawn from, and the figure
    real = figures.plot_learning_curve

    def learning_curve(metrics, baseline=None, **kwargs):
        fig = real(metrics, baseline=baseline, **kwargs)
        curves.append((baseline, fig))
        return fig

    monkeypatch.setattr(figures, "plot_learning_curve", learning_curve)
    out = tmp_path / "run"
    done = _symctl(
        capsys,
        *("run", "burgers-po-k5-paper", "--fast", "--seed", 0, "--out", out),
        *("--threshold", value, "--baseline", po_baseline_run),
    )
    assert done.code == 0, done.err
    # it ends with the run's controllers side by side on the real PDE, then the report
    benchmark = json.loads((out / "benchmark.json").read_text())
    table, report = done.out.rsplit("\n", 2)[0], done.out.rsplit("\n", 2)[1]
    assert report == f"report: {out / 'report' / 'report.md'} and {out / 'report' / 'index.html'}"
    head, columns, *rows = table.splitlines()
    assert head.startswith("per-step reward on the real PDE (burgers-po-k5-paper on burgers-po;")
    assert columns.split()[:3] == ["controller", "nominal", "train"]
    printed = {row.split()[0]: row.split()[1] for row in rows}
    for name, entry in benchmark["controllers"].items():
        if "unavailable" not in entry:
            mean = entry["cases"]["nominal"]["windows"]["train"]["per_step_mean"]
            assert printed[name] == f"{mean:.4g}", name
    assert "[5/5] report done" in done.err

    # --threshold: the latent model every later stage uses is the refit at that threshold
    latent = LatentModel.from_json((out / "latent_model.json").read_text())
    p = latent.provenance
    assert (p["mode"], p["threshold"]) == ("refit", value)
    assert p["surrogate"] == f"surrogate-threshold-{value:g}"
    mask = _mask(out, p["surrogate"])
    assert p["refit_rounds"] == 1  # --fast: one round, so the mask is exactly the rule's
    np.testing.assert_array_equal(mask, _dense_mask_at(out, value))
    assert not np.array_equal(mask, _mask(out, "surrogate"))  # the run's own threshold's
    assert np.all(latent.coefficients[~mask] == 0)
    analysis = json.loads((out / "analysis.json").read_text())
    benchmark = json.loads((out / "benchmark.json").read_text())
    for data in (analysis, benchmark):
        assert data["latent_model"] == {
            "mode": "refit",
            "threshold": value,
            "surrogate": p["surrogate"],
        }
    assert analysis["active_terms"] == latent.active_terms
    md = (out / "report" / "report.md").read_text()
    assert f"The refit sparse model at threshold {value}: {latent.active_terms} active of" in md

    # --baseline: raced as baseline-ppo, which is the baseline run's policy ...
    baseline = read_run(po_baseline_run).metrics
    raced = benchmark["controllers"]["baseline-ppo"]["cases"]
    assert raced["nominal"]["windows"] == baseline["final"]["windows"]
    assert raced["bell"]["windows"] == baseline["final"]["bell"]["windows"]
    rows = [r[:3] for r in report_table(report_section(md, 6)) if r[0] == "baseline-ppo"]
    assert rows == [
        ["baseline-ppo", case, window]
        for case in ("nominal", "bell")
        for window in ("train", "extrapolation")
    ]
    # ... and drawn in the report's learning curve beside the run's own
    ((drawn, fig),) = curves
    assert drawn == baseline
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    for window in baseline["curve"][0]["windows"]:
        line = lines[f"model-free: {window}"]
        x = [point["fom_interactions"] for point in baseline["curve"]]
        y = [point["windows"][window]["per_step_mean"] for point in baseline["curve"]]
        np.testing.assert_array_equal(line.get_xdata(), x)
        np.testing.assert_array_equal(line.get_ydata(), y)
        assert f"dyna: {window}" in lines
    assert (out / "report" / "curve.png").read_bytes()[:4] == b"\x89PNG"


# -- symctl evaluate --protocol paper --------------------------------------------------------


def test_evaluate_paper_protocol_shares_one_initial_condition_and_the_papers_windows(
    tmp_path, capsys
):
    def evaluate_zero(protocol: str, seeds: str) -> dict:
        path = tmp_path / f"{protocol}-{seeds}.json"
        done = _symctl(
            capsys,
            *("evaluate", "--env", "burgers-po", "--controller", "zero"),
            *("--protocol", protocol, "--seeds", seeds, "--json", path),
        )
        assert done.code == 0, done.err
        printed = [line.split()[:4] for line in done.out.splitlines()[2:]]
        windows = ("train", "extrapolation")
        assert printed == [["burgers-po", "zero", protocol, w] for w in windows]
        return json.loads(path.read_text())

    every = ",".join(map(str, SEEDS))
    paper, corrected = evaluate_zero("paper", every), evaluate_zero("corrected", every)
    assert (paper["protocol"], corrected["protocol"]) == ("paper", "corrected")
    assert paper["seeds"] == corrected["seeds"] == list(SEEDS)
    # the paper's windows: rewards 1-19 and 20-98 of the pre-step sequence
    assert {w: v["steps"] for w, v in paper["windows"].items()} == {
        "train": 19,
        "extrapolation": 79,
    }
    assert {w: v["steps"] for w, v in corrected["windows"].items()} == {
        "train": 20,
        "extrapolation": 80,
    }
    # one initial condition for every seed: the zero controller, blind to the seeds' sensor
    # noise, runs one and the same episode five times; the corrected protocol draws five
    for window in paper["windows"].values():
        assert window["per_step_std"] == window["sum_std"] == 0.0
    for window in corrected["windows"].values():
        assert window["per_step_std"] > 0
    # the shared initial condition is the first seed's: another first seed, another episode
    other = evaluate_zero("paper", "123,42")["windows"]["train"]
    assert other["per_step_std"] == 0.0
    assert other["per_step_mean"] != pytest.approx(paper["windows"]["train"]["per_step_mean"])
    # ... and with 42 first, the episode of seed 42 under the corrected protocol, scored on
    # the pre-step reward sequence: its reward k is the corrected reward k - 1 (reward 0, the
    # initial state's cost, is dropped)
    task = evaluation_task("burgers-po")
    rewards = evaluate(make_baseline("zero", task), "burgers-po", (42,), task=task).rewards[0]
    train, extrapolation = paper["windows"]["train"], paper["windows"]["extrapolation"]
    assert train["per_step_mean"] == pytest.approx(rewards[0:19].mean(), rel=1e-12)
    assert extrapolation["sum_mean"] == pytest.approx(rewards[19:98].sum(), rel=1e-12)
    assert corrected["windows"]["train"]["per_step_mean"] != pytest.approx(
        train["per_step_mean"], rel=1e-3
    )


# -- symctl sweep and symctl aggregate -------------------------------------------------------

SPEC = 'presets = ["burgers-po-k5-paper"]\nseeds = [0]\nfast = true\npipeline = false\n'
POINT = "burgers-po-k5-paper/seed-0"

# A full-budget (not --fast) run that is cheap: one PPO update of the model-free preset on a
# coarser grid. The evaluation protocol, and so its five evaluation seeds, is the full one.
TINY_FULL = """\
preset = "burgers-po-baseline"
baseline_updates = 1

[env_overrides]
episode_steps = 10
n_grid = 64

[ppo]
n_samples = 32
n_envs = 4
batch_size = 16
n_epochs = 1
"""


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """``symctl sweep SPEC --out DIR`` of one fast train-only point, with what it printed."""

    def build(path: Path) -> None:
        path.mkdir()
        (path / "sweep.toml").write_text(SPEC)
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            code = main(["sweep", str(path / "sweep.toml"), "--out", str(path / "out")])
        (path / "printed.txt").write_text(printed.getvalue())
        assert code == 0, printed.getvalue()

    path = built_once(tmp_path_factory, "cli-sweep", build)
    return SimpleNamespace(
        spec=path / "sweep.toml", out=path / "out", printed=(path / "printed.txt").read_text()
    )


@pytest.mark.slow  # the shared one-point sweep takes a few seconds to build
def test_sweep_writes_a_run_per_point_and_a_rerun_skips_it(local_sweep, tmp_path, capsys):
    out = local_sweep.out
    assert local_sweep.printed.splitlines() == [
        f"[1/1] {POINT} done",
        f"sweep in {out}: 1 done, 0 skipped, 0 failed",
    ]
    record = json.loads((out / "sweep.json").read_text())
    assert record["engine"] == "local" and record["finished"]
    assert record["spec"] == {
        "presets": ["burgers-po-k5-paper"],
        "seeds": [0],
        "k_dyn": [],
        "architecture": [],
        "threshold": [],
        "fast": True,
        "pipeline": False,
    }
    assert list(record["points"]) == [POINT]
    entry = record["points"][POINT]
    assert entry["status"] == "done" and entry["error"] is None and entry["cpu_s"] > 0
    info = read_run(out / POINT)  # an ordinary finished run directory (train only)
    assert (info.config.name, info.seed, info.fast) == ("burgers-po-k5-paper", 0, True)
    assert not (out / POINT / "latent_model.json").exists()  # pipeline = false

    again = copy_run(out, tmp_path, "sweep")
    before = {f: (again / f).stat().st_mtime_ns for f in _files(again) if f != "sweep.json"}
    done = _symctl(capsys, "sweep", local_sweep.spec, "--out", again)
    assert done.code == 0, done.err
    assert done.out == f"sweep in {again}: 0 done, 1 skipped, 0 failed\n"
    assert done.err == f"[1/1] {POINT} skipped\n"
    assert {f: (again / f).stat().st_mtime_ns for f in before} == before
    assert json.loads((again / "sweep.json").read_text())["points"][POINT]["status"] == "skipped"

    elsewhere = tmp_path / "never"
    refused = _symctl(capsys, "sweep", local_sweep.spec, "--out", elsewhere, "--address", "auto")
    assert refused.code == 2 and "apply to --engine ray only" in refused.err
    assert not elsewhere.exists()


@pytest.mark.slow
def test_aggregate_tabulates_the_runs_and_full_only_leaves_out_fast_ones(
    local_sweep, tmp_path, capsys
):
    tree = copy_run(local_sweep.out, tmp_path, "tree")
    config = tmp_path / "tiny-full.toml"
    config.write_text(TINY_FULL)
    trained = _symctl(capsys, "train", config, "--out", tree / "tiny-full" / "seed-0")
    assert trained.code == 0, trained.err
    runs = {"burgers-po-k5-paper": tree / POINT, "tiny-full": tree / "tiny-full" / "seed-0"}
    metrics = {key: read_run(run).metrics for key, run in runs.items()}
    assert (metrics["burgers-po-k5-paper"]["fast"], metrics["tiny-full"]["fast"]) == (True, False)

    done = _symctl(capsys, "aggregate", tree)
    assert done.code == 0, done.err
    md = (tree / "aggregate.md").read_text()
    assert done.out == md  # prints the table it wrote
    assert (tree / "sample-efficiency.png").read_bytes()[:4] == b"\x89PNG"
    data = json.loads((tree / "aggregate.json").read_text())
    assert list(data["groups"]) == ["burgers-po-k5-paper", "tiny-full"] and data["skipped"] == []
    cost = json.loads((tree / "sweep.json").read_text())["points"][POINT]
    for key, group in data["groups"].items():
        m = metrics[key]
        assert group["runs"] == [str(runs[key].relative_to(tree))] and group["seeds"] == [0]
        assert group["fast"] == m["fast"] and group["fom_interactions"] == m["fom_interactions"]
        for name, window in group["final"]["windows"].items():  # one run: its own numbers
            own = m["final"]["windows"][name]
            assert window["per_step_mean"] == own["per_step_mean"]
            assert window["sum_mean"] == own["sum_mean"]
            assert window["per_step_std"] == 0.0  # the spread over training seeds, of one
        assert group["curve"]["fom_interactions"] == [p["fom_interactions"] for p in m["curve"]]
        train, extrapolation = (
            m["final"]["windows"][w]["per_step_mean"] for w in group["final"]["windows"]
        )
        row = f"| (preset) | 1 | {m['fom_interactions']} | {train:.4g} | {extrapolation:.4g} |"
        assert f"## {key}\n" in md and row in md
    # what sweep.json measured of the sweep's point; the other run was no sweep's
    assert data["groups"]["burgers-po-k5-paper"]["cost"]["cpu_s"]["mean"] == cost["cpu_s"]
    assert "cost" not in data["groups"]["tiny-full"]

    done = _symctl(capsys, "aggregate", tree, "--full-only")
    assert done.code == 0, done.err
    data = json.loads((tree / "aggregate.json").read_text())
    assert list(data["groups"]) == ["tiny-full"]
    assert done.out == (tree / "aggregate.md").read_text()
    assert "## tiny-full\n" in done.out and "burgers-po-k5-paper" not in done.out

    fast_only = copy_run(local_sweep.out, tmp_path, "fast-only")
    done = _symctl(capsys, "aggregate", fast_only, "--full-only")  # nothing left to aggregate
    assert done.code == 2 and done.err.startswith(f"symctl: error: {fast_only} ")
    assert len(done.err.splitlines()) == 1 and not (fast_only / "aggregate.json").exists()


# -- symctl sweep --engine ray --address -----------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head():
    """A one-CPU Ray head started for the test (``ray start --head --block``), its address and
    its temporary directory; stopped afterwards, whatever happened.

    The head is stopped by signalling its own ``ray start`` process, which takes down the
    processes it started; ``ray stop`` would stop every Ray instance of the user on this
    machine (another test's, a developer's). The address is ``IP:PORT`` of its GCS, as
    ``ray start`` prints it (and writes to ``ray_current_cluster`` in its temporary directory
    once the head is up). The ``ray://HOST:PORT`` form needs the Ray Client (``ray[client]``),
    which the ``ray`` extra does not install.

    Ray authenticates a cluster's clients by a token: the head gets a fresh one in
    ``RAY_AUTH_TOKEN`` (never the user's ``~/.ray/auth_token``), and the fixture yields the
    environment a driver needs to connect (``auth``).
    """
    temp = Path(tempfile.mkdtemp(prefix="ray-"))  # short: Ray's socket paths are limited
    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    env = {
        **os.environ,
        **auth,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0",
    }
    command = [
        *(sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block"),
        f"--port={_free_port()}",
        f"--dashboard-agent-listen-port={_free_port()}",
        f"--metrics-export-port={_free_port()}",
        "--num-cpus=1",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--object-store-memory={100 * 2**20}",
        f"--temp-dir={temp}",
    ]
    log = temp / "head.log"
    with log.open("w") as handle:
        head = subprocess.Popen(
            command, stdout=handle, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    try:
        address_file, deadline = temp / "ray_current_cluster", time.monotonic() + 120
        while not address_file.is_file() and head.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert address_file.is_file(), f"the Ray head did not start:\n{log.read_text()[-3000:]}"
        address = address_file.read_text().strip()
        yield SimpleNamespace(address=address, temp=temp, auth=auth)
    finally:
        if head.poll() is None:
            head.send_signal(signal.SIGTERM)
            try:
                head.wait(timeout=60)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):  # its own group: a new session
                    os.killpg(head.pid, signal.SIGKILL)
                head.wait(timeout=30)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_ray_engine_on_a_cluster_by_address_gives_the_local_runs(
    local_sweep, ray_head, tmp_path, capsys
):
    # The driver runs in a process of its own, with the cluster's token, as a user runs it:
    # Ray keeps the first token a process loads, so a driver in this test process would
    # leave the test worker unable to start a local instance of its own later on.
    out = tmp_path / "ray"
    argv = ["sweep", str(local_sweep.spec), "--out", str(out)]
    argv += ["--engine", "ray", "--address", ray_head.address]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", **ray_head.auth}
    code = "import sys; from symctl.cli import main; sys.exit(main(sys.argv[1:]))"
    driver = subprocess.run(
        [sys.executable, "-c", code, *argv], env=env, capture_output=True, text=True, timeout=600
    )
    assert driver.returncode == 0, driver.stderr[-3000:]
    assert driver.stdout.splitlines()[-1] == f"sweep in {out}: 1 done, 0 skipped, 0 failed"
    record = json.loads((out / "sweep.json").read_text())
    assert record["engine"] == "ray" and record["points"][POINT]["status"] == "done"
    # the point ran as a task on the head started here
    logs = list(ray_head.temp.glob("session_*/logs/worker-*"))
    assert any(":task_name:run_point" in p.read_text(errors="replace") for p in logs), logs

    local, remote = local_sweep.out / POINT, out / POINT
    assert _files(remote) == _files(local)
    timed = {"metrics.json", "progress.csv", "MANIFEST.json"}  # hold wall times (or their hashes)
    for name in _files(local):
        if name not in timed:  # the models, the buffer, the config: bitwise the same
            assert (remote / name).read_bytes() == (local / name).read_bytes(), name
    assert timeless(read_run(remote).metrics) == timeless(read_run(local).metrics)
    verify_run(remote)
    # and so the aggregated numbers
    done = _symctl(capsys, "aggregate", out)
    assert done.code == 0, done.err
    remote_groups = json.loads((out / "aggregate.json").read_text())["groups"]
    local_groups = aggregate(local_sweep.out)["groups"]
    assert list(remote_groups) == list(local_groups) == ["burgers-po-k5-paper"]
    numbers = ("final", "curve", "fom_interactions", "seeds", "runs", "benchmark")
    for key in numbers:
        assert (
            remote_groups["burgers-po-k5-paper"][key] == local_groups["burgers-po-k5-paper"][key]
        ), key
