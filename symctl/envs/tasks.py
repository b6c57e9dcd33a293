"""The two control problems of the paper as :class:`~symctl.envs.PDETask` s.

- :class:`BurgersTask`: ControlGym's Burgers setting (sensors, sensor noise, quadratic cost on
  the full state, three families of initial states).
- :class:`NavierStokesTask`: PDEControlGym's lid-driven cavity (tracking the reference flow
  the solver itself produces under the lid velocity ``4 - 10 t``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symctl.envs import burgers as _burgers
from symctl.envs._base import PDETask, _as_float_array
from symctl.envs.navier_stokes import NavierStokesSolver, reference_flow
from symctl.envs.rewards import (
    BURGERS_Q,
    BURGERS_R,
    NS_ACTION_REF,
    NS_Q,
    NS_R,
    burgers_reward,
    navier_stokes_reward,
    observation_weight,
)
from symctl.errors import InitialStateError, UnknownNameError

__all__ = ["INITIAL_CONDITIONS", "BurgersTask", "NavierStokesTask"]

Array = NDArray[np.float64]
INITIAL_CONDITIONS = ("uniform", "bell", "sech")


class BurgersTask(PDETask):
    r"""Control of the forced viscous Burgers equation from point sensors.

    Parameters
    ----------
    nu : float
        Viscosity (1.0 in the paper's training setting, 0.01 for the hard cases).
    n_sensors : int
        Point sensors at grid indices ``0, s, 2 s, ...`` with stride ``s = n_grid // n_sensors``
        (256: fully observed, 48: the paper's partially observed case).
    n_actuators : int
        Indicator actuators, each ``actuator_width`` wide.
    sensor_noise_std : float
        Standard deviation of the Gaussian sensor noise (ControlGym's covariance 0.25).
    q_weight, r_weight : float
        Weights of the stage cost :math:`100 \lVert x\rVert^2 + 0.01 \lVert u\rVert^2` on the
        full state.
    episode_steps : int
        Control steps of 0.05 s per episode (20 for training, 100 for evaluation).
    initial_condition : {"uniform", "bell", "sech"}
        ``"uniform"``: i.i.d. ``U[-1, 1]`` per grid point, drawn at every reset;
        ``"bell"``: :math:`5/\cosh(10(\xi - \alpha))`, :math:`\alpha \sim U[0.25, 0.75]`;
        ``"sech"``: ControlGym's default :math:`1/\cosh(10(\xi - 1/2))`.
    action_limit : float
        Actions are physical actuator amplitudes in ``[-action_limit, action_limit]``.
    n_grid : int
        Grid points of the solver.
    actuator_width : float
        Width of one actuator as a fraction of the domain.
    divergence_bound : float
        A state with ``max |x|`` above this bound counts as diverged.
    backend : {"auto", "numpy", "torch"}
        FFT library of the solver (see :class:`~symctl.envs.burgers.BurgersSolver`).
    """

    def __init__(
        self,
        nu: float = 1.0,
        n_sensors: int = 256,
        n_actuators: int = 8,
        sensor_noise_std: float = 0.5,
        q_weight: float = BURGERS_Q,
        r_weight: float = BURGERS_R,
        episode_steps: int = 20,
        initial_condition: str = "uniform",
        action_limit: float = 10.0,
        n_grid: int = 256,
        actuator_width: float = 0.125,
        divergence_bound: float = 1e4,
        backend: str = "auto",
    ) -> None:
        if initial_condition not in INITIAL_CONDITIONS:
            raise UnknownNameError("initial condition", initial_condition, INITIAL_CONDITIONS)
        if not 1 <= n_sensors <= n_grid:
            raise ValueError(f"n_sensors must lie in [1, {n_grid}], got {n_sensors}")
        if episode_steps < 1 or action_limit <= 0 or sensor_noise_std < 0:
            raise ValueError(
                "need episode_steps >= 1, action_limit > 0 and sensor_noise_std >= 0; got "
                f"{episode_steps}, {action_limit}, {sensor_noise_std}"
            )
        self.solver: _burgers.BurgersSolver = _burgers.BurgersSolver(
            nu=nu,
            n_grid=n_grid,
            n_actuators=n_actuators,
            actuator_width=actuator_width,
            backend=backend,
        )
        self.nu, self.initial_condition = float(nu), initial_condition
        self.q_weight, self.r_weight = float(q_weight), float(r_weight)
        self.state_shape = (n_grid,)
        self.sensors = np.arange(n_sensors) * (n_grid // n_sensors)
        self.n_obs = n_sensors
        self.action_low = np.full(n_actuators, -float(action_limit))
        self.action_high = np.full(n_actuators, float(action_limit))
        self.episode_steps = int(episode_steps)
        self.observation_noise_std = float(sensor_noise_std)
        self.divergence_bound = float(divergence_bound)

    @property
    def full_field(self) -> bool:
        """Whether there is a sensor at every grid point: the sensors' mean is the field's."""
        return self.n_obs == self.state_shape[0]

    @property
    def sensor_matrix(self) -> Array:
        """The observation matrix ``C``, shape (n_sensors, n_grid), with ``obs = C x``."""
        c = np.zeros((self.n_obs, self.state_shape[0]))
        c[np.arange(self.n_obs), self.sensors] = 1.0
        return c

    def observe(self, state: Array) -> Array:
        """Sensor values ``x[:, sensors]`` of states ``(B, n_grid)``."""
        return state[:, self.sensors]

    def reward(self, state: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """``-(q |x|^2 + r |u|^2)`` on the full states ``(B, n_grid)``."""
        return burgers_reward(state, action, self.q_weight, self.r_weight)

    def observation_reward(self, obs: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """The reward on sensor values, the state weight scaled by ``n_grid / n_sensors``."""
        q = observation_weight(self.q_weight, self.state_shape[0], self.n_obs)
        return burgers_reward(obs, action, q, self.r_weight)

    def sample_initial_state(self, rng: np.random.Generator) -> Array:
        """Draw an initial state of the configured family."""
        grid = self.solver.grid
        if self.initial_condition == "uniform":
            return _burgers.uniform(rng, grid.size)
        if self.initial_condition == "bell":
            return _burgers.bell(rng, grid)
        return _burgers.sech(grid, self.solver.length)


@functools.lru_cache(maxsize=8)
def _cached_reference(
    n: int, dt: float, viscosity: float, density: float, pressure: str, iterations: int
) -> Array:
    solver = NavierStokesSolver(
        n=n,
        dt=dt,
        viscosity=viscosity,
        density=density,
        pressure=pressure,
        pressure_iterations=iterations,
    )
    flow = reference_flow(solver)
    flow.setflags(write=False)
    return flow


class NavierStokesTask(PDETask):
    r"""Tracking control of the lid-driven cavity through the lid velocity.

    The reward of reaching the field :math:`U_t` with lid velocity :math:`a` is
    :math:`-\tfrac12 \lVert U_t - U^{ref}_t\rVert^2 / 441 - 0.05 (a - 2)^2`, where
    :math:`U^{ref}` is the flow the same solver produces from rest under the lid velocity
    ``4 - 10 t`` (computed once per process and solver setting).

    The observation is the velocity field. The reward depends on the step index ``t``
    through :math:`U^{ref}_t`, which the field does not show, so a policy of the field alone
    faces a problem that is not Markov in what it sees; :attr:`phase_steps` (199, the steps
    of the reference flow) scales the phase ``t / 199`` that symctl's PPO policies read
    beside it (``[ppo] phase``, on in the Navier--Stokes presets). The env's observation,
    the buffer and the surrogate stay the field alone.

    Parameters
    ----------
    pressure : {"direct", "jacobi"}
        Pressure solve of the solver: the exact limit of the Jacobi iteration (fast) or the
        anchor's 2000 warm-started sweeps.
    episode_steps : int
        Control steps of ``dt`` per episode (at most 199, the length of the reference flow).
    q_weight, r_weight, action_ref : float
        Cost weights and reference lid velocity.
    action_low, action_high : float
        Bounds of the lid velocity.
    initial_range : float
        Initial fields are constants ``u, v, p ~ U(-initial_range, initial_range)``.
    divergence_bound : float
        A field with a velocity component above this bound (or any non-finite value) counts
        as diverged. The pressure is not bounded: the projection of the initial constant
        fields, which violate the wall conditions, gives pressures of order 1e3.
    n, dt, viscosity, density, pressure_iterations
        Solver settings (see :class:`~symctl.envs.navier_stokes.NavierStokesSolver`).
    """

    def __init__(
        self,
        pressure: str = "direct",
        episode_steps: int = 199,
        q_weight: float = NS_Q,
        r_weight: float = NS_R,
        action_ref: float = NS_ACTION_REF,
        action_low: float = -1.0,
        action_high: float = 5.0,
        initial_range: float = 5.0,
        divergence_bound: float = 100.0,
        n: int = 21,
        dt: float = 1e-3,
        viscosity: float = 0.1,
        density: float = 1.0,
        pressure_iterations: int = 2000,
    ) -> None:
        self.solver: NavierStokesSolver = NavierStokesSolver(
            n=n,
            dt=dt,
            viscosity=viscosity,
            density=density,
            pressure=pressure,
            pressure_iterations=pressure_iterations,
        )
        self.velocity_ref = _cached_reference(
            n, dt, viscosity, density, pressure, pressure_iterations
        )
        if not 1 <= episode_steps < len(self.velocity_ref):
            raise ValueError(
                f"episode_steps must lie in [1, {len(self.velocity_ref) - 1}] (the reference "
                f"flow has {len(self.velocity_ref)} fields), got {episode_steps}"
            )
        if action_low >= action_high:
            raise ValueError(f"need action_low < action_high, got {action_low}, {action_high}")
        self.q_weight, self.r_weight, self.action_ref = q_weight, r_weight, action_ref
        self.state_shape = (n, n, 3)
        self.n_obs = 2 * n * n
        self.action_low, self.action_high = np.array([action_low]), np.array([action_high])
        self.episode_steps = int(episode_steps)
        self.phase_steps = len(self.velocity_ref) - 1  # the longest episode the reference allows
        self.initial_range = float(initial_range)
        self.divergence_bound = float(divergence_bound)

    def diverged(self, state: Array) -> NDArray[np.bool_]:
        """Fields ``(B, n, n, 3)`` that are non-finite or whose velocity leaves the bound."""
        finite = np.isfinite(state).reshape(len(state), -1).all(axis=1)
        with np.errstate(invalid="ignore"):
            speed = np.abs(state[..., :2]).reshape(len(state), -1).max(axis=1)
        return ~finite | (speed > self.divergence_bound)

    def observe(self, state: Array) -> Array:
        """The velocity field ``(u, v)`` flattened in (row, column, component) order."""
        return state[..., :2].reshape(len(state), -1)

    def reward(self, state: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """Tracking reward of fields ``(B, n, n, 3)`` reached at step indices ``t``."""
        ref = self.velocity_ref[t]
        return navier_stokes_reward(
            state[..., :2], action, ref, self.q_weight, self.r_weight, self.action_ref
        )

    def observation_reward(self, obs: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """The tracking reward on observed (flattened) velocity fields ``(B, 2 n^2)``."""
        ref = self.velocity_ref[t].reshape(len(obs), -1)
        return navier_stokes_reward(obs, action, ref, self.q_weight, self.r_weight, self.action_ref)

    def sample_initial_state(self, rng: np.random.Generator) -> Array:
        """Spatially constant ``u, v, p`` drawn from ``U(-initial_range, initial_range)``."""
        constants = rng.uniform(-self.initial_range, self.initial_range, 3)
        return np.broadcast_to(constants, self.state_shape).copy()

    def initial_state(self, value: Any) -> Array:
        """A field of shape ``(n, n, 3)`` or three constants ``(u, v, p)``."""
        if isinstance(value, Sequence | np.ndarray) and not isinstance(value, str):
            try:
                constants = len(value) == 3 and np.shape(value) == (3,)
            except (TypeError, ValueError):  # a 0-d array or a ragged sequence: the base
                constants = False  # class reports it
            if constants:
                value = np.broadcast_to(
                    _as_float_array(value, InitialStateError, "initial_state", (3,)),
                    self.state_shape,
                )
        return super().initial_state(value)
