"""Baselines tuned on the ``dev`` seeds: the P controller's gain chosen from a grid.

A tuned baseline is tuned on ``dev`` and reported on ``test``, like every other controller:
:func:`tune_proportional` only ever evaluates on the seeds it is given (``"dev"`` by
default), so the held-out set plays no part in the choice.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from symctl.controllers import ProportionalController
from symctl.errors import UnknownNameError
from symctl.evaluation.protocol import CASES, evaluate, evaluation_task

__all__ = ["GAINS", "TunedGain", "tune_proportional"]

GAINS = (0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0, 15.0, 20.0)
"""The default grid of P gains (5, the protocol's fixed gain, among them)."""


@dataclass(frozen=True)
class TunedGain:
    """The gain a grid search chose, and the score of every gain it tried.

    Attributes
    ----------
    gain : float
        The gain with the best (highest) score.
    scores : dict
        Gain -> per-step reward of ``window``, mean over ``seeds``.
    case, window, seeds : str
        What the scores were measured on.
    """

    gain: float
    scores: dict[float, float]
    case: str
    window: str
    seeds: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the gain, the case, window and seeds, and the grid's scores."""
        grid = [{"gain": g, "per_step_mean": s} for g, s in self.scores.items()]
        return {
            "gain": self.gain,
            "case": self.case,
            "window": self.window,
            "seeds": self.seeds,
            "grid": grid,
        }


def tune_proportional(
    case: str,
    gains: Sequence[float] = GAINS,
    window: str = "train",
    seeds: Sequence[int] | str = "dev",
    **env_overrides: Any,
) -> TunedGain:
    """The P gain of ``gains`` with the best mean per-step reward of ``window`` on ``seeds``.

    Parameters
    ----------
    case : str
        A Burgers key of :data:`~symctl.evaluation.CASES` (FO and PO, each viscosity, are
        tuned separately: each is its own case).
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
    if window not in CASES[case].windows:
        raise UnknownNameError(f"window of {case}", window, CASES[case].windows)
    if isinstance(seeds, str) and seeds == "test":
        raise ValueError("tune on dev seeds, not on the held-out test set")
    values = [float(g) for g in gains]
    if not values or min(values) <= 0:
        raise ValueError(f"gains must be a non-empty grid of positive numbers, got {gains!r}")
    task = evaluation_task(case, **env_overrides)
    scores = {}
    for gain in values:
        controller = ProportionalController.for_task(task, gain)
        result = evaluate(controller, case, seeds, task=task, controller_name=f"p(k={gain:g})")
        scores[gain] = result.windows[window].per_step_mean
    best = max(scores, key=lambda g: scores[g])  # the first of equal scores
    label = seeds if isinstance(seeds, str) else ",".join(str(int(s)) for s in seeds)
    return TunedGain(best, scores, case, window, label)
