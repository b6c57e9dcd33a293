"""The one-command pipeline and its report, read back by a real headless browser."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import matplotlib
import matplotlib.image
import pytest

from symctl.cli import main
from symctl.pipeline.report import SECTIONS
from symctl.symbolic import LatentModel

ARTIFACTS = Path(
    os.environ.get("SYMCTL_TEST_ARTIFACTS", Path(__file__).resolve().parents[2] / "test-artifacts")
)


@pytest.fixture(scope="module")
def burgers_run(tmp_path_factory):
    matplotlib.use("Agg")
    out = tmp_path_factory.mktemp("pipeline") / "run"
    assert main(["run", "burgers-po-k5", "--fast", "--out", str(out), "--seed", "2"]) == 0
    return out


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


def test_the_fast_pipeline_writes_every_stage_and_section(burgers_run):
    for name in ("metrics.json", "latent_model.json", "equations.tex", "analysis.json"):
        assert (burgers_run / name).is_file(), name
    data = json.loads((burgers_run / "benchmark.json").read_text())
    assert {"ppo", "nmpc", "lmpc", "lqr", "zero", "p"} == set(data["controllers"])
    _check_report(burgers_run)


def test_the_html_report_renders_offline_in_chromium(burgers_run):
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium")
    assert chromium, "Chromium missing: scripts/system-packages.sh installs it"
    latent = LatentModel.from_json((burgers_run / "latent_model.json").read_text())
    page_path = burgers_run / "report" / "index.html"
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


def test_navier_stokes_pipeline_has_the_velocity_field(tmp_path):
    matplotlib.use("Agg")
    out = tmp_path / "ns"
    assert main(["run", "ns-k5-lat4", "--fast", "--out", str(out)]) == 0
    _check_report(out)
    assert (out / "report" / "velocity-ppo.png").is_file()


def test_run_refuses_model_free_presets_and_missing_stages(tmp_path, capsys, burgers_run):
    assert main(["run", "burgers-po-baseline", "--fast", "--out", str(tmp_path / "x")]) == 2
    assert "model-free preset" in capsys.readouterr().err
    partial = shutil.copytree(burgers_run, tmp_path / "partial")
    (partial / "benchmark.json").unlink()
    assert main(["report", str(partial)]) == 2
    assert f"run `symctl benchmark {partial}`" in capsys.readouterr().err
