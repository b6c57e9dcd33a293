"""Where the wall time of a Dyna run and of its pipeline goes (a benchmark, not a test).

Run: ``.venv/bin/python benchmarks/dyna_breakdown.py [PRESET] [--seed S]`` (default the
recommended nu = 0.01 FO preset, ``burgers-fo-nu001-k5``; a few minutes on 2 cores).

Runs ``symctl run PRESET`` (train, equations, analyze, benchmark, report) into a temporary
directory with timers around the parts of training and of the benchmark, and prints a
Markdown table (each part's calls, their total and their median wall time). Each call is
charged to the outermost timed part it runs in (a refit inside the thresholding counts as
thresholding), so the parts add up to at most the stage; the rest of the stage is "other".

Training parts: the real env's collections (``_collect``: warm-up and on-policy steps, with
the policy's actions), PPO's rollouts on the surrogate (``collect_rollouts``) and its
gradient updates (``PPO.train``), the surrogate refits, the thresholding, the Kalman
filter's fits, the evaluations of the policy on the real env (``_Run.record`` and
``_Run.finish``) and the checkpoints. Benchmark parts: each controller's evaluation.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

import stable_baselines3

import symctl.pipeline.control as control
import symctl.rl._run as run_module
from symctl.config import PRESETS
from symctl.pipeline.run import run_pipeline
from symctl.surrogate import Surrogate

# (``symctl.rl.train`` the attribute is the function that ``symctl.rl`` exports)
train_module = importlib.import_module("symctl.rl.train")

DURATIONS: dict[str, list[float]] = defaultdict(list)  # every call's wall time, by part
_active: list[str] = []


def timed(key: str | Callable[..., str], function: Callable[..., Any]) -> Callable[..., Any]:
    """``function`` charging its wall time to ``key`` (or ``key(*args)``) when outermost."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if _active:
            return function(*args, **kwargs)
        name = key(*args, **kwargs) if callable(key) else key
        _active.append(name)
        tic = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            DURATIONS[name].append(time.perf_counter() - tic)
            _active.pop()

    return wrapper


def instrument() -> None:
    """Put the timers in place (module attributes and class methods)."""
    for module, attr, key in (
        (train_module, "_collect", "train: real env collections"),
        (train_module, "threshold", "train: thresholding"),
        (train_module, "fit_observer", "train: Kalman filter fits"),
    ):
        setattr(module, attr, timed(key, getattr(module, attr)))
    ppo = stable_baselines3.PPO
    for cls, attr, key in (
        (ppo, "collect_rollouts", "train: PPO rollouts on the surrogate"),
        (ppo, "train", "train: PPO gradient updates"),
        (Surrogate, "fit", "train: surrogate fits"),
        (run_module._Run, "record", "train: evaluations on the real env"),
        (run_module._Run, "finish", "train: evaluations on the real env"),
        (run_module._Run, "checkpoint", "train: checkpoints"),
    ):
        setattr(cls, attr, timed(key, getattr(cls, attr)))

    def controller(*args: Any, **kwargs: Any) -> str:
        return f"benchmark: {args[4] if len(args) > 4 else kwargs.get('name', '?')}"

    control.evaluate = timed(controller, control.evaluate)


def _share(part: float, whole: float) -> str:
    return f"{part / whole:.0%}" if whole > 0 else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("preset", nargs="?", default="burgers-fo-nu001-k5")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    instrument()
    stages: dict[str, float] = {}

    def say(line: str) -> None:
        if " done in " in line:
            name, seconds = line.split("] ", 1)[1].split(" done in ")
            stages[name] = float(seconds.removesuffix(" s"))

    with tempfile.TemporaryDirectory() as out:
        tic = time.perf_counter()
        run_pipeline(PRESETS[args.preset], f"{out}/run", seed=args.seed, say=say)
        total = time.perf_counter() - tic
    print(f"`symctl run {args.preset} --seed {args.seed}`: {total:.1f} s\n")
    print("| part | calls | wall time | median call | share of its stage |")
    print("|---|---|---|---|---|")
    for stage, seconds in stages.items():
        parts = {k: sum(v) for k, v in DURATIONS.items() if k.startswith(f"{stage}: ")}
        for name, value in sorted(parts.items(), key=lambda kv: -kv[1]):
            calls, median = len(DURATIONS[name]), statistics.median(DURATIONS[name])
            share = _share(value, seconds)
            print(f"| {name} | {calls} | {value:.1f} s | {median:.2f} s | {share} |")
        rest = seconds - sum(parts.values())
        label = f"{stage}: other" if parts else f"{stage} (whole stage)"
        print(f"| {label} | | {rest:.1f} s | | {_share(rest, seconds)} |")


if __name__ == "__main__":
    main()
