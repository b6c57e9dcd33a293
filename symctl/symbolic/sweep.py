"""Interpretability data: how sparsity trades against accuracy (the plots come with reports).

:func:`threshold_sweep` thresholds copies of a fitted surrogate at each value and records the
number of active terms and the held-out one-step and rollout errors — the Pareto curve from
which a user picks a threshold. With ``refit=False`` the terms are only hidden (a display
threshold: the coefficients that remain are the dense model's); with ``refit=True`` each
copy is sequentially thresholded and refit, as training does.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

from symctl.surrogate.threshold import apply_threshold, threshold
from symctl.symbolic.expressions import term_name

__all__ = ["coefficient_table", "threshold_sweep"]


def threshold_sweep(
    surrogate: Any,
    buffer: Any,
    thresholds: Sequence[float],
    refit: bool = False,
    rounds: int = 1,
) -> list[dict[str, Any]]:
    """Active terms and held-out errors of the surrogate thresholded at each value.

    Parameters
    ----------
    surrogate : Surrogate
        A fitted surrogate (left unchanged: every point works on a copy).
    buffer : TransitionBuffer
        The data whose held-out episodes score each point.
    thresholds : sequence of float
    refit : bool
        Refit with the mask fixed (True) or only hide the terms (False).
    rounds : int
        Threshold-and-refit rounds when ``refit``.

    Returns
    -------
    list of dict
        Per threshold: ``threshold``, ``active_terms``, ``one_step_error``, ``rollout_error``,
        ``refit``.
    """
    points = []
    for value in sorted(float(t) for t in thresholds):
        trial = copy.deepcopy(surrogate)
        model = trial.model_
        if refit:
            threshold(trial, buffer, value, rounds)
        else:
            apply_threshold(model, value)
        one_step, rollout = trial.held_out_errors(buffer)
        points.append(
            {
                "threshold": value,
                "active_terms": int(model.mask.sum()),
                "one_step_error": one_step,
                "rollout_error": rollout,
                "refit": refit,
            }
        )
    return points


def coefficient_table(latent: Any) -> dict[str, Any]:
    """Ξ with its term names and state names: the data of a heatmap.

    Returns
    -------
    dict
        ``terms`` (d names, LaTeX), ``states`` (``z_{x,j}(t+1)``), ``values`` (d x n_state).
    """
    names = [term_name(row, latent.n_state) for row in latent.exponents]
    return {
        "terms": names,
        "states": [f"z_{{x,{j + 1}}}(t+1)" for j in range(latent.n_state)],
        "values": latent.coefficients.tolist(),
    }
