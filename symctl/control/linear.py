r"""LQR and the linear MPC on the latent model linearised at an equilibrium.

Both controllers work in deviation variables about the point of a
:class:`~symctl.control.plant.Linearisation`, :math:`\delta z = z - z_{eq}` and
:math:`\delta u = u - u_{eq}`, with the affine model

.. math:: \delta z_{k+1} = A\,\delta z_k + B\,\delta u_k + c,

whose inputs are the real actuators and whose residual ``c`` is zero at an equilibrium.

- :class:`LQRController`: :math:`u = u_{eq} - K\,\delta z` with the gain of
  ``control.dlqr(A, B, Q_z, R)``, clipped to the actuator bounds.
- :class:`LinearMPC`: a condensed QP over :math:`\delta u_0, \dots, \delta u_{N-1}` solved by
  OSQP, with the Riccati solution as terminal weight (so for small states its first move is
  the LQR move), box bounds on the real actuators and optional soft bounds on the latent
  state. The QP matrices are built once; every step updates only ``q`` and the bounds.

Both observe through the plant's state encoder and answer the ``predict`` protocol of
:mod:`symctl.controllers.base`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from symctl.control.plant import LatentPlant, Linearisation
from symctl.controllers.base import Array, StatelessController, as_batch
from symctl.errors import MPCConfigError, ObservationError

__all__ = ["LQRController", "LinearMPC", "LinearMPCState", "LinearMPCStep"]

_RESIDUAL_WARNING = 1e-6


def _check_linearisation(plant: LatentPlant, lin: Linearisation) -> None:
    n, m = plant.n_state, plant.n_actions
    shapes = {
        "z_eq": (lin.z_eq, (n,)),
        "u_eq": (lin.u_eq, (m,)),
        "A": (lin.A, (n, n)),
        "B": (lin.B, (n, m)),
        "c": (lin.c, (n,)),
        "Q": (lin.Q, (n, n)),
        "R": (lin.R, (m, m)),
    }
    for name, (value, shape) in shapes.items():
        if np.shape(value) != shape:
            raise ValueError(
                f"linearisation.{name} has shape {np.shape(value)}; a plant with {n} latent "
                f"states and {m} actuators needs {shape}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"linearisation.{name} is not finite")


def _encode_batch(plant: LatentPlant, observation: Array) -> Array:
    """Latent states ``(B, n_state)`` of finite observations ``(B, n_obs)``."""
    if not np.all(np.isfinite(observation)):
        bad = np.flatnonzero(~np.isfinite(observation).all(axis=1)).tolist()
        raise ObservationError(f"observations {bad} of the batch are not finite")
    return np.stack([plant.encode(row) for row in observation])


def _riccati(lin: Linearisation) -> tuple[Array, Array, Array]:
    """Gain ``K``, Riccati solution ``P`` and closed-loop poles of the discrete LQR."""
    import control

    try:
        gain, riccati, poles = control.dlqr(lin.A, lin.B, lin.Q, lin.R)
    except ValueError as error:  # numpy's LinAlgError and python-control's argument errors
        raise ValueError(
            f"no discrete LQR solution for this linearisation ({error}); (A, B) must be "
            "stabilisable, (A, Q) detectable and R positive definite"
        ) from error
    return np.asarray(gain), np.asarray(riccati), np.asarray(poles)


class LQRController(StatelessController):
    r"""The discrete LQR of a linearised latent plant, :math:`u = u_{eq} - K (z - z_{eq})`.

    ``K`` minimises :math:`\sum_k \delta z_k^T Q_z \delta z_k + \delta u_k^T R \delta u_k` for
    the linear model (the affine residual ``c`` is ignored, so linearise at an equilibrium);
    the action is clipped to the plant's actuator bounds.

    Parameters
    ----------
    plant : LatentPlant
        Gives the state encoder and the actuator bounds.
    linearisation : Linearisation
        The point, ``A``, ``B``, ``Q`` and ``R`` (from :func:`~symctl.control.linearise`).

    Attributes
    ----------
    gain : ndarray, shape (n_u, n_state)
        ``K``.
    riccati : ndarray, shape (n_state, n_state)
        The solution ``P`` of the discrete algebraic Riccati equation.
    poles : ndarray, shape (n_state,)
        Eigenvalues of ``A - B K``.

    Raises
    ------
    ValueError
        If the linearisation does not fit the plant or has no LQR solution.
    """

    def __init__(self, plant: LatentPlant, linearisation: Linearisation) -> None:
        _check_linearisation(plant, linearisation)
        if linearisation.residual > _RESIDUAL_WARNING:
            warnings.warn(
                f"the linearisation point is not an equilibrium (|c| = "
                f"{linearisation.residual:.3g}); LQR ignores the residual, LinearMPC does not",
                stacklevel=2,
            )
        self.plant, self.linearisation = plant, linearisation
        self.n_obs = plant.n_obs
        self.gain, self.riccati, self.poles = _riccati(linearisation)

    def act(self, observation: Array) -> Array:
        """Clipped LQR actions ``(B, n_u)`` for observations ``(B, n_obs)``."""
        lin = self.linearisation
        dz = _encode_batch(self.plant, observation) - lin.z_eq
        u = lin.u_eq - dz @ self.gain.T
        return np.clip(u, self.plant.action_low, self.plant.action_high)


@dataclass(frozen=True, eq=False)
class LinearMPCStep:
    r"""The outcome of one linear-MPC solve.

    Attributes
    ----------
    u : ndarray, shape (n_u,)
        The command to apply, inside the actuator bounds.
    status : str
        OSQP's status (``'solved'``, ``'maximum iterations reached'``, ...).
    success : bool
        Whether OSQP solved the QP; otherwise ``u`` and ``plan`` come from the shifted
        previous plan (``u_eq`` clipped when there is none).
    solve_time_s : float
        Wall time of the step (building ``q`` and the bounds, and the OSQP solve).
    iterations : int
        ADMM iterations.
    plan : ndarray, shape (N, n_u)
        The planned commands :math:`u_0, \dots, u_{N-1}`.
    qp_x, qp_y : ndarray
        The QP's primal and dual solution (the next step's warm start).
    """

    u: Array
    status: str
    success: bool
    solve_time_s: float
    iterations: int
    plan: Array
    qp_x: Array
    qp_y: Array


@dataclass(frozen=True, eq=False)
class LinearMPCState:
    """What :meth:`LinearMPC.predict` remembers for every member of a batch.

    Attributes
    ----------
    steps : ndarray of int, shape (B,)
        Step index ``t`` of the next observation in its episode.
    previous : tuple of LinearMPCStep or None, length B
        The last solve of every member (``None`` at the start of an episode).
    """

    steps: NDArray[np.int64]
    previous: tuple[LinearMPCStep | None, ...]


class LinearMPC:
    r"""Linear MPC on a linearised latent plant: a condensed QP solved by OSQP.

    With :math:`\delta u = (\delta u_0, \dots, \delta u_{N-1})`, the predictions
    :math:`\delta z_k = A^k \delta z_0 + \sum_{j<k} A^{k-1-j} (B \delta u_j + c)` and the
    reference deviations :math:`r_k = z_{ref}(t + k) - z_{eq}`, the controller solves

    .. math:: \min_{\delta u,\, s \ge 0}\ \sum_{k=0}^{N-1} \delta u_k^T R\, \delta u_k
              + \sum_{k=1}^{N-1} (\delta z_k - r_k)^T Q (\delta z_k - r_k)
              + (\delta z_N - r_N)^T P (\delta z_N - r_N)
              + \rho_1 \mathbf{1}^T s + \rho_2 |s|^2

    subject to :math:`u_{low} - u_{eq} \le \delta u_k \le u_{high} - u_{eq}` and, with a
    soft state bound ``b``, :math:`|\delta z_k| \le b + s_k` for ``k = 1..N``. ``P`` solves
    the discrete Riccati equation, so while no bound is active the first move is the LQR
    move. ``z_ref(t)`` is the plant's encoded reference of the observation reached at step
    ``t`` (constant at ``z_eq``: no tracking term). The first move of the plan is applied.

    Parameters
    ----------
    plant : LatentPlant
        Gives the encoder, the actuator bounds and the reference.
    linearisation : Linearisation
        The point, ``A``, ``B``, ``c``, ``Q`` and ``R``.
    horizon : int, default 20
        ``N``.
    soft_state_bound : float or array_like of shape (n_state,), optional
        ``b``: the latent box :math:`|z - z_{eq}| \le b`, softened by slack variables so the
        QP stays feasible (``inf`` entries leave a dimension free).
    slack_l1, slack_quadratic : float, default 1e3 and 1e2
        :math:`\rho_1, \rho_2`, the penalties on the slacks.
    eps_abs, eps_rel : float, default 1e-6
        OSQP tolerances.
    max_iter : int, default 4000
        OSQP iteration limit; reaching it counts as a failure.
    polishing : bool, default False
        OSQP's solution polishing (exact active-set solutions at extra cost). OSQP 1.x prints
        a line on every solve with no active bound while polishing, whatever ``verbose``
        says (osqp/osqp#785).
    solver_options : dict, optional
        Further OSQP 1.x settings (unknown names are errors).

    Attributes
    ----------
    riccati : ndarray, shape (n_state, n_state)
        The terminal weight ``P``.
    n_solves, n_failures : int
        Solves so far and how many of them OSQP did not solve.
    solve_times_s : list of float
        Wall time of every solve (for latency statistics).

    Raises
    ------
    ValueError
        If the horizon is not a positive integer, the bounds or weights are invalid, or the
        linearisation does not fit the plant.
    """

    def __init__(
        self,
        plant: LatentPlant,
        linearisation: Linearisation,
        horizon: int = 20,
        soft_state_bound: ArrayLike | None = None,
        slack_l1: float = 1e3,
        slack_quadratic: float = 1e2,
        eps_abs: float = 1e-6,
        eps_rel: float = 1e-6,
        max_iter: int = 4000,
        polishing: bool = False,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise MPCConfigError(f"horizon must be an integer >= 1, got {horizon!r}")
        if not (slack_l1 >= 0 and slack_quadratic >= 0 and slack_l1 + slack_quadratic > 0):
            raise MPCConfigError(
                "slack_l1 and slack_quadratic must be >= 0 and not both 0, got "
                f"{slack_l1} and {slack_quadratic}"
            )
        _check_linearisation(plant, linearisation)
        self.plant, self.linearisation, self.horizon = plant, linearisation, int(horizon)
        self.n_obs = plant.n_obs
        _, self.riccati, _ = _riccati(linearisation)
        self._bound = self._soft_bound(soft_state_bound)
        self._build_prediction()
        self._build_qp(slack_l1, slack_quadratic)
        refs = plant.latent_references() - linearisation.z_eq
        self._references = refs if np.any(refs != 0) else None
        self._setup_solver(eps_abs, eps_rel, max_iter, polishing, dict(solver_options or {}))
        self.n_solves, self.n_failures = 0, 0
        self.solve_times_s: list[float] = []

    # -- construction ----------------------------------------------------------------------

    def _soft_bound(self, bound: ArrayLike | None) -> Array | None:
        if bound is None:
            return None
        n = self.plant.n_state
        b = np.asarray(bound, np.float64)
        if b.ndim > 1 or b.size not in (1, n):
            raise MPCConfigError(
                f"soft_state_bound must be a scalar or of shape ({n},), got {b.shape}"
            )
        b = np.broadcast_to(b.ravel(), (n,)).copy()
        if np.any(np.isnan(b)) or np.any(b <= 0):
            raise MPCConfigError(f"soft_state_bound must be positive (inf: no bound), got {b}")
        return b if np.any(np.isfinite(b)) else None

    def _build_prediction(self) -> None:
        """Stacked predictions ``dz_{1..N} = Sx dz_0 + Su du + Sc``."""
        lin, n_steps = self.linearisation, self.horizon
        n, m = lin.B.shape
        powers = [np.eye(n)]
        for _ in range(n_steps):
            powers.append(lin.A @ powers[-1])
        self._Sx = np.vstack(powers[1:])
        self._Su = np.zeros((n_steps * n, n_steps * m))
        for k in range(1, n_steps + 1):
            for j in range(k):
                self._Su[(k - 1) * n : k * n, j * m : (j + 1) * m] = powers[k - 1 - j] @ lin.B
        self._Sc = np.concatenate(
            [np.sum(powers[:k], axis=0) @ lin.c for k in range(1, n_steps + 1)]
        )

    def _build_qp(self, slack_l1: float, slack_quadratic: float) -> None:
        """Hessian, linear-term maps and constraint matrix (built once)."""
        lin, n_steps = self.linearisation, self.horizon
        n, m = lin.B.shape
        q_bar = sp.block_diag([lin.Q] * (n_steps - 1) + [self.riccati]).toarray()
        weighted = 2.0 * self._Su.T @ q_bar
        hessian = weighted @ self._Su + 2.0 * np.kron(np.eye(n_steps), lin.R)
        self._F, self._G = weighted @ self._Sx, weighted  # q_u = F dz0 + G (Sc - r)
        n_u = n_steps * m
        u_low = np.tile(self.plant.action_low - lin.u_eq, n_steps)
        u_high = np.tile(self.plant.action_high - lin.u_eq, n_steps)
        if self._bound is None:
            self._P = sp.csc_matrix(np.triu(hessian))
            self._A = sp.identity(n_u, format="csc")
            self._rows = np.arange(0)
            self._q_slack = np.zeros(0)
            self._l, self._u = u_low, u_high
            return
        bounded = np.flatnonzero(np.isfinite(self._bound))
        self._rows = (np.arange(n_steps)[:, None] * n + bounded).ravel()  # rows of dz_{1..N}
        n_s = len(self._rows)
        su, eye = self._Su[self._rows], sp.identity(n_s)
        self._P = sp.block_diag(
            [sp.csc_matrix(np.triu(hessian)), 2.0 * slack_quadratic * eye], format="csc"
        )
        self._A = sp.bmat(
            [
                [sp.identity(n_u), None],
                [su, -eye],  # dz - s <= b
                [su, eye],  # dz + s >= -b
                [None, eye],  # s >= 0
            ],
            format="csc",
        )
        self._q_slack = np.full(n_s, float(slack_l1))
        self._b_rows = np.tile(self._bound[bounded], n_steps)
        inf = np.full(n_s, np.inf)
        self._l = np.concatenate([u_low, -inf, -self._b_rows, np.zeros(n_s)])
        self._u = np.concatenate([u_high, self._b_rows, inf, inf])

    def _setup_solver(
        self, eps_abs: float, eps_rel: float, max_iter: int, polishing: bool, options: dict
    ) -> None:
        import osqp

        settings = {
            "verbose": False,
            "warm_starting": True,
            "polishing": polishing,
            "eps_abs": eps_abs,
            "eps_rel": eps_rel,
            "max_iter": max_iter,
        }
        settings.update(options)
        self._solver = osqp.OSQP()
        q = self._linear_term(np.zeros(self.plant.n_state), 0)
        self._solver.setup(self._P, q, self._A, self._l, self._u, **settings)
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self.n_variables, self.n_constraints = self._A.shape[1], self._A.shape[0]

    # -- one solve -------------------------------------------------------------------------

    def _linear_term(self, dz0: Array, t: int) -> Array:
        offset = self._Sc
        if self._references is not None:
            last = len(self._references) - 1
            idx = np.clip(t + np.arange(1, self.horizon + 1), 0, last)
            offset = offset - self._references[idx].ravel()
        return np.concatenate([self._F @ dz0 + self._G @ offset, self._q_slack])

    def _shifted(self, previous: LinearMPCStep | None) -> tuple[Array, Array]:
        """The previous solution one stage on (last stage repeated); zeros without one."""
        if previous is None:
            return np.zeros(self.n_variables), np.zeros(self.n_constraints)
        m, n_s = self.plant.n_actions, len(self._rows)
        per_stage = n_s // self.horizon
        x, y = previous.qp_x, previous.qp_y
        n_u = self.horizon * m
        parts_x = [_shift(x[:n_u], m), _shift(x[n_u:], per_stage)]
        parts_y = [_shift(y[:n_u], m)]
        parts_y += [_shift(y[n_u + i * n_s : n_u + (i + 1) * n_s], per_stage) for i in range(3)]
        return np.concatenate(parts_x), np.concatenate(parts_y)

    def solve(
        self, z: ArrayLike, t: int = 0, previous: LinearMPCStep | None = None
    ) -> LinearMPCStep:
        """Solve the QP from latent state ``z`` at step ``t`` of the episode.

        Parameters
        ----------
        z : array_like, shape (n_state,)
            The current latent state.
        t : int, default 0
            Step index of the current observation (selects the reference).
        previous : LinearMPCStep, optional
            The last solve of this episode: warm start, and fallback plan if OSQP fails.

        Returns
        -------
        LinearMPCStep

        Raises
        ------
        ValueError
            If ``z`` is not a finite vector of the latent dimension.
        """
        start = time.perf_counter()
        lin, m = self.linearisation, self.plant.n_actions
        z = np.asarray(z, np.float64)
        if z.shape != lin.z_eq.shape or not np.all(np.isfinite(z)):
            raise ValueError(f"z must be a finite latent state of shape {lin.z_eq.shape}, got {z}")
        dz0 = z - lin.z_eq
        x0, y0 = self._shifted(previous)
        if self._bound is None:
            self._solver.update(q=self._linear_term(dz0, t))
        else:
            free = (self._Sx @ dz0 + self._Sc)[self._rows]
            n_u, n_s = self.horizon * m, len(self._rows)
            self._u[n_u : n_u + n_s] = self._b_rows - free
            self._l[n_u + n_s : n_u + 2 * n_s] = -self._b_rows - free
            self._solver.update(q=self._linear_term(dz0, t), l=self._l, u=self._u)
        self._solver.warm_start(x=x0, y=y0)
        result = self._solver.solve(raise_error=False)
        success = result.info.status_val == self._solved and bool(np.all(np.isfinite(result.x)))
        x, y = (result.x.copy(), result.y.copy()) if success else (x0, y0)
        plan = np.clip(
            lin.u_eq + x[: self.horizon * m].reshape(self.horizon, m),
            self.plant.action_low,
            self.plant.action_high,
        )
        elapsed = time.perf_counter() - start
        self.n_solves += 1
        self.n_failures += not success
        self.solve_times_s.append(elapsed)
        return LinearMPCStep(
            u=plan[0],
            status=str(result.info.status),
            success=success,
            solve_time_s=elapsed,
            iterations=int(result.info.iter),
            plan=plan,
            qp_x=x,
            qp_y=y,
        )

    # -- the controller protocol -----------------------------------------------------------

    def predict(
        self,
        observation: Array,
        state: LinearMPCState | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, LinearMPCState]:
        """SB3's ``predict``: the first planned moves and the advanced :class:`LinearMPCState`.

        Raises
        ------
        ValueError
            If the observations have the wrong width or are not finite, or ``state`` belongs
            to a batch of another size.
        """
        obs, single = as_batch(observation, self.n_obs)
        z = _encode_batch(self.plant, obs)
        batch = len(obs)
        if state is None:
            steps = np.zeros(batch, np.int64)
            previous: list[LinearMPCStep | None] = [None] * batch
        elif len(state.steps) != batch:
            raise ValueError(
                f"state is for a batch of {len(state.steps)}, got {batch} observations"
            )
        else:
            steps, previous = state.steps.copy(), list(state.previous)
        if episode_start is not None:
            for i in np.flatnonzero(np.asarray(episode_start, dtype=bool)):
                steps[i], previous[i] = 0, None
        results = [self.solve(z[i], int(steps[i]), previous[i]) for i in range(batch)]
        action = np.stack([r.u for r in results])
        new_state = LinearMPCState(steps + 1, tuple(results))
        return (action[0] if single else action), new_state

    def reset_statistics(self) -> None:
        """Zero the solve and failure counters and forget the solve times."""
        self.n_solves, self.n_failures = 0, 0
        self.solve_times_s = []


def _shift(values: Array, width: int) -> Array:
    """Drop the first stage of ``width`` entries and repeat the last one."""
    if width == 0 or len(values) == 0:
        return values.copy()
    return np.concatenate([values[width:], values[-width:]])
