"""The controller protocol: stable-baselines3's ``predict``.

Every controller of symctl (PPO, the latent MPCs, LQR and the classical baselines) answers

``predict(observation, state=None, episode_start=None, deterministic=True) -> (action, state)``

with a batch of observations ``(B, n_obs)`` (or one ``(n_obs,)``) and actions in physical
units ``(B, n_u)`` (or ``(n_u,)``). ``state`` carries what a controller remembers between
steps (a step counter, a warm start); ``episode_start[i]`` tells it that member ``i`` starts a
new episode. A trained SB3 policy already follows this protocol, so one evaluation loop (and
SB3's ``evaluate_policy``) runs them all.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from symctl.errors import ObservationError

__all__ = ["Controller", "StatelessController", "as_batch", "restarts"]

Array = NDArray[np.float64]


@runtime_checkable
class Controller(Protocol):
    """Anything with SB3's ``predict`` signature."""

    def predict(
        self,
        observation: Array,
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, Any]:
        """Return the actions for ``observation`` and the controller's next ``state``."""
        ...


def as_batch(observation: Any, n_obs: int | None = None, finite: bool = True) -> tuple[Array, bool]:
    """Return observations as ``(B, n_obs)`` and whether a single one was given.

    Parameters
    ----------
    observation : array_like, shape (n_obs,) or (B, n_obs)
    n_obs : int, optional
        The expected width (any width when None).
    finite : bool
        Whether non-finite values are an error.

    Raises
    ------
    ObservationError
        If the observation is not numeric, not one- or two-dimensional, has the wrong width
        or (with ``finite``) holds non-finite values.
    """
    width = "n_obs" if n_obs is None else n_obs
    expected = f"({width},) or (B, {width})"
    try:
        complex_ = np.iscomplexobj(observation)
        array = None if complex_ else np.asarray(observation, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise ObservationError(
            f"observation must be numeric with shape {expected}: {err}"
        ) from None
    if array is None:
        raise ObservationError(f"observation must be real with shape {expected}")
    obs = array
    single = obs.ndim == 1
    obs = obs[None] if single else obs
    if obs.ndim != 2 or (n_obs is not None and obs.shape[1] != n_obs):
        shape = obs.shape[1:] if single else obs.shape
        raise ObservationError(f"observation must have shape {expected}, got {shape}")
    if finite and not np.all(np.isfinite(obs)):
        rows = np.flatnonzero(~np.isfinite(obs).all(axis=1)).tolist()
        raise ObservationError(
            f"observation is not finite: rows {rows[:5]} of the batch hold non-finite values"
        )
    return obs, single


class StatelessController:
    """Base of controllers whose action depends on the current observation only.

    Subclasses implement :meth:`act` on a batch ``(B, n_obs)``.
    """

    n_obs: int | None = None

    def act(self, observation: Array) -> Array:
        """Actions ``(B, n_u)`` for observations ``(B, n_obs)``."""
        raise NotImplementedError

    def predict(
        self,
        observation: Array,
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, Any]:
        """SB3's ``predict``; ``state`` is passed through unchanged."""
        obs, single = as_batch(observation, self.n_obs)
        action = self.act(obs)
        return (action[0] if single else action), state


def restarts(
    batch: int, previous: int | None, episode_start: NDArray[np.bool_] | None
) -> NDArray[np.bool_]:
    """Which members of a batch start from the prior: all without a previous state.

    Raises ValueError if the previous state (``previous`` members) or ``episode_start``
    belongs to a batch of another size.
    """
    if previous is not None and previous != batch:
        raise ValueError(f"state is for a batch of {previous}, got {batch}")
    starts = np.full(batch, previous is None)
    if episode_start is not None:
        given = np.asarray(episode_start, dtype=bool)
        if given.shape != (batch,):
            raise ValueError(f"episode_start must have {batch} entries, got {given.shape}")
        starts |= given
    return starts
