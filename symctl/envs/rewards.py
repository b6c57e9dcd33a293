r"""Pure reward functions, shared by the real envs, the surrogate envs and the MPC stage costs.

Every reward is the negative of one quadratic stage cost

.. math:: r = -\bigl(q\,\lVert x - x_{ref}\rVert^2 + r_w\,\lVert u - u_{ref}\rVert^2\bigr),

with the norms over all non-batch axes. The real env evaluates it on the full state; a model
that sees only ``n_obs`` of ``n_state`` values evaluates it on the observation with the state
weight scaled by ``n_state / n_obs`` (:func:`observation_weight`), so the two estimate the same
number.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BURGERS_Q",
    "BURGERS_R",
    "NS_ACTION_REF",
    "NS_Q",
    "NS_R",
    "burgers_reward",
    "navier_stokes_reward",
    "observation_weight",
    "quadratic_reward",
]

BURGERS_Q, BURGERS_R = 100.0, 0.01
NS_Q, NS_R, NS_ACTION_REF = 0.5 / 441, 0.05, 2.0


def _sum_squares(a: NDArray[np.floating]) -> NDArray[np.float64]:
    return np.sum(a * a, axis=tuple(range(1, a.ndim)))


def quadratic_reward(
    x: ArrayLike,
    u: ArrayLike,
    q_weight: float,
    r_weight: float,
    x_ref: ArrayLike = 0.0,
    u_ref: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Negative quadratic stage cost of a batch.

    Parameters
    ----------
    x : array_like, shape (B, ...)
        States (or observations) of the batch.
    u : array_like, shape (B, n_u)
        Actions of the batch.
    q_weight, r_weight : float
        Weights of the state and the action term.
    x_ref, u_ref : array_like
        References, broadcast against ``x`` and ``u``.

    Returns
    -------
    ndarray, shape (B,)
        ``-(q |x - x_ref|^2 + r |u - u_ref|^2)`` for every member of the batch.
    """
    dx = np.asarray(x, dtype=np.float64) - np.asarray(x_ref, dtype=np.float64)
    du = np.asarray(u, dtype=np.float64) - np.asarray(u_ref, dtype=np.float64)
    return -(q_weight * _sum_squares(dx) + r_weight * _sum_squares(du))


def observation_weight(q_weight: float, n_state: int, n_obs: int) -> float:
    """State weight for a cost on ``n_obs`` observed values that estimates the full-state cost."""
    return q_weight * n_state / n_obs


def burgers_reward(
    state: ArrayLike,
    action: ArrayLike,
    q_weight: float = BURGERS_Q,
    r_weight: float = BURGERS_R,
) -> NDArray[np.float64]:
    """Burgers reward ``-(100 |x|^2 + 0.01 |u|^2)`` (ControlGym's, target zero).

    Parameters
    ----------
    state : array_like, shape (B, n_grid)
        Full states (or observations, with ``q_weight`` from :func:`observation_weight`).
    action : array_like, shape (B, n_actuators)
        Actuator amplitudes.
    q_weight, r_weight : float
        Cost weights.

    Returns
    -------
    ndarray, shape (B,)
    """
    return quadratic_reward(state, action, q_weight, r_weight)


def navier_stokes_reward(
    velocity: ArrayLike,
    action: ArrayLike,
    velocity_ref: ArrayLike,
    q_weight: float = NS_Q,
    r_weight: float = NS_R,
    action_ref: float = NS_ACTION_REF,
) -> NDArray[np.float64]:
    """Navier--Stokes reward ``-0.5 |U - U_ref|^2 / 441 - 0.05 (a - 2)^2`` (PDEControlGym's).

    Parameters
    ----------
    velocity : array_like, shape (B, ...)
        Velocity fields ``(u, v)`` (any layout, for example (B, 21, 21, 2) or (B, 882)).
    action : array_like, shape (B, 1)
        Lid velocities.
    velocity_ref : array_like
        Reference fields in the same layout, broadcast against ``velocity`` (one per batch
        member when members are at different times).
    q_weight, r_weight, action_ref : float
        Cost weights and the reference lid velocity.

    Returns
    -------
    ndarray, shape (B,)
    """
    return quadratic_reward(velocity, action, q_weight, r_weight, velocity_ref, action_ref)
