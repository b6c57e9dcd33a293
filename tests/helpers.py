"""What several test modules share: run copies, clock-free metrics, warm-up data, the known
system's surrogate settings, a linear task and its exact model, a scalar plant, a reload
check."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from symctl.data import TransitionBuffer
from symctl.data.synthetic import known_system_buffer
from symctl.envs import PDETask
from symctl.envs.rewards import quadratic_reward
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.runs import LoadedRun, load_run, save_run
from symctl.surrogate import AESINDyC, Architecture, LossWeights, Surrogate

__all__ = [
    "KNOWN_ARCH",
    "KNOWN_WEIGHTS",
    "LinearTask",
    "ScalarPlant",
    "copy_run",
    "known_surrogate",
    "known_system_buffer",
    "linear_model",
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


class LinearTask(PDETask):
    """``x' = A x + B u``, fully observed, cost ``|x|^2 + 0.1 |u|^2``: a stand-in real task."""

    def __init__(self, a: Any, b: Any, bound: float, episode_steps: int) -> None:
        self.a, self.b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
        self.solver = self
        n = len(self.a)
        self.state_shape, self.n_obs, self.episode_steps = (n,), n, episode_steps
        self.action_low, self.action_high = np.array([-bound]), np.array([bound])

    def step(self, state, action):
        return state @ self.a.T + action @ self.b.T

    def observe(self, state):
        return state.copy()

    def reward(self, state, action, t):
        return quadratic_reward(state, action, 1.0, 0.1)

    def observation_reward(self, obs, action, t):
        return quadratic_reward(obs, action, 1.0, 0.1)

    def sample_initial_state(self, rng):
        return rng.uniform(-1, 1, self.n_obs)


def linear_model(a: Any, b: Any, decoder_scale: float = 1.0) -> AESINDyC:
    """Identity autoencoders and the latent map ``z' = A z + B u`` (Ξ's linear terms only);
    ``decoder_scale`` scales the state decoder's output."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    n, m = b.shape
    model = AESINDyC(Architecture(n, m, n, m, n, m, activation="identity"))
    with torch.no_grad():
        for ae in (model.state_ae, model.control_ae):
            for layer in (*ae.encoder[::2], *ae.decoder[::2]):
                layer.weight.copy_(torch.eye(layer.weight.shape[0]))
                layer.bias.zero_()
        model.state_ae.decoder[2].weight.mul_(decoder_scale)
        model.xi.zero_()
        model.xi[:n] = torch.tensor(a.T, dtype=torch.float32)  # the terms z_1 .. z_n
        model.xi[-m:] = torch.tensor(b.T, dtype=torch.float32)  # the terms u_1 .. u_m
    return model
