r"""LQR and the linear MPC on the latent model linearised at an equilibrium.

Both controllers work in deviation variables about the point of a
:class:`~symctl.control.plant.Linearisation`, :math:`\delta z = z - z_{eq}` and
:math:`\delta u = u - u_{eq}`, with the affine model

.. math:: \delta z_{k+1} = A\,\delta z_k + B\,\delta u_k + c,

whose inputs are the real actuators and whose residual ``c`` is zero at an equilibrium.

- :class:`LQRController`: :math:`u = u_{eq} - K\,\delta z` with the gain of
  ``control.dlqr(A, B, Q_z, R)``, clipped to the actuator bounds.
- :class:`LinearMPC`: a sparse QP over the predicted states and the moves, solved by OSQP,
  with the Riccati solution as terminal weight (so for small states its first move is the
  LQR move), box bounds on the real actuators and optional soft bounds on the latent state.
  The QP matrices are built once; every step updates only the dynamics' right-hand side
  (and ``q`` where there is a reference).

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
    r"""Linear MPC on a linearised latent plant: a QP solved by OSQP.

    With the reference deviations :math:`r_k = z_{ref}(t + k) - z_{eq}`, the controller solves

    .. math:: \min_{\delta z,\, \delta u,\, s \ge 0}\ \sum_{k=0}^{N-1} \delta u_k^T R\, \delta u_k
              + \sum_{k=1}^{N-1} (\delta z_k - r_k)^T Q (\delta z_k - r_k)
              + (\delta z_N - r_N)^T P (\delta z_N - r_N)
              + \rho_1 \mathbf{1}^T s + \rho_2 |s|^2

    over the predicted states :math:`\delta z_1, \dots, \delta z_N` and the moves
    :math:`\delta u_0, \dots, \delta u_{N-1}`, with the dynamics
    :math:`\delta z_{k+1} = A\,\delta z_k + B\,\delta u_k + c` as equality constraints
    from the current :math:`\delta z_0`,
    subject to :math:`u_{low} - u_{eq} \le \delta u_k \le u_{high} - u_{eq}` and, with a
    soft state bound ``b``, :math:`|\delta z_k| \le b + s_k` for ``k = 1..N``. ``P`` solves
    the discrete Riccati equation, so while no bound is active the first move is the LQR
    move. ``z_ref(t)`` is the plant's encoded reference of the observation reached at step
    ``t`` (constant at ``z_eq``: no tracking term). The first move of the plan is applied.

    The QP has two forms with the same solution. *Sparse*: the states stay variables and the
    dynamics are equality constraints (a banded KKT matrix). *Condensed*: the states are
    eliminated, :math:`\delta z = M \delta u + Z_x \delta z_0 + z_c`, leaving the ``N m``
    moves with a dense Hessian. OSQP factorises the KKT matrix once, so the smaller one
    wins: with 8 actuators and 2 latent states (Burgers) the sparse form solves about four
    times faster, with 1 actuator and 6 states (the cavity) the condensed form does
    (``benchmarks/mpc_latency.py``). ``form="auto"`` takes the condensed form when there
    are at most as many actuators as latent states.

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
    form : {"auto", "sparse", "condensed"}, default "auto"
        The QP's form (above).

    Attributes
    ----------
    riccati : ndarray, shape (n_state, n_state)
        The terminal weight ``P``.
    form : str
        The form in use, ``"sparse"`` or ``"condensed"``.
    n_solves, n_failures : int
        Solves so far and how many of them OSQP did not solve.
    solve_times_s : list of float
        Wall time of every solve (for latency statistics).

    Raises
    ------
    ValueError
        If the horizon is not a positive integer, the bounds or weights are invalid, the form
        is unknown, or the linearisation does not fit the plant.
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
        form: str = "auto",
    ) -> None:
        if form not in ("auto", "sparse", "condensed"):
            raise MPCConfigError(f"form must be 'auto', 'sparse' or 'condensed', got {form!r}")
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
        refs = plant.latent_references() - linearisation.z_eq
        self._tracking = (  # -2 Q r and -2 P r of every reference row
            (-2.0 * refs @ linearisation.Q.T, -2.0 * refs @ self.riccati.T)
            if np.any(refs != 0)
            else None
        )
        if form == "auto":
            form = "condensed" if plant.n_actions <= plant.n_state else "sparse"
        self.form = form
        self._build_qp(slack_l1, slack_quadratic)
        if form == "condensed":
            self._condense()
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

    def _build_qp(self, slack_l1: float, slack_quadratic: float) -> None:
        """The sparse QP: Hessian, constraint matrix and the bounds (built once).

        Variables ``x = (dz_1 .. dz_N, du_0 .. du_{N-1}, s)``; constraint rows: the
        dynamics (``l = u``, the only rows whose bounds change with ``dz_0``), the actuator
        box, and with a soft state bound ``dz - s <= b``, ``dz + s >= -b`` and ``s >= 0``.
        """
        lin, n_steps = self.linearisation, self.horizon
        n, m = lin.B.shape
        n_z, n_u = n_steps * n, n_steps * m
        bounded = np.arange(0) if self._bound is None else np.flatnonzero(np.isfinite(self._bound))
        n_s = n_steps * len(bounded)
        weights = [lin.Q] * (n_steps - 1) + [self.riccati] + [lin.R] * n_steps
        self._P = sp.block_diag([*weights, slack_quadratic * sp.identity(n_s)], format="csc") * 2.0
        self._P = sp.triu(self._P, format="csc")
        dynamics = sp.hstack(
            [
                sp.identity(n_z) - sp.kron(sp.eye(n_steps, k=-1), lin.A),
                -sp.kron(sp.identity(n_steps), lin.B),
                sp.csc_matrix((n_z, n_s)),
            ]
        )
        box = sp.hstack([sp.csc_matrix((n_u, n_z)), sp.identity(n_u), sp.csc_matrix((n_u, n_s))])
        rows = [dynamics, box]
        u_low = np.tile(self.plant.action_low - lin.u_eq, n_steps)
        u_high = np.tile(self.plant.action_high - lin.u_eq, n_steps)
        lower, upper = [np.zeros(n_z), u_low], [np.zeros(n_z), u_high]
        if n_s:
            select = sp.kron(sp.identity(n_steps), sp.identity(n, format="csr")[bounded])
            no_u, eye = sp.csc_matrix((n_s, n_u)), sp.identity(n_s)
            rows += [
                sp.hstack([select, no_u, -eye]),  # dz - s <= b
                sp.hstack([select, no_u, eye]),  # dz + s >= -b
                sp.hstack([sp.csc_matrix((n_s, n_z + n_u)), eye]),  # s >= 0
            ]
            b, inf = np.tile(np.asarray(self._bound)[bounded], n_steps), np.full(n_s, np.inf)
            lower += [-inf, -b, np.zeros(n_s)]
            upper += [b, inf, inf]
        self._A = sp.vstack(rows, format="csc")
        self._l, self._u = np.concatenate(lower), np.concatenate(upper)
        self._q_fixed = np.concatenate([np.zeros(n_z + n_u), np.full(n_s, float(slack_l1))])
        self._offset = np.tile(lin.c, n_steps)  # the dynamics' right-hand side less A dz_0
        self._moves_at = n_z  # where du_0 starts in x
        # the indices that move every block of x and of y one stage on (the warm start)
        self._x_shift = _stage_shift([(n_z, n), (n_u, m), (n_s, len(bounded))])
        self._y_shift = _stage_shift(
            [(n_z, n), (n_u, m)] + [(n_s, len(bounded))] * (3 if n_s else 0)
        )

    def _condense(self) -> None:
        """Eliminate the states from the sparse QP: ``dz = M du + Z_x dz_0 + z_c``.

        Every constraint row ``a_z dz + a_u du + a_s s`` becomes ``(a_z M + a_u) du + a_s s``
        with its bounds shifted by ``-a_z (Z_x dz_0 + z_c)``; the cost becomes
        ``du^T (M^T W M + R) du + du^T M^T (W z_free + q_z)`` up to a constant.
        """
        lin, n_steps = self.linearisation, self.horizon
        n, m = lin.B.shape
        n_z, n_u = n_steps * n, n_steps * m
        n_s = len(self._q_fixed) - n_z - n_u
        propagate = np.linalg.inv(np.eye(n_z) - np.kron(np.eye(n_steps, k=-1), lin.A))
        moves = propagate @ np.kron(np.eye(n_steps), lin.B)  # M: (n_z, n_u)
        self._z_x, self._z_c = propagate[:, :n] @ lin.A, propagate @ self._offset
        full = (self._P + sp.triu(self._P, k=1).T).toarray()  # the symmetric Hessian
        w, r = full[:n_z, :n_z], full[n_z : n_z + n_u, n_z : n_z + n_u]
        hessian = moves.T @ w @ moves + r
        self._P = sp.block_diag(
            [sp.csc_matrix(np.triu(hessian)), sp.csc_matrix(full[n_z + n_u :, n_z + n_u :])],
            format="csc",
        )
        self._moves_t, self._w_free = moves.T, moves.T @ w  # q_u = M^T (W z_free + q_z)
        rows = self._A[n_z:]
        self._state_part = rows[:, :n_z].tocsr()
        self._A = sp.hstack(
            [
                sp.csc_matrix(self._state_part @ moves) + rows[:, n_z : n_z + n_u],
                rows[:, n_z + n_u :],
            ],
            format="csc",
        )
        self._l_base, self._u_base = self._l[n_z:].copy(), self._u[n_z:].copy()
        self._l, self._u = self._l_base.copy(), self._u_base.copy()
        self._q_fixed = self._q_fixed[n_z:]
        self._moves_at = 0
        per_stage = n_s // n_steps
        self._x_shift = _stage_shift([(n_u, m), (n_s, per_stage)])
        self._y_shift = _stage_shift([(n_u, m)] + [(n_s, per_stage)] * (3 if n_s else 0))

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
        self._solver.setup(self._P, self._q_fixed, self._A, self._l, self._u, **settings)
        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self.n_variables, self.n_constraints = self._A.shape[1], self._A.shape[0]

    # -- one solve -------------------------------------------------------------------------

    def _state_tracking(self, t: int) -> Array | None:
        """The tracking terms ``-2 Q r_k``, ``-2 P r_N`` on the states (None: no reference)."""
        if self._tracking is None:
            return None
        q_stage, q_terminal = self._tracking
        idx = np.clip(t + np.arange(1, self.horizon + 1), 0, len(q_stage) - 1)
        tracking = q_stage[idx]
        tracking[-1] = q_terminal[idx[-1]]
        return tracking.ravel()

    def _linear_term(self, t: int) -> Array:
        """``q`` of the sparse QP: the slack penalty and the tracking terms."""
        tracking = self._state_tracking(t)
        if tracking is None:
            return self._q_fixed
        q = self._q_fixed.copy()
        q[: tracking.size] = tracking
        return q

    def _update(self, dz0: Array, t: int) -> None:
        """Set the QP's vectors for the state ``dz0`` at step ``t``."""
        if self.form == "sparse":  # the dynamics' rows: dz_1 - B du_0 = A dz_0 + c, ...
            rhs = self._offset.copy()
            rhs[: len(dz0)] += self.linearisation.A @ dz0
            self._l[: len(rhs)] = self._u[: len(rhs)] = rhs
            if self._tracking is None:
                self._solver.update(l=self._l, u=self._u)
            else:
                self._solver.update(q=self._linear_term(t), l=self._l, u=self._u)
            return
        free = self._z_x @ dz0 + self._z_c
        q = self._q_fixed.copy()
        q[: self._w_free.shape[0]] = self._w_free @ free
        tracking = self._state_tracking(t)
        if tracking is not None:
            q[: self._w_free.shape[0]] += self._moves_t @ tracking
        if self._state_part.nnz:
            shift = self._state_part @ free
            np.subtract(self._l_base, shift, out=self._l)
            np.subtract(self._u_base, shift, out=self._u)
            self._solver.update(q=q, l=self._l, u=self._u)
        else:
            self._solver.update(q=q)

    def _shifted(self, previous: LinearMPCStep | None) -> tuple[Array, Array]:
        """The previous solution one stage on (last stage repeated); zeros without one."""
        if previous is None:
            return np.zeros(self.n_variables), np.zeros(self.n_constraints)
        return previous.qp_x[self._x_shift], previous.qp_y[self._y_shift]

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
        x0, y0 = self._shifted(previous)
        self._update(z - lin.z_eq, t)
        self._solver.warm_start(x=x0, y=y0)
        result = self._solver.solve(raise_error=False)
        success = result.info.status_val == self._solved and bool(np.all(np.isfinite(result.x)))
        x, y = (result.x.copy(), result.y.copy()) if success else (x0, y0)
        at = self._moves_at
        plan = np.clip(
            lin.u_eq + x[at : at + self.horizon * m].reshape(self.horizon, m),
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


def _stage_shift(blocks: list[tuple[int, int]]) -> NDArray[np.intp]:
    """Indices that drop the first stage of each block and repeat its last.

    ``blocks`` lists ``(size, width per stage)`` of consecutive blocks of a vector.
    """
    parts, offset = [], 0
    for size, width in blocks:
        idx = np.arange(size)
        if width and size:
            idx = np.concatenate([idx[width:], idx[-width:]])
        parts.append(offset + idx)
        offset += size
    return np.concatenate(parts).astype(np.intp)
