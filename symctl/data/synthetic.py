r"""A known latent system behind nonlinear observations: ground truth for surrogate studies.

A stable 2-D polynomial map with a 2-D control input,

.. math::

    z_1' = 0.9 z_1 - 0.2 z_2 + 0.1 z_1 z_2 + 0.3 u_1, \qquad
    z_2' = 0.1 z_1 + 0.8 z_2 - 0.15 z_1^2 + 0.3 u_2,

observed through a fixed lift :math:`x = \tanh(0.8\, z W + b)` to ``n_obs`` values plus
Gaussian noise. An AE+SINDy-C model with a 2-D latent state and a cubic library can represent
it exactly (in its own latent coordinates), so its errors measure the fit alone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from symctl.data.buffer import TransitionBuffer

__all__ = ["known_system_buffer", "latent_map", "lift"]

N_LATENT = N_CONTROL = 2


def latent_map(z: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """The next latent state of ``z`` (..., 2) under controls ``u`` (..., 2)."""
    z1, z2 = z[..., 0], z[..., 1]
    return np.stack(
        [
            0.9 * z1 - 0.2 * z2 + 0.1 * z1 * z2 + 0.3 * u[..., 0],
            0.1 * z1 + 0.8 * z2 - 0.15 * z1**2 + 0.3 * u[..., 1],
        ],
        axis=-1,
    )


def lift(z: NDArray[np.float64], n_obs: int = 64, lift_seed: int = 1234) -> NDArray[np.float64]:
    """The noise-free observations ``tanh(0.8 z W + b)`` (..., n_obs) of latent states ``z``.

    ``W`` and ``b`` are drawn from ``lift_seed``, as :func:`known_system_buffer` draws them.
    """
    rng = np.random.default_rng(lift_seed)
    w, b = rng.normal(size=(N_LATENT, n_obs)), 0.5 * rng.normal(size=n_obs)
    return np.tanh(0.8 * np.asarray(z, dtype=np.float64) @ w + b)


def known_system_buffer(
    n_episodes: int,
    seed: int,
    steps: int = 20,
    n_obs: int = 64,
    noise: float = 0.01,
    lift_seed: int = 1234,
) -> TransitionBuffer:
    """Episodes from ``z_0 ~ U[-1, 1]^2`` under controls ``u ~ U[-1, 1]^2``, lifted.

    Parameters
    ----------
    n_episodes, steps : int
        Number and length of the episodes.
    seed : int
        Seeds the initial states, the controls and the noise.
    n_obs : int
        Observation width.
    noise : float
        Standard deviation of the observation noise.
    lift_seed : int
        Seeds the lift (keep it fixed to compare data sets).

    Returns
    -------
    TransitionBuffer
        ``n_episodes * steps`` transitions of width ``n_obs`` and 2 actions.
    """
    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(n_obs, N_CONTROL, capacity=n_episodes * steps)
    for _ in range(n_episodes):
        z = rng.uniform(-1, 1, N_LATENT)
        zs, us = [z], []
        for _ in range(steps):
            u = rng.uniform(-1, 1, N_CONTROL)
            z = latent_map(z, u)
            zs.append(z)
            us.append(u)
        obs = lift(np.array(zs), n_obs, lift_seed) + noise * rng.normal(size=(steps + 1, n_obs))
        buffer.add_episode(obs, np.array(us))
    return buffer
