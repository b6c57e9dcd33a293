"""The classical baselines every learned controller is compared with.

- :class:`ZeroController`: no actuation.
- :class:`ProportionalController`: ``u_i = -k * mean(sensors inside actuator i)`` (Burgers).
- :class:`ConstantController`: a constant action (Navier--Stokes: lid velocity 2.0).
- :class:`OpenLoopController`: a schedule ``a(t)`` of time only (Navier--Stokes: ``3 - 5 t``),
  with its step counter in the ``predict`` state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symctl.controllers.base import Array, StatelessController, as_batch

__all__ = [
    "ConstantController",
    "OpenLoopController",
    "ProportionalController",
    "ZeroController",
]


class ZeroController(StatelessController):
    """Always ``u = 0``.

    Parameters
    ----------
    n_actions : int
        Action dimension.
    """

    def __init__(self, n_actions: int) -> None:
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer):
            raise TypeError(f"n_actions must be an integer, got {n_actions!r}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.n_actions = int(n_actions)

    def act(self, observation: Array) -> Array:
        """Zeros of shape ``(B, n_actions)``."""
        return np.zeros((len(observation), self.n_actions))


class ConstantController(StatelessController):
    """Always the same action.

    Parameters
    ----------
    value : array_like, shape (n_actions,)
        The action.
    """

    def __init__(self, value: Any) -> None:
        self.value = np.atleast_1d(np.asarray(value, dtype=np.float64))
        if self.value.ndim != 1 or not np.all(np.isfinite(self.value)):
            raise ValueError(f"value must be a finite vector (n_actions,), got {value!r}")

    def act(self, observation: Array) -> Array:
        """``value`` repeated for the batch."""
        return np.tile(self.value, (len(observation), 1))


class ProportionalController(StatelessController):
    r"""Output feedback ``u_i = -k \cdot mean(sensors inside actuator i)``.

    Parameters
    ----------
    gain : float
        The gain ``k``.
    sensor_positions : ndarray, shape (n_obs,)
        Grid index of every sensor.
    actuators : ndarray, shape (n_grid, n_actions)
        Actuator shapes; a sensor is inside actuator ``i`` where column ``i`` is non-zero.

    Raises
    ------
    ValueError
        If an actuator covers no sensor (its mean would be undefined).
    """

    def __init__(self, gain: float, sensor_positions: Any, actuators: Any) -> None:
        sensors = np.asarray(sensor_positions, dtype=np.int64)
        inside = np.asarray(actuators)[sensors].T != 0  # (n_actions, n_obs)
        counts = inside.sum(axis=1)
        if np.any(counts == 0):
            raise ValueError(f"actuators {np.flatnonzero(counts == 0).tolist()} cover no sensor")
        if not np.isfinite(gain):
            raise ValueError(f"gain must be a finite number, got {gain!r}")
        self.gain = float(gain)
        self.n_obs = len(sensors)
        self.averaging = inside / counts[:, None]

    @classmethod
    def for_task(cls, task: Any, gain: float = 5.0) -> ProportionalController:
        """The controller for a :class:`~symctl.envs.BurgersTask` (its sensors and actuators)."""
        return cls(gain, task.sensors, task.solver.actuators)

    def act(self, observation: Array) -> Array:
        """``-k`` times the sensor mean inside every actuator."""
        return -self.gain * (observation @ self.averaging.T)  # the mean first: no inf * 0


class OpenLoopController:
    """A time schedule ``a(t)``, ``t = k dt`` at step ``k`` of the episode.

    The step counters of the batch are the ``predict`` state: ``None`` or ``episode_start[i]``
    restarts member ``i`` at ``k = 0``.

    Parameters
    ----------
    schedule : callable
        Maps times ``t`` of shape ``(B,)`` to actions ``(B,)`` or ``(B, n_actions)``.
    dt : float
        Duration of one control step.
    """

    def __init__(self, schedule: Callable[[NDArray[np.floating]], Any], dt: float) -> None:
        self.schedule, self.dt = schedule, float(dt)

    def predict(
        self,
        observation: Array,
        state: NDArray[np.int64] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, NDArray[np.int64]]:
        """The scheduled actions; returns the advanced step counters as the new state."""
        obs, single = as_batch(observation)
        steps = np.zeros(len(obs), np.int64) if state is None else np.array(state, np.int64)
        if steps.shape != (len(obs),):
            raise ValueError(f"state must hold {len(obs)} step counters, got shape {steps.shape}")
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool)
            if starts.shape != (len(obs),):
                raise ValueError(f"episode_start must have {len(obs)} entries, got {starts.shape}")
            steps[starts] = 0
        action = np.asarray(self.schedule(steps * self.dt), dtype=np.float64).reshape(len(obs), -1)
        return (action[0] if single else action), steps + 1
