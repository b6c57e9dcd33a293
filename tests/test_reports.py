"""The reports: each names the command that regenerates it, the generated ones regenerate
from their committed JSON, and the superseded ones sit under reports/ablations/ with a verdict."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / "reports"
# a command in backticks: a script of benchmarks/ or scripts/, or a symctl subcommand
COMMAND = re.compile(r"`[^`\n]*?((?:benchmarks|scripts)/[\w/-]+\.(?:py|sh)|symctl [a-z-]+)[^`\n]*`")


def _commands(text: str) -> list[str]:
    return [m.group(1) for m in COMMAND.finditer(text)]


@pytest.mark.parametrize(
    "path",
    [*sorted(REPORTS.glob("*.md")), *sorted(REPORTS.glob("*/report.md"))],
    ids=lambda p: str(p.relative_to(REPORTS)),
)
def test_every_current_report_names_a_command_that_exists(path):
    head = "\n".join(path.read_text().splitlines()[:5])  # named where a reader starts
    commands = _commands(head)
    assert commands, f"{path.name}: no regenerating command in its first lines"
    for command in commands:
        if not command.startswith("symctl "):
            assert (ROOT / command).is_file(), f"{path.name} names {command}, which is missing"


def test_every_ablation_has_a_verdict_and_a_row_in_the_index():
    index = (REPORTS / "ablations" / "README.md").read_text()
    pages = sorted(p for p in (REPORTS / "ablations").glob("*.md") if p.name != "README.md")
    assert pages
    for page in pages:
        assert page.read_text().startswith("> **Verdict.** "), page.name
        assert f"]({page.name})" in index, f"{page.name} is not in reports/ablations/README.md"


@pytest.mark.parametrize(
    "argv, committed",
    [
        (["benchmarks/model_quality.py", "--from", "results/model-quality.json"], "model-quality"),
        (
            ["benchmarks/output_error_dyna.py", "--from", "results/output-error-dyna.json"],
            "output-error-dyna",
        ),
        (["benchmarks/results_page.py"], "RESULTS"),
    ],
    ids=["model-quality", "output-error-dyna", "RESULTS"],
)
def test_generated_reports_regenerate_from_their_committed_json(argv, committed, tmp_path):
    out = tmp_path / f"{committed}.md"
    subprocess.run([sys.executable, *argv, "--markdown", str(out)], cwd=ROOT, check=True)
    assert out.read_text() == (REPORTS / f"{committed}.md").read_text()


def test_the_oracle_report_regenerates_from_its_json(tmp_path):
    out = tmp_path / "oracle.md"
    argv = ["benchmarks/oracle.py", "--report-only", "--report", str(out)]
    subprocess.run([sys.executable, *argv], cwd=ROOT, check=True)
    assert out.read_text() == (REPORTS / "oracle.md").read_text()


def test_every_relative_link_of_the_docs_and_reports_resolves():
    pages = [*ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md"), *REPORTS.rglob("*.md")]
    broken = [
        f"{page.relative_to(ROOT)} -> {target}"
        for page in pages
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
        if not target.startswith(("http://", "https://", "mailto:"))
        and not (page.parent / target).exists()
    ]
    assert not broken, broken
