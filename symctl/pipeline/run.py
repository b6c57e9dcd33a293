"""The whole pipeline in one call: train, equations, analysis, benchmark, report.

:func:`run_pipeline` is what ``symctl run`` does: each stage reads what the previous one
wrote into the run directory, so any stage can also be rerun on its own
(``symctl equations|analyze|benchmark|report DIR``).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from symctl.config import TrainConfig
from symctl.evaluation import SEEDS

__all__ = ["STAGES", "run_pipeline"]

STAGES = ("train", "equations", "analyze", "benchmark", "report")


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run_pipeline(
    config: TrainConfig,
    out: str | os.PathLike[str],
    seed: int = 0,
    fast: bool = False,
    baseline: str | os.PathLike[str] | None = None,
    threshold: float | None = None,
    say: Callable[[str], None] = _stderr,
    train_progress: Callable[[dict], None] | None = None,
) -> Path:
    """Train ``config`` into ``out`` and run every later stage on it; returns the report dir.

    Parameters
    ----------
    config : TrainConfig
        A Dyna preset or config (the later stages need a latent model).
    out : path
        A new or empty run directory.
    seed : int
        Training seed.
    fast : bool
        Every budget cut (training, one evaluation seed, a short MPC horizon, fewer Newton
        starts): for tests, never for reporting.
    baseline : path, optional
        A model-free run: raced as ``baseline-ppo`` and drawn in the learning curve.
    threshold : float, optional
        Refit the latent model at this threshold instead of the run's.
    say : callable
        Receives one line per stage.
    train_progress : callable, optional
        Training's progress events.
    """
    from symctl.pipeline.control import analyze_run, benchmark_run
    from symctl.pipeline.equations import export_equations
    from symctl.pipeline.report import write_report
    from symctl.rl import train
    from symctl.rl.checkpoint import remove_checkpoints
    from symctl.runs import save_run

    if config.method != "dyna":
        raise ValueError(
            f"{config.name} is a model-free preset: the pipeline needs a latent model; train "
            "it with `symctl train` and pass it as --baseline"
        )
    path = Path(out)
    if path.exists() and any(path.iterdir()):
        raise ValueError(f"{path} is not empty; a run directory is never overwritten")
    seeds, horizon, starts = (SEEDS[:1], 10, 16) if fast else (SEEDS, 20, 64)

    def stage(i: int, name: str, action: Callable[[], object]) -> None:
        tic = time.perf_counter()
        say(f"[{i}/{len(STAGES)}] {name} ...")
        action()
        say(f"[{i}/{len(STAGES)}] {name} done in {time.perf_counter() - tic:.1f} s")

    def train_stage() -> None:
        result = train(config, seed=seed, fast=fast, log_dir=path, progress=train_progress)
        save_run(result, path)
        remove_checkpoints(path)

    stage(1, "train", train_stage)
    stage(2, "equations", lambda: export_equations(path, threshold))
    stage(3, "analyze", lambda: analyze_run(path, n_starts=starts))
    stage(4, "benchmark", lambda: benchmark_run(path, None, seeds, horizon, baseline))
    stage(5, "report", lambda: write_report(path, baseline))
    return path / "report"
