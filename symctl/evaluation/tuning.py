"""Baselines tuned on the ``dev`` seeds: a parameter of a classical controller chosen on a grid.

- :func:`tune_proportional`: the P controller's gain, per Burgers case (FO and PO, each
  viscosity, are separate cases).
- :func:`tune_constant`: the constant lid velocity of the Navier--Stokes cavity.
- :func:`tune_lqg`: the process noise of the LQG's Kalman filter, per Burgers case, on
  :data:`TUNING_SEEDS`.

A tuned baseline is tuned on ``dev`` (or on :data:`TUNING_SEEDS`) and reported on ``test``,
like every other controller: the tuners only ever evaluate on the seeds they are given and
refuse the held-out set, so it plays no part in the choice.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from symctl.controllers import (
    ConstantController,
    PhysicsLQG,
    ProportionalController,
    StatelessController,
    empirical_prior,
    initial_prior,
)
from symctl.errors import UnknownNameError
from symctl.evaluation.protocol import CASES, SEEDS, evaluate, evaluation_task

__all__ = [
    "GAINS",
    "LIDS",
    "PROCESS_NOISE",
    "TUNING_SEEDS",
    "Tuned",
    "case_lqg",
    "case_prior",
    "tune_constant",
    "tune_lqg",
    "tune_proportional",
]

GAINS = (0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0)
"""The default grid of P gains (5, the protocol's fixed gain, among them)."""

LIDS = tuple(float(v) for v in np.round(np.arange(-1.0, 5.0 + 1e-9, 0.25), 2))
"""The default grid of constant lid velocities: the action range [-1, 5] in steps of 0.25."""

PROCESS_NOISE = (0.0, 0.003, 0.01, 0.03, 0.1)
"""The default grid of the LQG's process noise variance, in units of the sensor noise's."""

TUNING_SEEDS = tuple(range(1000, 1020))
"""Twenty integer seeds, neither ``dev``'s nor (integers never draw them) ``test``'s.

The LQG's process noise is picked on them: on the bell cases it trades the train window
against the extrapolation, a choice five initial conditions make noisily (the ``dev`` seeds
pick 0.03 there, these twenty 0.01). They are ``benchmarks/latent_headroom.py``'s tuning
initial conditions, so the leaderboard's LQG is the one that benchmark pairs every latent
filter with.
"""


@dataclass(frozen=True)
class Tuned:
    """The value a grid search chose, and the score of every value it tried.

    Attributes
    ----------
    parameter : str
        What was tuned (``"gain"``, ``"lid"``).
    value : float
        The value with the best (highest) score.
    scores : dict
        Value -> per-step reward of ``window``, mean over ``seeds``.
    case, window, seeds : str
        What the scores were measured on.
    real_steps : int
        Real env steps the search took (every value on every seed).
    """

    parameter: str
    value: float
    scores: dict[float, float]
    case: str
    window: str
    seeds: str
    real_steps: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: what was tuned, on what, and the grid's scores."""
        grid = [{self.parameter: v, "per_step_mean": s} for v, s in self.scores.items()]
        return {
            "parameter": self.parameter,
            "value": self.value,
            "case": self.case,
            "window": self.window,
            "seeds": self.seeds,
            "real_steps": self.real_steps,
            "grid": grid,
        }


def _grid_search(
    parameter: str,
    build: Callable[[Any, float], StatelessController],
    case: str,
    grid: Sequence[float],
    window: str,
    seeds: Sequence[int] | str,
    env_overrides: dict[str, Any],
) -> Tuned:
    if window not in CASES[case].windows:
        raise UnknownNameError(f"window of {case}", window, CASES[case].windows)
    if isinstance(seeds, str) and seeds == "test":
        raise ValueError("tune on dev seeds, not on the held-out test set")
    values = [float(v) for v in grid]
    if not values or not all(np.isfinite(values)):
        raise ValueError(f"the {parameter} grid must hold finite numbers, got {grid!r}")
    task = evaluation_task(case, **env_overrides)
    members = SEEDS if isinstance(seeds, str) else tuple(int(s) for s in seeds)
    if isinstance(seeds, str) and seeds != "dev":
        raise UnknownNameError("seed set to tune on", seeds, ["dev"])
    # every value on every seed in one batched evaluation: member g * n + i is value g, seed i
    stacked = _Stacked([build(task, value) for value in values], len(members))
    result = evaluate(stacked, case, members * len(values), task=task)
    start, stop = CASES[case].windows[window]
    per_value = result.rewards[:, start:stop].mean(axis=1).reshape(len(values), len(members))
    scores = {value: float(row.mean()) for value, row in zip(values, per_value, strict=True)}
    steps = result.rewards.size + len(result.seeds) * CASES[case].warmup_steps
    best = max(scores, key=lambda v: scores[v])  # the first of equal scores
    label = seeds if isinstance(seeds, str) else ",".join(map(str, members))
    return Tuned(parameter, best, scores, case, window, label, steps)


class _Stacked(StatelessController):
    """Controller ``g`` acts on rows ``g * n`` to ``(g + 1) * n`` of the batch."""

    def __init__(self, controllers: Sequence[StatelessController], n: int) -> None:
        self.controllers, self.n = list(controllers), n

    def act(self, observation: Any) -> Any:
        """The actions of every controller on its rows."""
        parts = [
            c.act(observation[g * self.n : (g + 1) * self.n])
            for g, c in enumerate(self.controllers)
        ]
        return np.concatenate(parts)


def tune_proportional(
    case: str,
    gains: Sequence[float] = GAINS,
    window: str = "train",
    seeds: Sequence[int] | str = "dev",
    **env_overrides: Any,
) -> Tuned:
    """The P gain of ``gains`` with the best mean per-step reward of ``window`` on ``seeds``.

    Parameters
    ----------
    case : str
        A Burgers key of :data:`~symctl.evaluation.CASES`.
    gains : sequence of float
        The grid, each gain > 0; ties go to the first.
    window : str
        The window scored (a window of the case).
    seeds : sequence of int, or "dev"
        Where to tune; never the ``test`` set.
    **env_overrides
        Task keyword arguments, as for :func:`~symctl.evaluation.evaluate`.
    """
    if case not in CASES or case == "ns":
        raise UnknownNameError("Burgers evaluation case", case, [c for c in CASES if c != "ns"])
    if not len(gains) or min(float(g) for g in gains) <= 0:
        raise ValueError(f"gains must be a non-empty grid of positive numbers, got {gains!r}")
    return _grid_search(
        "gain", ProportionalController.for_task, case, gains, window, seeds, env_overrides
    )


def tune_constant(
    case: str = "ns",
    lids: Sequence[float] = LIDS,
    window: str = "episode",
    seeds: Sequence[int] | str = "dev",
    **env_overrides: Any,
) -> Tuned:
    """The constant lid velocity of ``lids`` with the best mean per-step reward on ``seeds``.

    Parameters are those of :func:`tune_proportional`, for the cavity (``case="ns"``); the
    lids must lie in the env's action range (the env would clip them).
    """
    if case not in CASES or not CASES[case].preset.startswith("ns"):
        raise UnknownNameError("Navier-Stokes evaluation case", case, ["ns"])
    task = evaluation_task(case, **env_overrides)
    low, high = float(task.action_low[0]), float(task.action_high[0])
    if not len(lids) or not all(low <= float(v) <= high for v in lids):
        raise ValueError(f"lids must be a non-empty grid within [{low}, {high}], got {lids!r}")
    return _grid_search(
        "lid", lambda _, v: ConstantController([v]), case, lids, window, seeds, env_overrides
    )


def case_prior(case: str, task: Any) -> tuple[Any, Any]:
    """Mean and covariance of the state a Burgers case's controller starts from.

    The initial states' (:func:`~symctl.controllers.physics.initial_prior`), on a case with a
    warm-up the state's moments after it (:func:`~symctl.controllers.empirical_prior`).
    """
    warmup = CASES[case].warmup_steps
    return empirical_prior(task, warmup) if warmup else initial_prior(task)


def case_lqg(
    case: str, task: Any, process_noise: float = 0.0, prior: tuple[Any, Any] | None = None
) -> PhysicsLQG:
    """The :class:`~symctl.controllers.PhysicsLQG` of a Burgers case on its ``task``.

    Its prior is :func:`case_prior`'s (pass ``prior`` to reuse it); its process noise variance
    is ``process_noise`` times the sensors' noise variance.
    """
    mean, cov = case_prior(case, task) if prior is None else prior
    std = float(np.sqrt(process_noise * float(task.observation_noise_std) ** 2))
    return PhysicsLQG(task, mean, cov, process_noise_std=std)


def tune_lqg(
    case: str,
    process_noise: Sequence[float] = PROCESS_NOISE,
    seeds: Sequence[int] = TUNING_SEEDS,
    prior: tuple[Any, Any] | None = None,
    **env_overrides: Any,
) -> Tuned:
    """The LQG's process noise with the best mean per-step reward over every window.

    The criterion runs over all controlled steps (the train window and the extrapolation):
    where the linearisation is wrong (the bell cases' fronts) process noise buys the train
    window at the extrapolation's cost, so a reference picked on one window would be weak in
    the other (reports/lqg-process-noise.md).

    Parameters
    ----------
    case : str
        A Burgers key of :data:`~symctl.evaluation.CASES`.
    process_noise : sequence of float
        The grid, in units of the sensor noise variance (each >= 0); ties go to the first.
    seeds : sequence of int
        Where to tune: integer seeds (the held-out ``test`` set has none).
    prior : tuple, optional
        :func:`case_prior`'s, if already computed.
    **env_overrides
        Task keyword arguments, as for :func:`~symctl.evaluation.evaluate`.
    """
    if case not in CASES or case == "ns":
        raise UnknownNameError("Burgers evaluation case", case, [c for c in CASES if c != "ns"])
    if isinstance(seeds, str):
        raise ValueError(f"tune the LQG on integer seeds, not on the named set {seeds!r}")
    grid = [float(v) for v in process_noise]
    if not grid or not all(np.isfinite(grid)) or min(grid) < 0:
        raise ValueError(f"process_noise must be a grid of numbers >= 0, got {process_noise!r}")
    members = tuple(int(s) for s in seeds)
    if not members:
        raise ValueError("tune the LQG on at least one seed")
    task = evaluation_task(case, **env_overrides)
    prior = case_prior(case, task) if prior is None else prior
    start = min(a for a, _ in CASES[case].windows.values())
    stop = max(b for _, b in CASES[case].windows.values())
    scores, steps = {}, 0
    for value in grid:
        result = evaluate(case_lqg(case, task, value, prior), case, members, task=task)
        scores[value] = float(result.rewards[:, start:stop].mean())
        steps += result.rewards.size + len(members) * CASES[case].warmup_steps
    best = max(scores, key=lambda v: scores[v])  # the first of equal scores
    label = ",".join(map(str, members))
    return Tuned("process_noise", best, scores, case, "all", label, steps)
