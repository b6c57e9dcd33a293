"""Interpretability figures: Ξ as a heatmap with term names, and the threshold Pareto curve.

Both take the data of :mod:`symctl.symbolic.sweep` (a :class:`LatentModel` or the points of
:func:`~symctl.symbolic.sweep.threshold_sweep`) and return a matplotlib ``Figure``; nothing
is shown or saved here (``fig.savefig(path)`` does that). matplotlib is imported lazily and
uses whatever backend is active (tests and reports use Agg).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from symctl.symbolic.latent_model import LatentModel
from symctl.symbolic.sweep import coefficient_table

__all__ = ["plot_coefficients", "plot_threshold_sweep"]


def plot_coefficients(latent: LatentModel, title: str = "") -> Any:
    """Ξ as a heatmap: one row per library term (named in LaTeX), one column per equation.

    Removed terms are blank; the colour scale is symmetric about zero.
    """
    import matplotlib.pyplot as plt

    table = coefficient_table(latent)
    values = np.array(table["values"], dtype=np.float64)
    shown = np.ma.masked_equal(values, 0.0)
    bound = float(np.max(np.abs(values))) or 1.0
    height = 1.0 + 0.28 * len(table["terms"])
    fig, ax = plt.subplots(figsize=(2.2 + 1.1 * latent.n_state, height), layout="constrained")
    image = ax.imshow(shown, cmap="RdBu_r", vmin=-bound, vmax=bound, aspect="auto")
    ax.set_yticks(range(len(table["terms"])), [f"${t}$" for t in table["terms"]])
    ax.set_xticks(range(latent.n_state), [f"${s}$" for s in table["states"]])
    ax.tick_params(axis="x", labelrotation=30)
    fig.colorbar(image, ax=ax, label=r"$\Xi_{ij}$")
    ax.set_title(title or f"{latent.active_terms} active of {values.size} coefficients")
    return fig


def plot_threshold_sweep(points: Sequence[dict[str, Any]], title: str = "") -> Any:
    """Active terms and held-out errors against the threshold, and the error-terms Pareto curve.

    ``points`` are the records of :func:`~symctl.symbolic.sweep.threshold_sweep`.
    """
    import matplotlib.pyplot as plt

    if not points:
        raise ValueError("plot_threshold_sweep needs at least one point")
    t = np.array([p["threshold"] for p in points], dtype=np.float64)
    terms = np.array([p["active_terms"] for p in points])
    one_step = np.array([p["one_step_error"] for p in points], dtype=np.float64)
    rollout = np.array(
        [np.nan if p["rollout_error"] is None else p["rollout_error"] for p in points]
    )
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4), layout="constrained")
    left.step(t, terms, where="post", color="k")
    positive = t[t > 0]
    if len(positive) and positive.max() / positive.min() > 20:  # thresholds span decades
        left.set_xscale("symlog", linthresh=float(positive.min()))
    left.set_xlabel("threshold")
    left.set_ylabel("active terms", color="k")
    errors = left.twinx()
    errors.plot(t, one_step, "o-", color="C0", label="one-step")
    if np.isfinite(rollout).any():
        errors.plot(t, rollout, "s--", color="C1", label="rollout")
    errors.set_ylabel("held-out error")
    errors.legend(loc="upper left")
    right.plot(terms, one_step, "o-", color="C0", label="one-step")
    if np.isfinite(rollout).any():
        right.plot(terms, rollout, "s--", color="C1", label="rollout")
    for x, y, value in zip(terms, one_step, t, strict=True):
        right.annotate(f"{value:g}", (x, y), textcoords="offset points", xytext=(3, 3))
    right.set_xlabel("active terms")
    right.set_ylabel("held-out error")
    right.legend()
    refit = "refit" if points[0].get("refit") else "terms hidden, no refit"
    fig.suptitle(title or f"sparsity against accuracy ({refit})")
    return fig
