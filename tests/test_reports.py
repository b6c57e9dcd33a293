"""The reports: each names the command that regenerates it, the generated ones regenerate
from their committed JSON, and the superseded ones sit under reports/ablations/ with a verdict."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / "reports"
SCRIPT = re.compile(r"(?:^|[\s(=])((?:\.venv/bin/)?(?:benchmarks|scripts)/[\w/-]+\.(?:py|sh))")
SUBCOMMAND = re.compile(r"(?:^|[\s/])symctl ([a-z][\w-]*)")


def _commands(text: str) -> list[str]:
    """The scripts and ``symctl`` subcommands named inside the code spans of ``text``."""
    found = []
    for span in re.findall(r"`([^`\n]+)`", text):
        found += [m.group(1).removeprefix(".venv/bin/") for m in SCRIPT.finditer(span)]
        found += [f"symctl {m.group(1)}" for m in SUBCOMMAND.finditer(span)]
    return found


def _subcommands() -> set[str]:
    from symctl.cli import build_parser

    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def test_the_command_check_sees_what_it_must():
    text = "see `foo` then benchmarks/model_quality.py `bar`, `results/benchmarks/x.py`"
    assert _commands(text) == []  # outside code spans, or not a path of benchmarks/
    assert _commands("`python benchmarks/oracle.py --report-only`") == ["benchmarks/oracle.py"]
    assert _commands("`symctl run x`, `.venv/bin/symctl nonsense`") == [
        "symctl run",
        "symctl nonsense",
    ]
    assert "run" in _subcommands() and "nonsense" not in _subcommands()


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
        if command.startswith("symctl "):
            assert command.split()[1] in _subcommands(), f"{path.name} names {command}"
        else:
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
        (
            ["benchmarks/quadratic_capacity.py", "--from", "results/quadratic-capacity.json"],
            "quadratic-capacity",
        ),
        (["benchmarks/fit_variants.py", "--from", "results/fit-variants.json"], "fit-variants"),
        (["benchmarks/headroom.py", "--from", "results/headroom.json"], "headroom"),
        (
            ["benchmarks/latent_headroom.py", "--from", "results/latent-headroom.json"],
            "latent-headroom",
        ),
        (
            ["benchmarks/lqg_process_noise.py", "--from", "results/lqg-process-noise.json"],
            "lqg-process-noise",
        ),
        (["benchmarks/estimate_gap.py", "--from", "results/estimate-gap.json"], "estimate-gap"),
        (["benchmarks/results_page.py"], "RESULTS"),
    ],
    ids=[
        "model-quality",
        "output-error-dyna",
        "quadratic-capacity",
        "fit-variants",
        "headroom",
        "latent-headroom",
        "lqg-process-noise",
        "estimate-gap",
        "RESULTS",
    ],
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


@pytest.mark.slow
def test_the_readmes_shell_block_runs_with_fast(tmp_path, capsys):
    """The README's commands are the two scripts; the main job's symctl commands run here with
    a cut budget (``--fast``; the set-up and the test suite are what CI itself runs)."""
    import shlex

    import matplotlib

    from symctl.cli import main

    matplotlib.use("Agg")
    block = re.search(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert block, "the README has no bash block"
    scripts = re.findall(r"^bash (scripts/\S+\.sh)", block.group(1), re.M)
    assert scripts == ["scripts/run.sh", "scripts/test.sh"]
    assert (ROOT / ".ci" / "run").read_text().count("scripts/test.sh") == 1
    commands = [
        shlex.split(line)[1:]
        for line in (ROOT / "scripts" / "run.sh").read_text().splitlines()
        if line.startswith(".venv/bin/symctl ")
    ]
    assert [c[0] for c in commands] == ["baselines", "run"]
    out = tmp_path / "quickstart"
    for argv in commands:
        argv = [str(out) if a == "$run" else a for a in argv if a != "$@"]
        argv += ["--seeds", "42"] if argv[0] == "baselines" else ["--fast"]
        assert main(argv) == 0, argv
    printed = capsys.readouterr().out
    assert "per-step reward on the real PDE (burgers-fo-nu001-k5 on burgers-fo;" in printed
    assert (out / "report" / "report.md").is_file() and (out / "report" / "index.html").is_file()
