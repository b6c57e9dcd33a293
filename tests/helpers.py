"""What several test modules share: run copies, clock-free metrics, warm-up data, the known
system's surrogate settings, a scalar plant, a reload check."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from symctl.data import TransitionBuffer
from symctl.data.synthetic import known_system_buffer
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.runs import LoadedRun, load_run, save_run
from symctl.surrogate import Architecture, LossWeights, Surrogate

__all__ = [
    "KNOWN_ARCH",
    "KNOWN_WEIGHTS",
    "ScalarPlant",
    "copy_run",
    "known_surrogate",
    "known_system_buffer",
    "real_warmup",
    "reloads_the_same",
    "timeless",
]


def copy_run(run: Path, tmp_path: Path, name: str = "run") -> Path:
    """A private copy of a shared run directory, for a test that writes into it."""
    return Path(shutil.copytree(run, tmp_path / name))


def timeless(data: Any) -> Any:
    """Metrics without what a clock measures (every ``*time_s`` field, at any depth)."""
    if isinstance(data, dict):
        return {k: timeless(v) for k, v in data.items() if not k.endswith("time_s")}
    if isinstance(data, list):
        return [timeless(v) for v in data]
    return data


# The surrogate settings that fit the known system of :mod:`symctl.data.synthetic`.
KNOWN_ARCH = Architecture(64, 2, 2, 2, hidden_state=16, hidden_control=4, activation="tanh")
KNOWN_WEIGHTS = LossWeights(sparsity=1e-3, consistency=1.0, multistep=1.0, horizon=5)


def known_surrogate(**kwargs: Any) -> Surrogate:
    """An unfitted surrogate for the known system; ``kwargs`` override its settings."""
    settings = {"weights": KNOWN_WEIGHTS, "lr": 3e-3, "batch_size": 128, "epochs": 100, "seed": 0}
    return Surrogate(KNOWN_ARCH, **(settings | kwargs))


def real_warmup(task, steps, seed=1):
    """A buffer of ``steps`` random-action real steps (uniform on [-1, 1]), as a warm-up."""
    from symctl.rl.train import _collect

    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0)
    env = PDEVecEnv(task, steps // task.episode_steps)
    env.seed(seed)
    act = lambda obs, starts: rng.uniform(-1, 1, (len(obs), task.n_actions))  # noqa: E731
    _collect(env, task.episode_steps, act, buffer, warmup=True)
    return buffer


class ScalarPlant:
    """``z' = 0.9 z + 0.1 u`` observed without change: a plant for the closed-loop algebra."""

    n_actions = 1

    def step(self):
        return lambda z, u: 0.9 * np.asarray(z) + 0.1 * np.asarray(u)

    def decode(self, z):
        return np.atleast_1d(np.asarray(z, np.float64))


def reloads_the_same(result, directory, case) -> LoadedRun:
    """Save a trained run, load it back, and check both evaluate alike on ``case``."""
    save_run(result, directory)
    run = load_run(directory)
    task = evaluation_task(case)
    again = evaluate(run.controller, case, seeds=(42,), task=task)
    original = evaluate(result.controller, case, seeds=(42,), task=task)
    np.testing.assert_array_equal(again.rewards, original.rewards)
    return run
