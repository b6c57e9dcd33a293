r"""The controllers the Burgers physics gives for free: LQR and LQG on the exact linearisation.

At the zero state the nonlinear term :math:`-\partial_\xi(x^2/2)` of the Burgers equation has
zero derivative, so the linearised dynamics are the forced heat equation

.. math:: \partial_t x = \nu\, \partial_{\xi\xi} x + \sum_{i=1}^{m} b_i(\xi)\, u_i,

with the actuator shapes :math:`b_i` and the action held over the control step :math:`T`. On
the solver's Fourier grid the Laplacian is diagonal, :math:`\lambda_k = -\nu (2\pi k / L)^2`,
and one control step is exactly

.. math:: x_{t+1} = A x_t + B u_t, \qquad
          A = F^{-1} \operatorname{diag}\bigl(e^{\lambda_k T}\bigr) F, \qquad
          B = F^{-1} \operatorname{diag}\bigl(\varphi_1(\lambda_k)\bigr) F\, [b_1 \cdots b_m],

where :math:`\varphi_1(\lambda) = (e^{\lambda T} - 1) / \lambda` (and :math:`T` at
:math:`\lambda = 0`). ETDRK4 integrates a linear problem with constant forcing exactly
(its weights sum to :math:`\varphi_1`), so this is the solver's own linear map up to the
accuracy of its contour-integral coefficients (at most 4e-13 relative, at the mode where
:math:`h \lambda_k \approx -1`; the 50 substeps compose to the exact exponential to 3e-15).

- :func:`burgers_linearisation`: ``A``, ``B``, the sensor matrix ``C`` and the cost weights
  of a :class:`~symctl.envs.BurgersTask`.
- :func:`live_modes`: the orthonormal Fourier modes that survive one control step.
- :func:`lqr_gain`: the discrete LQR gain for the env's own stage cost.
- :class:`PhysicsLQR`: the *privileged* controller :math:`u = -K x` on the true full state,
  which no sensor of the benchmark gives; it runs on noise-free full-state observations
  (a task with ``n_sensors=256`` and ``sensor_noise_std=0``).
- :class:`PhysicsLQG`: the same gain behind a time-varying Kalman filter on the noisy sensors
  of the benchmark (fully or partially observed).
- :class:`PhysicsEKF`: the same gain behind an extended Kalman filter on the true nonlinear
  solver, for states where the zero-state linearisation is not the dynamics (the bell cases).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from symctl.controllers.base import Array, StatelessController, as_batch, restarts
from symctl.errors import DivergenceError

__all__ = [
    "BurgersLinearisation",
    "ExtendedKalmanState",
    "KalmanState",
    "PhysicsEKF",
    "PhysicsLQG",
    "PhysicsLQR",
    "burgers_linearisation",
    "initial_prior",
    "live_modes",
    "lqr_gain",
]

_DEAD_MODE = 1e-12  # a Fourier mode whose decay factor is below this is gone after one step


@dataclass(frozen=True, eq=False)
class BurgersLinearisation:
    r"""One control step of the Burgers env linearised at the zero state.

    The model is :math:`x_{t+1} = A x_t + B u_t`, observed as :math:`y_t = C x_t + v_t`, with
    the env's reward :math:`-(q \lVert x_{t+1}\rVert^2 + r \lVert u_t\rVert^2)`.

    Attributes
    ----------
    A : ndarray, shape (n_grid, n_grid)
        The heat propagator over one control step (symmetric, circulant).
    B : ndarray, shape (n_grid, n_actuators)
        The state reached from zero under a unit action of each actuator.
    C : ndarray, shape (n_sensors, n_grid)
        The sensor matrix of the task.
    q_weight, r_weight : float
        Weights ``q`` and ``r`` of the stage cost.
    decay : ndarray, shape (n_grid // 2 + 1,)
        :math:`e^{\lambda_k T}` of the Fourier modes ``k = 0, ..., n_grid / 2``.
    """

    A: Array
    B: Array
    C: Array
    q_weight: float
    r_weight: float
    decay: Array


def burgers_linearisation(task: Any) -> BurgersLinearisation:
    r"""The exact one-step linear model of a Burgers task at the zero state.

    Built from the task's own solver: its grid, domain length, viscosity, control step and
    actuator shapes; the sensor matrix and cost weights come from the task.

    Parameters
    ----------
    task : BurgersTask
        The control problem.

    Returns
    -------
    BurgersLinearisation
        ``A`` and ``B`` as in the module docstring, with
        :math:`\varphi_1(\lambda) = \operatorname{expm1}(\lambda T) / \lambda`.
    """
    solver = task.solver
    n, period = solver.n_grid, solver.control_dt
    wavenumbers = 2 * np.pi * np.fft.rfftfreq(n, solver.length / n)
    rate = -solver.nu * wavenumbers**2
    decay = np.exp(rate * period)
    constant = rate == 0
    phi = np.where(constant, period, np.expm1(rate * period) / np.where(constant, 1.0, rate))

    def fourier_multiplier(factor: Array, columns: Array) -> Array:
        return np.fft.irfft(factor[:, None] * np.fft.rfft(columns, axis=0), n, axis=0)

    return BurgersLinearisation(
        A=fourier_multiplier(decay, np.eye(n)),
        B=fourier_multiplier(phi, solver.actuators),
        C=np.asarray(task.sensor_matrix, dtype=np.float64),
        q_weight=float(task.q_weight),
        r_weight=float(task.r_weight),
        decay=decay,
    )


def live_modes(lin: BurgersLinearisation) -> tuple[Array, Array]:
    r"""Orthonormal real Fourier modes of ``A`` that survive one step, and their eigenvalues.

    Returns
    -------
    basis : ndarray, shape (n_grid, n_live)
        Columns :math:`1/\sqrt{n}`, :math:`\sqrt{2/n} \cos(2\pi k j / n)`,
        :math:`\sqrt{2/n} \sin(2\pi k j / n)` (and :math:`(-1)^j / \sqrt{n}` at ``k = n / 2``)
        of the wavenumbers whose decay factor exceeds ``_DEAD_MODE``.
    eigenvalues : ndarray, shape (n_live,)
        Their decay factors :math:`e^{\lambda_k T}`.
    """
    n = lin.A.shape[0]
    phase = 2 * np.pi * np.arange(n) / n
    columns, eigenvalues = [], []
    for k in np.flatnonzero(lin.decay > _DEAD_MODE):
        if k == 0 or 2 * k == n:
            columns.append(np.cos(k * phase) / np.sqrt(n))
            eigenvalues.append(lin.decay[k])
        else:
            columns += [np.sqrt(2 / n) * np.cos(k * phase), np.sqrt(2 / n) * np.sin(k * phase)]
            eigenvalues += [lin.decay[k]] * 2
    return np.stack(columns, axis=1), np.array(eigenvalues)


def lqr_gain(lin: BurgersLinearisation) -> Array:
    r"""The discrete LQR gain ``K`` of :math:`u_t = -K x_t` for the env's stage cost.

    ``K`` minimises :math:`\sum_{t \ge 0} q \lVert x_{t+1}\rVert^2 + r \lVert u_t\rVert^2`;
    the reward is charged on the state reached, which differs from the standard
    :math:`\sum_t q \lVert x_t\rVert^2 + r \lVert u_t\rVert^2` only by the constant
    :math:`q \lVert x_0\rVert^2`, so the gain is that of the discrete algebraic Riccati
    equation with :math:`Q = q I`, :math:`R = r I`.

    The Riccati equation is solved on the Fourier modes that survive one step. ``A`` is
    diagonal in the orthonormal real Fourier basis ``V``; a mode whose decay factor is below
    1e-12 is gone after a step, :math:`z_{j,t+1} = (V^T B u_t)_j`, so its state cost is a
    cost on the action, and since :math:`Q = q I` is the same in every orthonormal basis the
    problem reduces (exactly up to those 1e-12 factors) to the live modes ``L``:

    .. math:: R' = r I + q\,\bigl(B^T B - B_L^T B_L\bigr), \qquad B_L = V_L^T B,
              \qquad K = K_L V_L^T.

    At ``nu = 1`` seven of the 256 modes are live (the full 256-dimensional solve takes
    seconds and gives the same gain to 5e-13).

    Parameters
    ----------
    lin : BurgersLinearisation

    Returns
    -------
    ndarray, shape (n_actuators, n_grid)
    """
    q, b = lin.q_weight, lin.B
    basis, eigenvalues = live_modes(lin)
    a_live, b_live = np.diag(eigenvalues), basis.T @ b
    r_eff = lin.r_weight * np.eye(b.shape[1]) + q * (b.T @ b - b_live.T @ b_live)
    riccati = scipy.linalg.solve_discrete_are(a_live, b_live, q * np.eye(len(a_live)), r_eff)
    gain_live = np.linalg.solve(r_eff + b_live.T @ riccati @ b_live, b_live.T @ riccati @ a_live)
    return np.asarray(gain_live @ basis.T)


def initial_prior(task: Any) -> tuple[Array, Array]:
    r"""Mean and covariance of the task's random initial state.

    For ``initial_condition="uniform"`` (i.i.d. ``U[-1, 1]`` per grid point) they are
    :math:`0` and :math:`I / 3`.

    Parameters
    ----------
    task : BurgersTask

    Returns
    -------
    mean : ndarray, shape (n_grid,)
    covariance : ndarray, shape (n_grid, n_grid)

    Raises
    ------
    ValueError
        For the other initial-state families (the bell cases also run 20 uncontrolled steps
        before the controller starts, so their initial moments would not help); pass a
        prior to :class:`PhysicsLQG`, for example :func:`empirical_prior`.
    """
    if task.initial_condition != "uniform":
        raise ValueError(
            f"no built-in prior for initial_condition={task.initial_condition!r}; "
            "pass prior_mean and prior_cov to PhysicsLQG"
        )
    n = task.state_shape[0]
    return np.zeros(n), np.eye(n) / 3.0


PRIOR_ENTROPY = 0x9_71_0E  # the tag of the draws behind empirical_prior, apart from any set


def empirical_prior(task: Any, warmup_steps: int, samples: int = 128) -> tuple[Array, Array]:
    r"""Mean and covariance of the state after ``warmup_steps`` zero-action steps.

    The moments are estimated from ``samples`` initial states of the task's own family (the
    bell cases: :math:`5 / \cosh(10 (\xi - \alpha))`, :math:`\alpha \sim U[0.25, 0.75]`) run
    through the real solver without actuation, each drawn from a generator spawned from
    :data:`PRIOR_ENTROPY`, so no evaluation seed or set is used. Knowing the family of
    initial states is what the uniform cases' prior :math:`I / 3` knows too.

    Parameters
    ----------
    task : BurgersTask
    warmup_steps : int
        Uncontrolled steps before the controller starts (the bell cases: 20).
    samples : int
        Number of draws (at least 2).

    Returns
    -------
    mean : ndarray, shape (n_grid,)
    covariance : ndarray, shape (n_grid, n_grid)
        The sample covariance (``ddof=1``), symmetric positive semi-definite.
    """
    from symctl.envs._base import BatchedPDE

    if samples < 2 or warmup_steps < 0:
        raise ValueError(f"need samples >= 2 and warmup_steps >= 0, got {samples}, {warmup_steps}")
    batch = BatchedPDE(task, samples)
    children = np.random.SeedSequence(PRIOR_ENTROPY).spawn(samples)
    batch.rngs = [np.random.Generator(np.random.PCG64(child)) for child in children]
    batch.reset()
    rows = np.arange(samples)
    for _ in range(warmup_steps):
        out = batch.step(np.zeros((samples, task.n_actions)), rows)
        if np.any(out["diverged"]):
            raise ValueError("the uncontrolled warm-up diverged; no prior from it")
    states = np.asarray(batch.states, dtype=np.float64).reshape(samples, -1)
    return states.mean(axis=0), np.cov(states, rowvar=False)


def _is_full_state(task: Any) -> bool:
    n = task.state_shape[0]
    return bool(task.n_obs == n and np.array_equal(task.sensors, np.arange(n)))


class PhysicsLQR(StatelessController):
    r"""Privileged LQR on the true full state: :math:`u = \operatorname{clip}(-K x)`.

    The gain is :func:`lqr_gain` of :func:`burgers_linearisation`. The controller reads the
    state no sensor of the benchmark gives, so it is built for (and only honest on) a task
    whose observation *is* the state: all 256 grid points sensed without noise, for example
    ``evaluate(PhysicsLQR(task), "burgers-fo", task=task)`` with
    ``task = evaluation_task("burgers-fo", sensor_noise_std=0.0)``. On noisy sensors use
    :class:`PhysicsLQG`.

    Parameters
    ----------
    task : BurgersTask
        A fully observed, noise-free task.

    Attributes
    ----------
    linearisation : BurgersLinearisation
    gain : ndarray, shape (n_actuators, n_grid)
        ``K``.

    Raises
    ------
    ValueError
        If the task does not observe the full state without noise.
    """

    def __init__(self, task: Any) -> None:
        if not _is_full_state(task) or task.observation_noise_std != 0:
            raise ValueError(
                "PhysicsLQR is privileged: it needs the true full state, i.e. a task with "
                f"n_sensors={task.state_shape[0]} and sensor_noise_std=0 (got "
                f"n_obs={task.n_obs}, sensor_noise_std={task.observation_noise_std}); "
                "use PhysicsLQG on noisy sensors"
            )
        self.linearisation = burgers_linearisation(task)
        self.gain = lqr_gain(self.linearisation)
        self.n_obs = task.n_obs
        self.action_low, self.action_high = task.action_low, task.action_high

    def act(self, observation: Array) -> Array:
        """Clipped actions ``(B, n_actuators)`` for full states ``(B, n_grid)``."""
        return np.clip(-observation @ self.gain.T, self.action_low, self.action_high)


@dataclass(frozen=True, eq=False)
class KalmanState:
    r"""What :meth:`PhysicsLQG.predict` remembers for every member of a batch.

    Attributes
    ----------
    estimate : ndarray, shape (B, n_grid)
        The filtered state :math:`\hat x_{t|t}` of the last observation.
    prediction : ndarray, shape (B, n_grid)
        :math:`\hat x_{t+1|t} = A \hat x_{t|t} + B u_t`, the prior of the next observation.
    steps : ndarray of int, shape (B,)
        Index ``t + 1`` of the next observation in its episode (it selects the Kalman gain).
    """

    estimate: Array
    prediction: Array
    steps: NDArray[np.int64]


class PhysicsLQG:
    r"""The LQR gain of :func:`lqr_gain` behind a time-varying Kalman filter on the sensors.

    The filter's model is the linearisation, :math:`x_{t+1} = A x_t + B u_t + w_t`,
    :math:`y_t = C x_t + v_t`, with :math:`v_t \sim N(0, \sigma^2 I)` (the task's sensor
    noise), :math:`w_t \sim N(0, \sigma_w^2 I)` (none by default: the zero-state dynamics are
    exact for the mean mode, which the nonlinear term conserves, and the other modes decay
    within a few steps at ``nu = 1``), and :math:`x_0 \sim N(m_0, P_0)`. Each call updates
    with the observation :math:`y_t` of the state reached (the first one from the reset),
    acts with :math:`u_t = \operatorname{clip}(-K \hat x_{t|t})` and predicts with the clipped
    action:

    .. math:: L_t = P_{t|t-1} C^T (C P_{t|t-1} C^T + \sigma^2 I)^{-1}, \quad
              \hat x_{t|t} = \hat x_{t|t-1} + L_t (y_t - C \hat x_{t|t-1}), \quad
              \hat x_{t+1|t} = A \hat x_{t|t} + B u_t.

    The covariances do not depend on the data, so the gains :math:`L_t` are the same for
    every member and episode: they are computed once per step index and kept. The first
    update, from the full prior, is dense. After the first step only the live Fourier modes
    of :func:`lqr_gain` carry uncertainty (a dead mode is :math:`(V^T B u_{t-1})_j` up to a
    factor below 1e-12 of its previous value), so from then on
    :math:`P_{t|t-1} = V_L \Sigma_t V_L^T` with :math:`\Sigma_t` of the live modes only (7 at
    ``nu = 1``, 87 at ``nu = 0.01``). With :math:`H = C V_L`, no product or solve of the
    filter has the sensors' dimension:

    .. math:: J_t = (\Sigma_t H^T H + \sigma^2 I)^{-1} \Sigma_t = \Sigma_{t|t} / \sigma^2,
              \quad L_t = V_L J_t H^T, \quad
              \Sigma_{t+1} = \sigma^2 A_L J_t A_L + \sigma_w^2 I.

    Without process noise the gain tends to zero (like :math:`1 / t` for the conserved
    mean): the filter averages the noise out. A fictitious process noise is put on the live
    modes only (on a dead mode it would be gone by the next step).

    Parameters
    ----------
    task : BurgersTask
        The task the controller runs on (its sensors, noise, bounds and cost weights).
    prior_mean : array_like, shape (n_grid,), optional
    prior_cov : array_like, shape (n_grid, n_grid), optional
        Prior of the first state; by default :func:`initial_prior` of the task.
    process_noise_std : float
        :math:`\sigma_w`, a fictitious process noise (0: none).

    Attributes
    ----------
    linearisation : BurgersLinearisation
    gain : ndarray, shape (n_actuators, n_grid)
        The LQR gain ``K``.

    Raises
    ------
    ValueError
        If the task has no sensor noise (the filter needs :math:`\sigma > 0`; on the noise-free
        full state use :class:`PhysicsLQR`) or the prior has the wrong shape.
    """

    def __init__(
        self,
        task: Any,
        prior_mean: Any = None,
        prior_cov: Any = None,
        process_noise_std: float = 0.0,
    ) -> None:
        if not task.observation_noise_std > 0:
            raise ValueError(
                "PhysicsLQG needs noisy sensors (sensor_noise_std > 0); on the noise-free "
                "full state use PhysicsLQR"
            )
        if process_noise_std < 0:
            raise ValueError(f"process_noise_std must be >= 0, got {process_noise_std}")
        self.linearisation = lin = burgers_linearisation(task)
        self.gain = lqr_gain(lin)
        self.n_obs = task.n_obs
        self.action_low, self.action_high = task.action_low, task.action_high
        n = lin.A.shape[0]
        if prior_mean is None or prior_cov is None:
            default_mean, default_cov = initial_prior(task)
            prior_mean = default_mean if prior_mean is None else prior_mean
            prior_cov = default_cov if prior_cov is None else prior_cov
        self.prior_mean = np.asarray(prior_mean, dtype=np.float64)
        self.prior_cov = np.asarray(prior_cov, dtype=np.float64)
        if self.prior_mean.shape != (n,) or self.prior_cov.shape != (n, n):
            raise ValueError(
                f"the prior needs shapes ({n},) and ({n}, {n}), got {self.prior_mean.shape} "
                f"and {self.prior_cov.shape}"
            )
        self.noise_var = float(task.observation_noise_std) ** 2
        self.process_var = float(process_noise_std) ** 2
        self.sensors = np.asarray(task.sensors, dtype=np.int64)  # C selects these grid points
        self._basis, self._live_decay = live_modes(lin)
        self._observed = self._basis[self.sensors]  # H = C V_L
        self._normal = self._observed.T @ self._observed  # H^T H
        self._live_gains: list[Array] = []  # J_t of the steps t = 1, 2, ...
        self._live_cov: Array | None = None  # Sigma of the first step not yet computed
        self._first_gain: Array | None = None
        self._first_posterior: Array | None = None  # Sigma_{0|0} on the live modes

    def _first_update(self) -> None:
        """The dense update of step 0 from the prior, and ``Sigma_1``."""
        sensors, cov = self.sensors, self.prior_cov
        cov_c = cov[sensors]  # C P
        innovation_cov = cov_c[:, sensors] + self.noise_var * np.eye(len(sensors))
        gain = scipy.linalg.cho_solve(scipy.linalg.cho_factor(innovation_cov), cov_c).T
        live_posterior = self._basis.T @ (cov - gain @ cov_c) @ self._basis
        self._first_gain = gain
        self._first_posterior = live_posterior
        self._live_cov = self._predict_cov(live_posterior)

    def _predict_cov(self, live_posterior: Array) -> Array:
        decay = self._live_decay
        nxt = decay[:, None] * live_posterior * decay[None, :]
        nxt = 0.5 * (nxt + nxt.T) + self.process_var * np.eye(len(decay))
        return np.asarray(nxt)

    def _live_gain(self, step: int) -> Array:
        """:math:`J_t`, shape ``(n_live, n_live)``, of a step index ``t >= 1``."""
        if self._live_cov is None:
            self._first_update()
        while len(self._live_gains) < step:
            sigma = np.asarray(self._live_cov)
            shrink = sigma @ self._normal + self.noise_var * np.eye(len(sigma))
            gain = np.asarray(np.linalg.solve(shrink, sigma), dtype=np.float64)
            self._live_cov = self._predict_cov(self.noise_var * gain)
            self._live_gains.append(gain)
        return self._live_gains[step - 1]

    def _correction(self, step: int, innovation: Array) -> Array:
        r""":math:`L_t (y_t - C \hat x_{t|t-1})` for innovations ``(B, n_sensors)``."""
        if step > 0:
            live = innovation @ self._basis[self.sensors]  # (B, n_live): H^T e
            return np.asarray((live @ self._live_gain(step).T) @ self._basis.T)
        if self._first_gain is None:
            self._first_update()
        return np.asarray(innovation @ np.asarray(self._first_gain).T)

    def filter_gain(self, step: int) -> Array:
        """The Kalman gain :math:`L_t`, shape ``(n_grid, n_sensors)``, of step index ``t``."""
        return self._correction(step, np.eye(len(self.sensors))).T

    def predict(
        self,
        observation: Array,
        state: KalmanState | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, KalmanState]:
        """SB3's ``predict``: update, act, predict; returns the advanced :class:`KalmanState`.

        ``state=None`` or ``episode_start[i]`` restarts member ``i`` from the prior.

        Raises
        ------
        ValueError
            If ``state`` or ``episode_start`` belongs to a batch of another size.
        """
        obs, single = as_batch(observation, self.n_obs)
        batch = len(obs)
        starts = restarts(batch, None if state is None else len(state.steps), episode_start)
        if state is None:
            prediction = np.tile(self.prior_mean, (batch, 1))
            steps = np.zeros(batch, np.int64)
        else:
            prediction, steps = state.prediction.copy(), state.steps.copy()
        prediction[starts], steps[starts] = self.prior_mean, 0
        estimate = prediction.copy()
        for step in np.unique(steps):
            rows = steps == step
            innovation = obs[rows] - prediction[rows][:, self.sensors]
            estimate[rows] += self._correction(int(step), innovation)
        action = np.clip(-estimate @ self.gain.T, self.action_low, self.action_high)
        lin = self.linearisation
        new_state = KalmanState(estimate, estimate @ lin.A.T + action @ lin.B.T, steps + 1)
        return (action[0] if single else action), new_state


@dataclass(frozen=True, eq=False)
class ExtendedKalmanState:
    r"""What :meth:`PhysicsEKF.predict` remembers for every member of a batch.

    Attributes
    ----------
    estimate : ndarray, shape (B, n_grid)
        The filtered state :math:`\hat x_{t|t}` of the last observation.
    prediction : ndarray, shape (B, n_grid)
        :math:`\hat x_{t+1|t} = f(\hat x_{t|t}, u_t)`, the solver's step: the prior of the next
        observation.
    covariance : ndarray, shape (B, n_live, n_live)
        Its covariance :math:`\Sigma_{t+1}` on the live Fourier modes.
    """

    estimate: Array
    prediction: Array
    covariance: Array


class PhysicsEKF(PhysicsLQG):
    r"""The LQR gain of :func:`lqr_gain` behind an extended Kalman filter on the task's solver.

    :class:`PhysicsLQG` with the nonlinear model in its filter: the same prior, first update,
    gain, clipped actions and sensor noise, and no process noise, but the prediction is one
    step of the env's own solver, :math:`\hat x_{t+1|t} = f(\hat x_{t|t}, u_t)`, and the
    covariance moves with the solver's Jacobian :math:`F_t` at :math:`(\hat x_{t|t}, u_t)`.
    As in ``PhysicsLQG`` the covariance lives on the live Fourier modes :math:`V_L` after the
    first step (a dead mode is gone within one); :math:`F_t V_L` comes from one batched solver
    call on the estimate and its perturbations by :attr:`FINITE_DIFFERENCE` along the live
    modes (forward differences), and the covariance keeps its live part,
    :math:`\Sigma_{t+1} = G \Sigma_{t|t} G^T` with :math:`G = V_L^T F_t V_L`. The update, with
    :math:`H = C V_L` and :math:`N = H^T H`:

    .. math:: \Sigma_{t|t} = \sigma^2 (\Sigma_t N + \sigma^2 I)^{-1} \Sigma_t, \qquad
              \hat x_{t|t} = \hat x_{t|t-1} + V_L \Sigma_{t|t} H^T (y_t - C \hat x_{t|t-1})
              / \sigma^2.

    Each step costs ``1 + n_live`` solver steps per member (8 at ``nu = 1``, 88 at
    ``nu = 0.01``). On the uniform initial states it scores what ``PhysicsLQG`` does; on the
    bell cases, whose steep fronts the linearisation does not follow, far better
    (reports/headroom.md).

    Parameters
    ----------
    task : BurgersTask
        The task the controller runs on (its solver, sensors, noise, bounds and cost weights).
    prior_mean, prior_cov : array_like, optional
        As for :class:`PhysicsLQG`.

    Raises
    ------
    ValueError
        As :class:`PhysicsLQG`.
    """

    FINITE_DIFFERENCE = 1e-6
    """The step of the Jacobian's columns (the states are of order 1 to 10)."""

    def __init__(self, task: Any, prior_mean: Any = None, prior_cov: Any = None) -> None:
        super().__init__(task, prior_mean, prior_cov)
        self.solver = task.solver
        self._first_update()

    def filter_gain(self, step: int) -> Array:
        """Not defined here: the extended filter's gain depends on the estimate (TypeError)."""
        raise TypeError(
            "PhysicsEKF's Kalman gain depends on the state it linearises at, not on the step "
            "alone; PhysicsLQG.filter_gain is the linear filter's"
        )

    def predict(  # type: ignore[override]
        self,
        observation: Array,
        state: ExtendedKalmanState | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, ExtendedKalmanState]:
        """SB3's ``predict``: update, act, predict; returns the advanced state.

        ``state=None`` or ``episode_start[i]`` restarts member ``i`` from the prior.

        Raises
        ------
        ValueError
            If ``state`` or ``episode_start`` belongs to a batch of another size.
        DivergenceError
            If the filter's prediction leaves the floating-point range.
        """
        obs, single = as_batch(observation, self.n_obs)
        batch, (n, live) = len(obs), self._basis.shape
        start = restarts(batch, None if state is None else len(state.estimate), episode_start)
        estimate, posterior = np.empty((batch, n)), np.empty((batch, live, live))
        first, rest = np.flatnonzero(start), np.flatnonzero(~start)
        mean = self.prior_mean
        estimate[first] = mean + (obs[first] - mean[self.sensors]) @ np.asarray(self._first_gain).T
        posterior[first] = self._first_posterior
        if len(rest):
            assert state is not None
            prior = state.covariance[rest]
            shrink = prior @ self._normal + self.noise_var * np.eye(live)
            post = self.noise_var * np.linalg.solve(shrink, prior)
            posterior[rest] = 0.5 * (post + post.transpose(0, 2, 1))
            innovation = (obs[rest] - state.prediction[rest][:, self.sensors]) @ self._observed
            correction = np.einsum("bij,bj->bi", posterior[rest], innovation) / self.noise_var
            estimate[rest] = state.prediction[rest] + correction @ self._basis.T
        action = np.clip(-estimate @ self.gain.T, self.action_low, self.action_high)
        offsets = np.concatenate([np.zeros((1, n)), self.FINITE_DIFFERENCE * self._basis.T])
        rows = estimate[:, None, :] + offsets  # (B, 1 + n_live, n): the estimate, perturbed
        stepped = self.solver.step(
            rows.reshape(-1, n), np.repeat(action, live + 1, axis=0)
        ).reshape(rows.shape)
        if not np.all(np.isfinite(stepped)):
            raise DivergenceError("the extended Kalman filter's prediction is not finite")
        prediction = stepped[:, 0]
        moved = (stepped[:, 1:] - prediction[:, None]) @ self._basis / self.FINITE_DIFFERENCE
        jacobian = moved.transpose(0, 2, 1)  # G = V_L^T F V_L, (B, out, in)
        covariance = jacobian @ posterior @ jacobian.transpose(0, 2, 1)
        covariance = 0.5 * (covariance + covariance.transpose(0, 2, 1))
        new_state = ExtendedKalmanState(estimate, prediction, covariance)
        return (action[0] if single else action), new_state
