"""The one-command pipeline and its report, read back by a real headless browser."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import matplotlib
import matplotlib.image
import numpy as np
import pytest
from helpers import check_benchmark_table, copy_run, prints, report_section, report_table

from symctl.cli import main
from symctl.pipeline.report import SECTIONS
from symctl.symbolic import LatentModel
from symctl.symbolic.expressions import term_name

ARTIFACTS = Path(
    os.environ.get("SYMCTL_TEST_ARTIFACTS", Path(__file__).resolve().parents[2] / "test-artifacts")
)


def _check_report(run: Path) -> None:
    report = run / "report"
    md = (report / "report.md").read_text()
    page = (report / "index.html").read_text()
    for i, title in enumerate(SECTIONS, 1):
        assert f"## {i}. {title}" in md and f"<h2>{i}. {title}</h2>" in page
    figures = re.findall(r"\]\(([^)]+\.png)\)", md)
    assert len(figures) >= 6
    for name in figures:
        image = matplotlib.image.imread(report / name)
        assert image.ndim == 3 and min(image.shape[:2]) > 100, name
    assert page.count("data:image/png;base64,") == len(figures)
    assert "<script" not in page and "http" not in page.replace("http-equiv", "")


def test_the_fast_pipeline_writes_every_stage_and_section(po_pipeline):
    for name in ("metrics.json", "latent_model.json", "equations.tex", "analysis.json"):
        assert (po_pipeline / name).is_file(), name
    data = json.loads((po_pipeline / "benchmark.json").read_text())
    assert {"ppo", "nmpc", "lmpc", "lqr", "zero", "p"} == set(data["controllers"])
    _check_report(po_pipeline)
    md = (po_pipeline / "report" / "report.md").read_text()
    floor = re.search(r"their noise alone accounts for ([0-9.]+), what a model", md)
    assert floor is not None and 0 < float(floor.group(1)) <= 1  # Burgers has sensor noise


def test_the_html_report_renders_offline_in_chromium(po_pipeline):
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium")
    assert chromium, "Chromium missing: scripts/system-packages.sh installs it"
    latent = LatentModel.from_json((po_pipeline / "latent_model.json").read_text())
    page_path = po_pipeline / "report" / "index.html"
    flags = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]
    flags += ["--disable-component-update", "--disable-sync", "--no-first-run"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=flags)
        context = browser.new_context(offline=True)
        requests: list[str] = []
        context.route(
            "**/*",
            lambda route: (
                route.continue_()
                if route.request.url.startswith(("file:", "data:"))
                else (requests.append(route.request.url), route.abort())[1]
            ),
        )
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(page_path.as_uri(), wait_until="load")
        rendered = page.evaluate(
            """() => Array.from(document.querySelectorAll('math[display="block"]')).filter(
                m => getComputedStyle(m).display.includes('math')
                     && m.getBoundingClientRect().height > 0
                     && m.getBoundingClientRect().width > 0).length"""
        )
        text = page.evaluate("() => document.body.innerText")
        images = page.evaluate(
            "() => Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0).length"
        )
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "report-burgers.png"), full_page=True)
        browser.close()
    assert errors == [] and requests == []
    assert rendered == latent.n_state  # every equation rendered as MathML, none dropped
    assert "$$" not in text and "\\begin" not in text and "z_{x" not in text
    assert images == page_path.read_text().count("data:image/png;base64,")
    assert (ARTIFACTS / "report-burgers.png").stat().st_size > 10_000


def test_navier_stokes_pipeline_has_the_velocity_field(ns_pipeline):
    _check_report(ns_pipeline)
    assert (ns_pipeline / "report" / "velocity-ppo.png").is_file()


def test_run_refuses_model_free_presets_and_missing_stages(tmp_path, capsys, po_pipeline):
    assert main(["run", "burgers-po-baseline", "--fast", "--out", str(tmp_path / "x")]) == 2
    assert "model-free preset" in capsys.readouterr().err
    partial = copy_run(po_pipeline, tmp_path, "partial")
    (partial / "benchmark.json").unlink()
    assert main(["report", str(partial)]) == 2
    assert f"run `symctl benchmark {partial}`" in capsys.readouterr().err


# -- every number the report prints is the one its JSON holds ------------------------------


def _check_analysis_table(md: str, analysis: dict) -> None:
    section = report_section(md, 5)
    points = analysis["equilibria"] or [analysis["fallback"]]
    rows = report_table(section)
    assert len(rows) == len(points)
    for row, e in zip(rows, points, strict=True):
        z = row[1].strip("[]").split(", ")
        assert len(z) == len(e["z"]) and all(map(prints, z, e["z"])), row[1]
        assert prints(row[2], e.get("residual")) and prints(row[3], e["spectral_radius"])
        assert row[4] == str(e["stable"]).lower()
        assert row[5:7] == [f"{e['ctrb_rank']}/{len(e['z'])}", f"{e['obsv_rank']}/{len(e['z'])}"]
        if e.get("lqr_gain") is None:
            assert row[7].startswith("n/a")
        else:
            gain = [r.split(", ") for r in row[7].split("; ")]
            assert np.shape(gain) == np.shape(e["lqr_gain"])
            assert all(map(prints, np.ravel(gain), np.ravel(e["lqr_gain"]))), row[7]
        assert prints(row[8], e.get("closed_loop_spectral_radius"))
    loop = analysis["ppo_closed_loop"]
    radius = re.search(r"linearised at the first point: spectral radius (\S+) \((\w+)\)", section)
    assert radius and prints(radius.group(1), loop["spectral_radius"])
    assert radius.group(2) == ("stable" if loop["stable"] else "unstable")


def _check_equations(md: str, latent: LatentModel) -> None:
    section = report_section(md, 2)
    p = latent.provenance
    head = re.search(r"threshold (\S+): (\d+) active of (\d+) coefficients", section)
    assert head and float(head.group(1)) == p["threshold"]
    assert (int(head.group(2)), int(head.group(3))) == (
        latent.active_terms,
        latent.coefficients.size,
    )
    errors = re.search(r"one-step error (\S+) against the dense model's (\S+);", section)
    assert errors and prints(errors.group(1), p["one_step_error_sparse"])
    assert prints(errors.group(2), p["one_step_error_dense"])
    names = [term_name(row, latent.n_state, "(t)", " ") for row in latent.exponents]
    equations = re.findall(r"\$\$\nz_\{x,(\d+)\}\(t\+1\) = (.*)\n\$\$", section)
    assert [int(j) for j, _ in equations] == list(range(1, latent.n_state + 1))
    for j, rhs in equations:
        column = latent.coefficients[:, int(j) - 1]
        expected = {n: round(float(c), 3) for n, c in zip(names, column, strict=True) if c != 0}
        assert _printed_terms(rhs) == expected, rhs


def _printed_terms(rhs: str) -> dict[str, float]:
    """``{term: coefficient}`` of one printed right-hand side, such as
    ``- 0.240\\,z_{u,1}(t) + 1.000\\,z_{x,1}(t)\\,z_{x,2}(t)`` (``0`` has no terms)."""
    terms = {}
    for part in [] if rhs == "0" else re.split(r" (?=[+-] )", rhs):
        match = re.fullmatch(r"([+-] )?(\d+\.\d+)\\,(.+)", part)
        assert match, part
        sign, value, factors = match.groups()
        name = factors.replace("\\,", " ")
        terms[name] = -float(value) if sign and sign.startswith("-") else float(value)
    return terms


@pytest.mark.parametrize("fixture", ["po_pipeline", "ns_pipeline"])
def test_every_number_the_report_prints_is_its_jsons(fixture, request):
    run = request.getfixturevalue(fixture)
    md = (run / "report" / "report.md").read_text()
    benchmark = json.loads((run / "benchmark.json").read_text())
    analysis = json.loads((run / "analysis.json").read_text())
    latent = LatentModel.from_json((run / "latent_model.json").read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    run_table = dict(report_table(report_section(md, 1)))
    assert run_table["real-env interactions for training"] == f"{metrics['fom_interactions']:,}"
    assert run_table["wall time"] == f"{metrics['wall_time_s']:.1f} s"
    assert (
        run_table["training seed"] == str(metrics["seed"])
        and run_table["preset"] == metrics["preset"]
    )
    _check_equations(md, latent)
    _check_analysis_table(md, analysis)
    check_benchmark_table(md, benchmark, (run / "report" / "index.html").read_text())


def test_the_report_checks_see_a_changed_number(po_pipeline):
    md = (po_pipeline / "report" / "report.md").read_text()
    benchmark = json.loads((po_pipeline / "benchmark.json").read_text())
    row = report_table(report_section(md, 6))[0]
    mean = row[3].split(" ± ")[0]
    changed = mean[:-1] + str((int(mean[-1]) + 1) % 10)  # the last digit, one up
    with pytest.raises(AssertionError):
        check_benchmark_table(
            md.replace(f"| {row[3]} |", f"| {changed} ± {row[3].split(' ± ')[1]} |", 1), benchmark
        )


def test_the_noise_floor_is_what_noise_alone_adds_to_the_held_out_error():
    from types import SimpleNamespace

    from symctl.data import TransitionBuffer
    from symctl.pipeline.report import _noise_floor

    rng = np.random.default_rng(0)
    clean = rng.normal(0.0, 1.0, (4001, 8))  # unit variance per sensor
    noisy = clean + rng.normal(0.0, 0.5, clean.shape)
    buffer = TransitionBuffer(n_obs=8, n_actions=1)
    buffer.add_episode(noisy, np.zeros((4000, 1)), warmup=True)
    floor = _noise_floor(buffer, SimpleNamespace(observation_noise_std=0.5))
    assert floor == pytest.approx(0.25 / 1.25, rel=0.03)  # sigma^2 / (signal + noise)
    assert _noise_floor(buffer, SimpleNamespace(observation_noise_std=0.0)) is None
