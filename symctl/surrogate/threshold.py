r"""Sequential thresholding of the latent model (the sparse model is the model that is used).

The paper only hid :math:`|\Xi_{ij}| < 0.15` when printing its equations. Here thresholding
sets the model's mask: every coefficient below the threshold is zeroed and frozen at zero,
the model is refit with the mask fixed, and the two steps repeat for a few rounds (or until
the mask no longer changes), as in sequentially thresholded least squares. The result is the
model that drives the surrogate env, the MPC and the analysis from then on. Columns whose
structure is imposed (the conserved mean's, ``Architecture(conserved_mean=True)``) keep
their mask: they hold no term to discover. Terms removed stay removed: thresholding again at
a lower value keeps the current mask (re-thresholding a finished run from its dense model is
the job of the run directory). A surrogate of ``epochs = 0`` (a data-driven initialisation
kept as the model) has no gradient steps to refit with: its thresholding is one cut of the
coefficients, the remaining ones as they were estimated on all terms. With
``warm_start_refits`` off, a later refit starts from the initialisation again, with every
term (the Dyna loop thresholds after its last refit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from symctl.data.buffer import TransitionBuffer
from symctl.errors import NotFittedError

__all__ = ["ThresholdResult", "apply_threshold", "sparsity_mask", "threshold"]


def sparsity_mask(
    coefficients: Any, threshold: float, mask: Any = None, fixed_columns: tuple[int, ...] = ()
) -> np.ndarray:
    """The mask that keeps coefficients with ``|xi| >= threshold`` (within an existing mask).

    Parameters
    ----------
    coefficients : array_like, shape (d, n)
    threshold : float
        Non-negative threshold.
    mask : array_like of bool, shape (d, n), optional
        Terms already removed stay removed.
    fixed_columns : tuple of int
        Columns whose mask is kept as it is (an imposed structure,
        :attr:`~symctl.surrogate.model.AESINDyC.fixed_columns`); they need ``mask``.

    Returns
    -------
    ndarray of bool, shape (d, n)
    """
    if threshold < 0:
        raise ValueError(f"threshold must be >= 0, got {threshold}")
    xi = np.asarray(coefficients, dtype=np.float64)
    keep = np.abs(xi) >= threshold
    if mask is None:
        if fixed_columns:
            raise ValueError("fixed columns keep the existing mask: pass mask")
        return keep
    mask = np.asarray(mask, dtype=bool)
    keep &= mask
    keep[:, list(fixed_columns)] = mask[:, list(fixed_columns)]
    return keep


@dataclass(frozen=True)
class ThresholdResult:
    """What :func:`threshold` did.

    Attributes
    ----------
    threshold : float
    rounds : int
        Threshold-and-refit rounds run.
    mask : ndarray of bool, shape (d, n_latent_state)
        The final mask.
    active_terms : list of int
        Number of active coefficients before thresholding and after each round.
    one_step_error_before, one_step_error_after : float
        Held-out one-step errors of the dense and of the sparse model.
    rollout_error_before, rollout_error_after : float or None
        Held-out rollout errors of the dense and of the sparse model.
    converged : bool
        Whether every remaining coefficient outside the fixed columns is at least the
        threshold after the last refit (otherwise the rounds ran out first).
    """

    threshold: float
    rounds: int
    mask: np.ndarray
    active_terms: list[int]
    one_step_error_before: float
    one_step_error_after: float
    rollout_error_before: float | None
    rollout_error_after: float | None
    converged: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the mask as nested lists of 0/1)."""
        return {
            "threshold": self.threshold,
            "rounds": self.rounds,
            "mask": self.mask.astype(int).tolist(),
            "active_terms": self.active_terms,
            "one_step_error_before": self.one_step_error_before,
            "one_step_error_after": self.one_step_error_after,
            "rollout_error_before": self.rollout_error_before,
            "rollout_error_after": self.rollout_error_after,
            "converged": self.converged,
        }


def apply_threshold(model: Any, value: float) -> np.ndarray:
    """Mask ``model``'s coefficients below ``value`` in place, within its mask; the new mask.

    :func:`sparsity_mask` of the model's coefficients, its mask and its fixed columns; the
    masked entries of Xi are zeroed too, so a refit starts from the masked model, and Xi is
    projected onto the model's constraints with the new mask
    (:meth:`~symctl.surrogate.model.AESINDyC.project_coefficients`).

    Parameters
    ----------
    model : AESINDyC
    value : float
        The threshold on ``|xi|``.

    Returns
    -------
    ndarray of bool, shape (d, n)
    """
    mask = sparsity_mask(
        model.coefficients.detach().numpy(), value, model.mask.numpy() > 0, model.fixed_columns
    )
    with torch.no_grad():
        model.mask.copy_(torch.from_numpy(mask.astype(np.float32)))
        model.xi.mul_(model.mask)
    model.project_coefficients()
    return mask


def threshold(
    surrogate: Any,
    buffer: TransitionBuffer,
    value: float = 0.15,
    rounds: int = 3,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> ThresholdResult:
    """Sequentially threshold a fitted :class:`~symctl.surrogate.fit.Surrogate` in place.

    Parameters
    ----------
    surrogate : Surrogate
        A fitted surrogate; its model's mask and coefficients are changed.
    buffer : TransitionBuffer
        The data of the refits.
    value : float
        The threshold on ``|xi|`` (the paper's display threshold is 0.15).
    rounds : int
        Maximum threshold-and-refit rounds.
    callback : callable, optional
        Passed to every refit.

    Returns
    -------
    ThresholdResult
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    if not surrogate.is_fitted:
        raise NotFittedError("threshold a fitted Surrogate; call fit(buffer) first")
    model = surrogate.model_
    before = surrogate.held_out_errors(buffer)
    active = [int(model.mask.sum())]
    done = 0
    for _ in range(rounds):
        # a mask within the last one with as many terms is the last one: applying it is a no-op
        mask = apply_threshold(model, value)
        if done and int(mask.sum()) == active[-1]:
            break
        surrogate.fit(buffer, callback=callback, warm=True)  # from the masked model
        active.append(int(mask.sum()))
        done += 1
    after = surrogate.held_out_errors(buffer)
    free = model.mask.numpy() > 0
    free[:, list(model.fixed_columns)] = False
    remaining = model.coefficients.detach().numpy()[free]
    return ThresholdResult(
        threshold=float(value),
        rounds=done,
        mask=model.mask.numpy() > 0,
        active_terms=active,
        one_step_error_before=before[0],
        one_step_error_after=after[0],
        rollout_error_before=before[1],
        rollout_error_after=after[1],
        converged=bool(np.all(np.abs(remaining) >= value)),
    )
