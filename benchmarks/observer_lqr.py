r"""What memory is worth on Burgers: filters with a linear feedback, against the P controller.

Run on demand (about a minute)::

    .venv/bin/python benchmarks/observer_lqr.py --markdown reports/ablations/observer-lqr.md

Two kinds of rows, each on the evaluation protocol (seeds 42, 123, 789, 2024, 5678):

- ``physics``: a Kalman filter on the sensor mean that knows the physics (the spatial mean
  moves by ``dt`` times the mean action per step, with nothing else acting on it) and
  applies ``u = -gain * m_hat`` on every actuator: what memory of the mean alone gives.
- ``fitted``: the observer of ``[ppo] observer = true`` (:func:`symctl.rl.observer.
  fit_observer`, dimension ``k``) fitted to ``steps`` random-action real steps, with the
  LQR gain of its own model for the stage cost ``100 |x|^2 + 0.01 |u|^2`` (the state cost
  mapped into the projection), regulating the projection to zero; and the same gain on the
  unfiltered projection (``memoryless``).

The P controller (gain 5) is the bar. The fitted rows are what a model-based controller
could do with the data of a run's random warm-up.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import scipy.linalg

from symctl.controllers import ProportionalController
from symctl.data import TransitionBuffer
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.rl.observer import LinearObserver, ObservedController, fit_observer
from symctl.rl.train import _collect


class MeanFilter:
    """A Kalman filter on the sensor mean with the known actuator gain; ``u = -gain m_hat``."""

    def __init__(self, task, gain: float) -> None:
        self.gain, self.n_actions = gain, task.n_actions
        self.dt = task.solver.control_dt
        self.r = task.observation_noise_std**2 / task.n_obs  # the mean of the noisy sensors
        self.prior = 1 / 3 / task.solver.n_grid  # the mean of n i.i.d. U[-1, 1] values
        self.low, self.high = task.action_low, task.action_high

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """The action on the filtered mean; the state is the estimate, its variance, action."""
        y = obs.mean(1)
        if state is None:
            m, p = np.zeros(len(obs)), np.full(len(obs), self.prior)
        else:
            m, p, u = state
            m = m + self.dt * u  # the mean action, as every actuator gets the same
        k = p / (p + self.r)
        m, p = m + k * (y - m), (1 - k) * p
        u = np.clip(-self.gain * m, self.low[0], self.high[0])
        return np.tile(u[:, None], (1, self.n_actions)), (m, p, u)


class Feedback:
    """``u = -L y`` on the filter's estimate, or with ``observer`` on the raw projection."""

    def __init__(self, gain: np.ndarray, task, observer: LinearObserver | None = None) -> None:
        self.l, self.observer = gain, observer
        self.low, self.high = task.action_low, task.action_high

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """The feedback on ``obs`` (an estimate, or an observation to project)."""
        y = obs if self.observer is None else self.observer.measure(obs)
        return np.clip(-y @ self.l.T, self.low, self.high), None


def random_steps(task, steps: int, seed: int = 1) -> TransitionBuffer:
    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0)
    env = PDEVecEnv(task, steps // task.episode_steps)
    env.seed(seed)

    def act(obs, starts):
        return rng.uniform(-1, 1, (len(obs), task.n_actions))

    _collect(env, task.episode_steps, act, buffer, warmup=True)
    return buffer


def lqr_gain(observer: LinearObserver, n_actions: int) -> np.ndarray:
    cost = 100 * (observer.directions * observer.scale**2) @ observer.directions.T
    weight = 0.01 * np.eye(n_actions)
    a, b = observer.a, observer.b
    s = scipy.linalg.solve_discrete_are(a, b, cost, weight)
    return np.linalg.solve(weight + b.T @ s @ b, b.T @ s @ a)


def rows() -> list[str]:
    lines = [
        "| case | nu | controller | train | extrapolation |",
        "|---|---|---|---|---|",
    ]

    def add(case, nu, name, controller, task):
        r = evaluate(controller, case, task=task)
        train, extra = (r.windows[w].per_step_mean for w in ("train", "extrapolation"))
        lines.append(f"| {case} | {nu} | {name} | {train:.2f} | {extra:.2f} |")

    for case, nu in (("burgers-fo", 1.0), ("burgers-po", 1.0), ("burgers-fo", 0.01)):
        task = make_task(case, nu=nu)[0]
        evaluation = evaluation_task(case, nu=nu)
        add(case, nu, "P (gain 5)", ProportionalController.for_task(evaluation), evaluation)
        if nu == 1.0:
            for gain in (5.0, 20.0):
                add(case, nu, f"physics, gain {gain:g}", MeanFilter(evaluation, gain), evaluation)
        for k, steps in [(2, 200), (2, 1000), (2, 2400)] if nu == 1 else [(2, 1000), (4, 1000)]:
            observer = fit_observer(random_steps(task, steps), k, task.observation_noise_std)
            gain = lqr_gain(observer, task.n_actions)
            filtered = ObservedController(Feedback(gain, evaluation), observer)
            add(case, nu, f"fitted, k = {k}, {steps} steps", filtered, evaluation)
            memoryless = Feedback(gain, evaluation, observer)
            add(case, nu, f"… memoryless, k = {k}, {steps} steps", memoryless, evaluation)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    lines = rows()
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
