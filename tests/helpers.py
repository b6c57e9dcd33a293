"""What several test modules share: warm-up data, a scalar plant, a reload check."""

from __future__ import annotations

import numpy as np

from symctl.data import TransitionBuffer
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.runs import LoadedRun, load_run, save_run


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
