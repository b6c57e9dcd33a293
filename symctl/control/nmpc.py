r"""Latent nonlinear MPC: multiple shooting over the sparse latent map.

At step ``t`` of an episode, with observation ``y``, :class:`LatentNMPC` solves

.. math::
    \min_{z_0, u_0, z_1, \dots, u_{N-1}, z_N} \; \sum_{k=1}^{N} \ell_{t+k}(z_k, u_{k-1})
    \quad \text{s.t.} \quad z_0 = \varphi_x(y), \quad z_{k+1} = G(z_k, u_k), \quad
    u_{low} \le u_k \le u_{high},

with :math:`G(z, u) = F(z, \varphi_u(u))` the plant's map on real commands
(:meth:`~symctl.control.LatentPlant.step`) and one of two stage costs:

- ``cost="latent"`` (default):
  :math:`\ell_s = \lVert z - z_{ref}(s)\rVert^2_{Q_z(s)} + r \lVert u - u_{ref}\rVert^2`, with
  :math:`z_{ref}(s) = \varphi_x(y_{ref}(s))` and
  :math:`Q_z(s) = q J_\psi(z_{ref}(s))^\top J_\psi(z_{ref}(s))`, the observation cost pulled
  back through the decoder Jacobian at that stage's reference (one matrix per reference row:
  constant for Burgers, following the reference flow for Navier--Stokes);
- ``cost="exact"``: the env's own stage cost on the decoded prediction,
  :math:`\ell_s = q \lVert \psi_x(z) - y_{ref}(s)\rVert^2 + r \lVert u - u_{ref}\rVert^2`.

``y_ref(s)`` is :meth:`~symctl.control.LatentPlant.reference`: the reward of step ``t``
compares the observation reached, ``z_1``, with reference index ``t + 1``. The decision
variables are ordered stage by stage, ``w = (z_0, u_0, z_1, u_1, \dots, u_{N-1}, z_N)``, and
``z_0`` is fixed by equal lower and upper bounds. The references (and the weights ``Q_z``)
are the NLP's parameters, so the solver is built once and only called per step.

Every solve is warm-started from the previous solution shifted by one stage (primal and
multipliers), checked (``stats()["success"]`` and a finite solution) and reported as an
:class:`MPCStep`. A failed solve applies the next move of the last successful plan (or
``u_ref`` clipped to the bounds when there is none) and is counted in
:attr:`LatentNMPC.n_failures`.

Three measures keep ``sqpmethod`` (``qrqp``, exact Hessian, ``eigen-clip``) reliable; each
was needed on 6-state models, where without them up to a third of the solves failed:

- the solver works on scaled variables ``w / d`` (:func:`_variable_scale`), which keeps the
  Hessian blocks away from clustered eigenvalues: on those CasADi's eigen-decomposition does
  not converge and ``sqpmethod`` stops without a status (casadi/casadi#2973);
- the cost has a term ``|z_0 - z_init|^2 / 2``, zero on the feasible set, which gives the
  ``z_0`` block (otherwise only dynamics curvature, eigenvalues near zero) the same help;
- ``Search_Direction_Becomes_Too_Small`` at a feasible point is accepted as converged: it is
  what a warm start that is already optimal, but whose multipliers are not, ends in.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from symctl.control._nmpc_nlp import _nlp, _options, _stage_parameters, _variable_scale
from symctl.control.plant import LatentPlant
from symctl.controllers.base import Array, as_batch
from symctl.errors import MPCConfigError, ObservationError, UnknownNameError

__all__ = [
    "COSTS",
    "SOLVERS",
    "LatentNMPC",
    "MPCConfigError",
    "MPCStep",
    "NMPCMemory",
    "ObservationError",
    "WarmStart",
]

logger = logging.getLogger(__name__)

COSTS = ("latent", "exact")
"""Stage costs of :class:`LatentNMPC`."""

SOLVERS = ("sqpmethod", "ipopt")
"""NLP solvers of :class:`LatentNMPC` (CasADi ``nlpsol`` plugins)."""


@dataclass(frozen=True, eq=False)
class MPCStep:
    """The result of one MPC solve.

    Attributes
    ----------
    u : ndarray, shape (n_u,)
        The command applied, in physical units and within the bounds (the fallback move when
        the solve failed).
    success : bool
        Whether the solver reported success with a finite solution.
    status : str
        The solver's ``return_status`` (or the error it raised).
    solve_time_s : float
        Wall time of the solver call (without the encoding and the warm-start shift).
    iterations : int
        Solver iterations.
    cost : float
        Optimal value of the NLP (NaN when the solver raised).
    """

    u: Array
    success: bool
    status: str
    solve_time_s: float
    iterations: int
    cost: float


class WarmStart(NamedTuple):
    """Initial guess of an NLP solve: primal variables and multipliers.

    Attributes
    ----------
    x : ndarray, shape (N (n_z + n_u) + n_z,)
        Decision variables ``(z_0, u_0, ..., u_{N-1}, z_N)``, unscaled (the variable
        scaling of the solver stays inside :meth:`LatentNMPC.solve`).
    lam_x : ndarray, shape (N (n_z + n_u) + n_z,)
        Multipliers of the bounds.
    lam_g : ndarray, shape (N n_z,)
        Multipliers of the dynamics constraints.
    """

    x: Array
    lam_x: Array
    lam_g: Array


@dataclass(frozen=True, eq=False)
class NMPCMemory:
    """What :class:`LatentNMPC` remembers of one batch member between steps.

    ``predict`` returns a tuple of these as its ``state``; a default instance is the start of
    an episode.

    Attributes
    ----------
    step : int
        Steps taken in the episode: the current observation is compared with reference
        ``step`` and the prediction ``z_k`` with reference ``step + k``.
    warm_start : WarmStart or None
        Initial guess of the next solve: the last successful plan shifted forward ``age``
        stages, with its multipliers (``None`` for a cold start).
    age : int
        How many stages the plan has been shifted (the first move of ``warm_start`` is the
        plan's move ``age``).
    """

    step: int = 0
    warm_start: WarmStart | None = None
    age: int = 0


class LatentNMPC:
    """Latent nonlinear MPC behind SB3's ``predict`` protocol.

    Parameters
    ----------
    plant : LatentPlant
        The latent model with its encoders, decoder, bounds and cost.
    horizon : int
        Prediction horizon ``N`` (>= 1).
    cost : {"latent", "exact"}
        Stage cost (see the module docstring).
    solver : {"sqpmethod", "ipopt"}
        ``sqpmethod`` (default): SQP with the ``qrqp`` QP solver, exact Hessian convexified by
        eigenvalue clipping. ``ipopt``: the robust reference, warm-started with
        ``warm_start_init_point='yes'``.
    max_iter : int
        Iteration limit of the solver (>= 0); reaching it counts as a failure.
    tol : float
        Stopping tolerance (``tol_pr`` and ``tol_du`` of ``sqpmethod``, ``tol`` of IPOPT).
    solver_options : mapping, optional
        Further ``nlpsol`` options, merged over the defaults (nested ``qpsol_options`` and
        ``ipopt`` dictionaries are merged too).

    Attributes
    ----------
    n_solves, n_failures : int
        Solver calls and failed solves since construction (or :meth:`reset_statistics`).
    solve_times : list of float
        Wall time of every solver call, in seconds.
    last_steps : tuple of MPCStep
        The results of the last :meth:`predict` call, one per batch member.

    Raises
    ------
    TypeError
        If ``plant`` is not a :class:`~symctl.control.LatentPlant`.
    MPCConfigError
        If ``horizon``, ``max_iter`` or ``tol`` is out of range.
    UnknownNameError
        If ``cost`` or ``solver`` is not known.

    Examples
    --------
    A scalar map ``z+ = 1.1 z + u`` with ``|u| <= 1``, driven from ``z = 2`` to zero:

    >>> from symctl.symbolic import LatentModel
    >>> latent = LatentModel([[1, 0], [0, 1]], [[1.1], [1.0]], n_state=1, n_control=1)
    >>> nmpc = LatentNMPC(LatentPlant.identity(latent, [-1.0], [1.0]), horizon=10)
    >>> z, state = np.array([2.0]), None
    >>> for _ in range(10):
    ...     u, state = nmpc.predict(z, state)
    ...     z = latent.step(z, u)
    >>> bool(abs(z[0]) < 1e-3), nmpc.n_failures
    (True, 0)
    """

    def __init__(
        self,
        plant: LatentPlant,
        horizon: int = 20,
        cost: str = "latent",
        solver: str = "sqpmethod",
        *,
        max_iter: int = 50,
        tol: float = 1e-6,
        solver_options: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(plant, LatentPlant):
            raise TypeError(f"plant must be a LatentPlant, got {type(plant).__name__}")
        _check_int("horizon", horizon, 1)
        _check_int("max_iter", max_iter, 0)
        if not (isinstance(tol, int | float) and np.isfinite(tol) and tol > 0):
            raise MPCConfigError(f"tol must be a positive finite number, got {tol!r}")
        if cost not in COSTS:
            raise UnknownNameError("cost", cost, COSTS)
        if solver not in SOLVERS:
            raise UnknownNameError("solver", solver, SOLVERS)
        self.plant, self.horizon, self.cost, self.solver = plant, int(horizon), cost, solver
        self.max_iter, self.tol = int(max_iter), float(tol)
        self.n_solves, self.n_failures = 0, 0
        self.solve_times: list[float] = []
        self.last_steps: tuple[MPCStep, ...] = ()

        import casadi

        n_z, n_u, n = plant.n_state, plant.n_actions, self.horizon
        self._stage = n_z + n_u
        self._u_fallback = np.clip(plant.u_ref, plant.action_low, plant.action_high)
        self._references = _stage_parameters(plant, cost)
        self._scale = _variable_scale(n_z, n_u, n)
        nlp = _nlp(plant, n, cost, self._references.shape[1], self._scale)
        extra = dict(solver_options or {})
        cold = _options(solver, self.max_iter, self.tol, warm=False, extra=extra)
        self._cold = casadi.nlpsol("latent_nmpc", solver, nlp, cold)
        if solver == "ipopt":  # IPOPT only reads the multipliers with warm_start_init_point
            warm = _options(solver, self.max_iter, self.tol, warm=True, extra=extra)
            self._warm = casadi.nlpsol("latent_nmpc_warm", solver, nlp, warm)
        else:
            self._warm = self._cold
        n_w = n * self._stage + n_z
        self._lbx, self._ubx = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        for k in range(n):
            self._u_slice(k, self._lbx)[:] = plant.action_low
            self._u_slice(k, self._ubx)[:] = plant.action_high
        self._lbx /= self._scale
        self._ubx /= self._scale
        self._g_bound = np.zeros(n * n_z)

    # -- protocol --------------------------------------------------------------------------

    def predict(
        self,
        observation: ArrayLike,
        state: Sequence[NMPCMemory] | None = None,
        episode_start: ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, tuple[NMPCMemory, ...]]:
        """SB3's ``predict``: one NMPC solve per batch member.

        Parameters
        ----------
        observation : array_like, shape (B, n_obs) or (n_obs,)
        state : sequence of NMPCMemory, optional
            One memory per member, as returned by the previous call (``None``: all start an
            episode).
        episode_start : array_like of bool, shape (B,), optional
            Members whose memory is reset (step counter 0, cold start).
        deterministic : bool
            Ignored (the controller is deterministic).

        Returns
        -------
        action : ndarray, shape (B, n_u) or (n_u,)
        state : tuple of NMPCMemory
            The memories for the next call.

        Raises
        ------
        ValueError
            If the observation has the wrong shape (:class:`ObservationError` if it is not
            finite), or ``state`` or ``episode_start`` do not match the batch.
        """
        obs, single = as_batch(observation, self.plant.n_obs, finite=False)
        _check_finite(obs)
        memories = self._memories(state, episode_start, len(obs))
        results = [self.solve(y, m) for y, m in zip(obs, memories, strict=True)]
        self.last_steps = tuple(r[0] for r in results)
        action = np.stack([step.u for step in self.last_steps])
        return (action[0] if single else action), tuple(r[1] for r in results)

    def solve(
        self, observation: ArrayLike, memory: NMPCMemory | None = None
    ) -> tuple[MPCStep, NMPCMemory]:
        """Solve the MPC problem for one observation.

        Parameters
        ----------
        observation : array_like, shape (n_obs,)
        memory : NMPCMemory, optional
            Step counter and warm start (default: the start of an episode).

        Returns
        -------
        step : MPCStep
            The command and the solver's report.
        memory : NMPCMemory
            The memory of the next step.
        """
        y = np.asarray(observation, dtype=np.float64)
        if y.shape != (self.plant.n_obs,):
            raise ObservationError(
                f"observation must have shape ({self.plant.n_obs},), got {y.shape}"
            )
        _check_finite(y)
        memory = NMPCMemory() if memory is None else memory
        z0 = self.plant.encode(y)
        guess = memory.warm_start or self._cold_start(z0)
        n_z, scale = len(z0), self._scale
        x0, lbx, ubx = guess.x / scale, self._lbx.copy(), self._ubx.copy()
        x0[:n_z] = lbx[:n_z] = ubx[:n_z] = z0 / scale[:n_z]
        p = np.concatenate([z0, self._parameters(memory.step)])
        nlpsol = self._cold if memory.warm_start is None else self._warm
        start = time.perf_counter()
        try:
            out = nlpsol(
                x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self._g_bound, ubg=self._g_bound,
                lam_x0=guess.lam_x * scale, lam_g0=guess.lam_g,
            )  # fmt: skip
            elapsed = time.perf_counter() - start
            x = np.asarray(out["x"], dtype=np.float64).ravel() * scale
            cost = float(out["f"])
            status, converged, iterations = self._status(nlpsol, out["g"])
            success = converged and bool(np.all(np.isfinite(x)))
        except RuntimeError as error:  # CasADi raises on internal errors of the plugins
            elapsed = time.perf_counter() - start
            out, success, status, iterations, cost = {}, False, f"error: {error}", 0, np.nan
        self.n_solves += 1
        self.solve_times.append(elapsed)
        if success:
            u = self._u_slice(0, x)
            lam_x = np.asarray(out["lam_x"]).ravel() / scale
            solution = WarmStart(x, lam_x, np.asarray(out["lam_g"]).ravel())
            nxt = NMPCMemory(memory.step + 1, self._shift(solution), age=1)
        else:
            self.n_failures += 1
            logger.debug("NMPC solve failed at step %d: %s", memory.step, status)
            u, nxt = self._fallback(memory)
        u = np.clip(u, self.plant.action_low, self.plant.action_high)
        return MPCStep(u, success, status, elapsed, iterations, cost), nxt

    def reset_statistics(self) -> None:
        """Zero :attr:`n_solves` and :attr:`n_failures` and clear :attr:`solve_times`."""
        self.n_solves, self.n_failures, self.solve_times = 0, 0, []

    # -- internals -------------------------------------------------------------------------

    def _status(self, nlpsol: Any, g: Any) -> tuple[str, bool, int]:
        """``(status, converged, iterations)`` of the last solve.

        ``sqpmethod`` can stop between its Hessian and its QP (when the convexification
        fails) without setting a status: its stats then hold the previous call's status, or
        none. Such a stop shows as one more Hessian than QP evaluation.

        ``Search_Direction_Becomes_Too_Small`` at a feasible point counts as converged: the
        QP's optimality conditions at a zero step are the NLP's. It is what a warm start
        that is already optimal, but whose multipliers are not, ends in (the Armijo test
        fails on rounding, the line search updates the multipliers only partly and the dual
        test misses ``tol``).
        """
        try:
            stats = nlpsol.stats()
        except RuntimeError:  # no status was ever set
            return "Aborted", False, 0
        iterations = int(stats.get("iter_count", 0))
        if self.solver == "sqpmethod" and stats["n_call_nlp_hess_l"] > stats["n_call_QP"]:
            return "Aborted", False, iterations
        status = str(stats["return_status"])
        if status == "Search_Direction_Becomes_Too_Small":
            residual = np.asarray(g, dtype=np.float64)
            return status, bool(np.all(np.abs(residual) <= self.tol)), iterations
        return status, bool(stats["success"]), iterations

    def _u_slice(self, k: int, w: Array) -> Array:
        start = k * self._stage + self.plant.n_state
        return w[start : start + self.plant.n_actions]

    def _memories(
        self, state: Sequence[NMPCMemory] | None, episode_start: ArrayLike | None, n: int
    ) -> list[NMPCMemory]:
        if state is None:
            memories = [NMPCMemory()] * n
        else:
            memories = list(state)
            if len(memories) != n or not all(isinstance(m, NMPCMemory) for m in memories):
                raise ValueError(
                    f"state must hold one NMPCMemory per observation ({n}), as returned by "
                    "predict; pass state=None to start new episodes"
                )
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if len(starts) != n:
                raise ValueError(f"episode_start must have {n} entries, got {len(starts)}")
            memories = [NMPCMemory() if s else m for s, m in zip(starts, memories, strict=True)]
        return memories

    def _parameters(self, step: int) -> Array:
        rows = np.arange(step + 1, step + self.horizon + 1)
        return self._references[np.minimum(rows, len(self._references) - 1)].ravel()

    def _cold_start(self, z0: Array) -> WarmStart:
        """``z_k = z_0`` and ``u_k = u_ref`` (clipped) at every stage, zero multipliers."""
        stage = np.concatenate([z0, self._u_fallback])
        x = np.concatenate([np.tile(stage, self.horizon), z0])
        return WarmStart(x, np.zeros_like(x), np.zeros(self.horizon * len(z0)))

    def _shift(self, plan: WarmStart) -> WarmStart:
        """Shift a plan one stage forward; the last stage repeats the final move and state."""
        s, n_z = self._stage, self.plant.n_state

        def shift(w: Array) -> Array:  # (z_1, u_1, ..., z_N) + (u_{N-1}, z_N)
            return np.concatenate([w[s:], w[len(w) - s :]])

        lam_x = shift(plan.lam_x)
        lam_x[:n_z] = plan.lam_x[:n_z]  # the multiplier of the fixed initial state
        lam_g = np.concatenate([plan.lam_g[n_z:], plan.lam_g[-n_z:]])
        return WarmStart(shift(plan.x), lam_x, lam_g)

    def _fallback(self, memory: NMPCMemory) -> tuple[Array, NMPCMemory]:
        """The next move of the last successful plan, or ``u_ref`` when none is left."""
        plan = memory.warm_start
        if plan is None or memory.age >= self.horizon:
            return self._u_fallback.copy(), NMPCMemory(memory.step + 1)
        u = self._u_slice(0, plan.x).copy()
        return u, NMPCMemory(memory.step + 1, self._shift(plan), age=memory.age + 1)


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise MPCConfigError(f"{name} must be an integer >= {low}, got {value!r}")


def _check_finite(observation: Array) -> None:
    if not np.all(np.isfinite(observation)):
        bad = np.argwhere(~np.isfinite(observation)).tolist()
        raise ObservationError(
            f"observation holds non-finite values at {bad[:5]}; the NMPC needs a finite "
            "observation (end the episode on divergence instead)"
        )
