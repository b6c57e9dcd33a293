"""Session fixtures: each fast run the suite needs is trained once, and Hypothesis is seeded.

The run directories are built once per test session, shared by the pytest-xdist workers
through a file lock, and must not be written to: a test that runs a stage on one works on
``helpers.copy_run(run, tmp_path)``. At the end of the session every shared run is checked
against its manifest, so a test that wrote into one fails the session loudly.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib
import pytest
from helpers import built_once
from hypothesis import settings

from symctl.cli import main
from symctl.config import PRESETS
from symctl.rl import TrainResult, train
from symctl.runs import verify_run

# One seeded profile, so that a run of the suite cannot pick new examples on its own; a longer
# search is asked for by name: HYPOTHESIS_PROFILE=explore.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, max_examples=2000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SEED = 0  # the training seed of every shared fast run
SLOW_TIMEOUT_S = 900  # the time limit of a test marked slow (the others: pyproject.toml)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.get_closest_marker("slow") and not item.get_closest_marker("timeout"):
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))


def _symctl(*argv: str) -> None:
    assert main(list(argv)) == 0, f"symctl {' '.join(argv)} failed"


def _shared(
    factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]
) -> Iterator[Path]:
    """:func:`helpers.built_once`, then checked at the end: no test may write into it."""
    path = built_once(factory, name, build)
    files = sorted(str(p.relative_to(path)) for p in path.rglob("*"))
    yield path
    after = sorted(str(p.relative_to(path)) for p in path.rglob("*"))
    assert after == files, f"a test wrote into the shared run {name}; use helpers.copy_run"
    if (path / "MANIFEST.json").exists():
        verify_run(path)


@pytest.fixture(scope="session")
def po_trained() -> TrainResult:
    """``burgers-po-k5-paper`` trained at the cut budget (``--fast``), in memory."""
    return train(PRESETS["burgers-po-k5-paper"], seed=SEED, fast=True)


@pytest.fixture(scope="session")
def po_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The run directory of :func:`po_trained` after ``symctl train``: no later stage."""

    def build(path: Path) -> None:
        assert (
            main(
                ["train", "burgers-po-k5-paper", "--fast", "--seed", str(SEED), "--out", str(path)]
            )
            == 0
        )

    yield from _shared(tmp_path_factory, "po-run", build)


@pytest.fixture(scope="session")
def po_baseline_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """``symctl train burgers-po-baseline --fast``: model-free PPO at the cut budget."""

    def build(path: Path) -> None:
        _symctl("train", "burgers-po-baseline", "--fast", "--seed", str(SEED), "--out", str(path))

    yield from _shared(tmp_path_factory, "po-baseline-run", build)


@pytest.fixture(scope="session")
def po_pipeline(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """``symctl run burgers-po-k5-paper --fast``: every stage, the report included."""

    def build(path: Path) -> None:
        matplotlib.use("Agg")
        assert (
            main(["run", "burgers-po-k5-paper", "--fast", "--seed", str(SEED), "--out", str(path)])
            == 0
        )

    yield from _shared(tmp_path_factory, "po-pipeline", build)


@pytest.fixture(scope="session")
def ns_pipeline(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """``symctl run ns-k5-lat4-paper --fast``: the Navier-Stokes pipeline, every stage."""

    def build(path: Path) -> None:
        matplotlib.use("Agg")
        _symctl("run", "ns-k5-lat4-paper", "--fast", "--seed", str(SEED), "--out", str(path))

    yield from _shared(tmp_path_factory, "ns-pipeline", build)
