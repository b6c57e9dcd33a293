r"""Equilibria of the latent map and what linear control theory says about them.

The latent plant on real commands is :math:`z_{k+1} = G(z_k, u_k) = F(z_k, \varphi_u(u_k))`
(:meth:`~symctl.control.LatentPlant.step`). This module

- finds its equilibria :math:`z^* = G(z^*, u^*)` at a fixed command (default ``u_ref``) by
  multistart Newton (``casadi.rootfinder``) on :math:`r(z) = G(z, u^*) - z` from scrambled
  Sobol points in the latent region the data covers (:func:`find_equilibria`);
- analyses one point (:func:`analyse_equilibrium`): the eigenvalues of :math:`A = \partial
  G / \partial z`, controllability and observability ranks, the LQR gain and a discrete
  Lyapunov matrix of the closed loop;
- linearises a closed loop with any policy of the observation, e.g. a PPO agent
  (:func:`closed_loop_jacobian`);
- runs all of it for a run's ``analysis.json`` (:func:`analyse`), linearising at the encoded
  target when no equilibrium is found (docs/design.md).

python-control is imported inside the functions (its import costs about a second).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symctl.control._util import Array, ComplexArray, _eig_list, _eigenvalues, _list, _num, _radius
from symctl.control.equilibria import (
    Equilibrium,
    LatentRegion,
    _search,
    find_equilibria,
    latent_region,
)
from symctl.control.plant import LatentPlant, linearise

logger = logging.getLogger(__name__)

__all__ = [
    "AnalysisResult",
    "ClosedLoopJacobian",
    "Equilibrium",
    "EquilibriumAnalysis",
    "LatentRegion",
    "analyse",
    "analyse_equilibrium",
    "closed_loop_jacobian",
    "find_equilibria",
    "latent_region",
]


@dataclass(frozen=True, eq=False)
class EquilibriumAnalysis:
    r"""Linear analysis of the latent plant at one point (:func:`analyse_equilibrium`).

    Attributes
    ----------
    z : ndarray, shape (n_state,)
    u : ndarray, shape (n_u,)
        The point (real commands).
    residual : float
        :math:`\|G(z, u) - z\|_2`, zero at an equilibrium.
    A, B : ndarray, shapes (n_state, n_state) and (n_state, n_u)
        :math:`\partial G/\partial z` and :math:`\partial G/\partial u` (real actuators).
    C : ndarray, shape (n_y, n_state)
        Output matrix, by default the decoder Jacobian :math:`\partial\psi_x/\partial z`.
    Q, R : ndarray
        The LQR weights of :func:`~symctl.control.linearise` (``Q_z`` and the env's ``R``).
    eigenvalues : ndarray of complex, shape (n_state,)
        Of ``A``, by decreasing modulus.
    spectral_radius : float
    stable : bool
        ``spectral_radius < 1``.
    conserved_states : tuple of int
        The coordinates the latent map conserves
        (:attr:`~symctl.symbolic.latent_model.LatentModel.conserved_states`). Their rows of
        ``A`` are unit rows, so the eigenvalues are theirs (exactly 1) and those of ``A``
        without their rows and columns.
    reduced_spectral_radius : float or None
        The spectral radius of ``A`` without the conserved coordinates (None when there are
        none): below 1, states near the point converge to the family of equilibria along
        the conserved coordinates, which ``stable`` (false at an eigenvalue 1) does not say.
    system : control.StateSpace
        The discrete-time system ``(A, B, C, 0)`` with the given ``dt``.
    ctrb_rank, obsv_rank : int
        Ranks of ``control.ctrb(A, B)`` and ``control.obsv(A, C)``: the number of singular
        values above ``rank_rtol`` times the largest one.
    rank_rtol : float
    lqr_gain : ndarray, shape (n_u, n_state), or None
        ``K`` of ``control.dlqr(A, B, Q, R)`` for :math:`u - u^* = -K (z - z^*)`.
    lqr_failure : str or None
        Why there is no gain (``(A, B)`` not stabilisable, the Riccati solver failed).
    closed_loop_eigenvalues : ndarray of complex, or None
        Of :math:`A - BK`.
    closed_loop_spectral_radius : float or None
    lyapunov : ndarray, shape (n_state, n_state), or None
        ``P`` with :math:`(A-BK)^T P (A-BK) - P = -Q`, i.e. ``control.dlyap((A - B K).T, Q)``
        (``dlyap(A, Q)`` solves :math:`A X A^T - X + Q = 0`).
    lyapunov_residual : float or None
        Frobenius norm of :math:`(A-BK)^T P (A-BK) - P + Q`.
    lyapunov_failure : str or None
        Why there is no ``P`` (no gain, or an unstable closed loop).
    """

    z: Array
    u: Array
    residual: float
    A: Array
    B: Array
    C: Array
    Q: Array
    R: Array
    eigenvalues: ComplexArray
    spectral_radius: float
    stable: bool
    conserved_states: tuple[int, ...]
    reduced_spectral_radius: float | None
    system: Any
    ctrb_rank: int
    obsv_rank: int
    rank_rtol: float
    lqr_gain: Array | None
    lqr_failure: str | None
    closed_loop_eigenvalues: ComplexArray | None
    closed_loop_spectral_radius: float | None
    lyapunov: Array | None
    lyapunov_residual: float | None
    lyapunov_failure: str | None

    @property
    def n_state(self) -> int:
        """Latent state dimension."""
        return len(self.z)

    @property
    def controllable(self) -> bool:
        """Whether ``(A, B)`` has full controllability rank."""
        return self.ctrb_rank == self.n_state

    @property
    def observable(self) -> bool:
        """Whether ``(A, C)`` has full observability rank."""
        return self.obsv_rank == self.n_state

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (eigenvalues as ``[[re, im], ...]``; no NaN or infinity)."""
        return {
            "z": _list(self.z),
            "u": _list(self.u),
            "residual": _num(self.residual),
            "eigenvalues": _eig_list(self.eigenvalues),
            "spectral_radius": _num(self.spectral_radius),
            "stable": self.stable,
            "conserved_states": list(self.conserved_states),
            "reduced_spectral_radius": _num(self.reduced_spectral_radius),
            "ctrb_rank": self.ctrb_rank,
            "obsv_rank": self.obsv_rank,
            "n_state": self.n_state,
            "rank_rtol": self.rank_rtol,
            "A": _list(self.A),
            "B": _list(self.B),
            "lqr_gain": _list(self.lqr_gain),
            "lqr_failure": self.lqr_failure,
            "closed_loop_eigenvalues": _eig_list(self.closed_loop_eigenvalues),
            "closed_loop_spectral_radius": _num(self.closed_loop_spectral_radius),
            "lyapunov_residual": _num(self.lyapunov_residual),
            "lyapunov_failure": self.lyapunov_failure,
        }


def _rank(m: Array, rtol: float) -> int:
    s = np.linalg.svd(m, compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


def _unreachable_modes(a: Array, b: Array, rtol: float) -> list[complex]:
    """Eigenvalues with modulus >= 1 that fail the PBH test ``rank [A - lambda I, B] = n``."""
    n = len(a)
    return [
        complex(lam)
        for lam in _eigenvalues(a)
        if abs(lam) >= 1 and _rank(np.hstack([a - lam * np.eye(n), b]), rtol) < n
    ]


def _lqr(a: Array, b: Array, q: Array, r: Array, rtol: float) -> tuple[Array | None, str | None]:
    import control

    unreachable = _unreachable_modes(a, b, rtol)
    if unreachable:
        modes = ", ".join(
            f"{lam.real:.6g}" if lam.imag == 0 else f"{lam:.6g}" for lam in unreachable
        )
        return None, f"(A, B) is not stabilisable: unstable modes {modes} are not reachable"
    try:
        k, _, _ = control.dlqr(a, b, q, r)
    except (ValueError, ArithmeticError) as err:  # LinAlgError is a ValueError
        return None, f"control.dlqr failed: {err}"
    return np.asarray(k, np.float64), None


def analyse_equilibrium(
    plant: LatentPlant,
    z_eq: ArrayLike,
    u_eq: ArrayLike | None = None,
    observation: ArrayLike | None = None,
    dt: float | bool = True,
    rank_rtol: float = 1e-10,
) -> EquilibriumAnalysis:
    r"""Eigenvalues, ranks, LQR gain and closed-loop Lyapunov matrix at one point.

    The linearisation :math:`\delta z_{k+1} = A\,\delta z_k + B\,\delta u_k`,
    :math:`\delta y_k = C\,\delta z_k` comes from :func:`~symctl.control.linearise` (the
    inputs are the real actuators). Failures of LQR (``(A, B)`` not stabilisable) and an
    unstable closed loop are recorded as ``None`` with a reason, never raised.

    Parameters
    ----------
    plant : LatentPlant
    z_eq : array_like, shape (n_state,)
        The point, usually an equilibrium from :func:`find_equilibria`.
    u_eq : array_like, shape (n_u,), optional
        Its command (default ``plant.u_ref``).
    observation : array_like, shape (n_y, n_state), optional
        Output matrix ``C`` (default: the decoder Jacobian at ``z_eq``, the observation).
    dt : float or True
        Sampling time of the :class:`control.StateSpace` (``True``: discrete, unspecified).
    rank_rtol : float
        Singular values up to ``rank_rtol`` times the largest count as zero in the
        controllability, observability and stabilisability ranks.

    Returns
    -------
    EquilibriumAnalysis
    """
    import control

    lin = linearise(plant, z_eq, u_eq)
    a, b = np.asarray(lin.A, np.float64), np.asarray(lin.B, np.float64)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"the Jacobians of the latent map are not finite at z = {lin.z_eq}")
    c = (
        plant.decoder_jacobian(lin.z_eq)
        if observation is None
        else np.atleast_2d(np.asarray(observation, np.float64))
    )
    if c.shape[1] != plant.n_state:
        raise ValueError(f"observation must have {plant.n_state} columns, got shape {c.shape}")
    eig = _eigenvalues(a)
    radius = _radius(eig)
    held = plant.latent.conserved_states
    rest = [j for j in range(len(a)) if j not in held]
    reduced = (_radius(_eigenvalues(a[np.ix_(rest, rest)])) if rest else 0.0) if held else None
    k, lqr_failure = _lqr(a, b, lin.Q, lin.R, rank_rtol)
    cl_eig = cl_radius = p = p_residual = None
    if k is None:
        lyapunov_failure: str | None = "no LQR gain"
    else:
        a_cl = a - b @ k
        cl_eig = _eigenvalues(a_cl)
        cl_radius = _radius(cl_eig)
        if cl_radius < 1:
            p = np.asarray(control.dlyap(a_cl.T, lin.Q), np.float64)
            p_residual = float(np.linalg.norm(a_cl.T @ p @ a_cl - p + lin.Q))
            lyapunov_failure = None
        else:
            lyapunov_failure = f"closed loop unstable: spectral radius {cl_radius:.6g} >= 1"
    return EquilibriumAnalysis(
        z=lin.z_eq,
        u=lin.u_eq,
        residual=lin.residual,
        A=a,
        B=b,
        C=c,
        Q=lin.Q,
        R=lin.R,
        eigenvalues=eig,
        spectral_radius=radius,
        stable=radius < 1,
        conserved_states=held,
        reduced_spectral_radius=reduced,
        system=control.ss(a, b, c, np.zeros((len(c), plant.n_actions)), dt),
        ctrb_rank=_rank(control.ctrb(a, b), rank_rtol),
        obsv_rank=_rank(control.obsv(a, c), rank_rtol),
        rank_rtol=rank_rtol,
        lqr_gain=k,
        lqr_failure=lqr_failure,
        closed_loop_eigenvalues=cl_eig,
        closed_loop_spectral_radius=cl_radius,
        lyapunov=p,
        lyapunov_residual=p_residual,
        lyapunov_failure=lyapunov_failure,
    )


# -- a closed loop with any policy -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ClosedLoopJacobian:
    r"""The latent closed loop :math:`z \mapsto G(z, \pi(\psi_x(z)))` linearised at a point.

    With a filter between the plant and the policy (:func:`closed_loop_jacobian`'s
    ``observer``) the closed loop's state is the latent state and the filter's estimate
    together, ``n_state = n_latent + k``, and ``z`` and ``residual`` are of that state (the
    estimate at the noise-free measurement of the latent point, which is in general not
    the filter's own fixed point).

    Attributes
    ----------
    z : ndarray, shape (n_state,)
    u : ndarray, shape (n_u,)
        The policy's command at ``z``.
    residual : float
        :math:`\|G(z, \pi(\psi_x(z))) - z\|_2` (zero at a closed-loop equilibrium).
    jacobian : ndarray, shape (n_state, n_state)
    eigenvalues : ndarray of complex, shape (n_state,)
        By decreasing modulus.
    spectral_radius : float
    stable : bool
        ``spectral_radius < 1``.
    step : float
        Relative finite-difference step.
    """

    z: Array
    u: Array
    residual: float
    jacobian: Array
    eigenvalues: ComplexArray
    spectral_radius: float
    stable: bool
    step: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (eigenvalues as ``[[re, im], ...]``)."""
        return {
            "z": _list(self.z),
            "u": _list(self.u),
            "residual": _num(self.residual),
            "jacobian": _list(self.jacobian),
            "eigenvalues": _eig_list(self.eigenvalues),
            "spectral_radius": _num(self.spectral_radius),
            "stable": self.stable,
            "step": self.step,
        }


def closed_loop_jacobian(
    plant: LatentPlant,
    policy_fn: Callable[[Array], ArrayLike],
    z_eq: ArrayLike,
    step: float | None = None,
    observer: Any = None,
    feedback: Callable[[Array, Array], ArrayLike] | None = None,
) -> ClosedLoopJacobian:
    r"""Jacobian of the latent closed loop with a policy of the observation.

    Central differences of :math:`z \mapsto G(z, \pi(\psi_x(z)))`: column ``i`` is
    :math:`(g(z + h_i e_i) - g(z - h_i e_i)) / (2 h_i)` with
    :math:`h_i = \text{step} \cdot \max(1, |z_i|)`. The command is used as the policy returns
    it (wrap a policy in ``np.clip`` to model the env's clipping; at an active bound the
    derivative is one-sided).

    Parameters
    ----------
    plant : LatentPlant
    policy_fn : callable
        ``policy_fn(observation (n_obs,)) -> command (n_u,)`` in physical units, e.g. a PPO
        policy's deterministic action.
    z_eq : array_like, shape (n_state,)
    step : float, optional
        Relative step (default: the cube root of the machine epsilon of the policy's output,
        about 6e-6 for float64 and 5e-3 for a float32 network, which balances truncation
        and rounding errors).
    observer : Filter, optional
        A filter the policy acts through (:mod:`symctl.rl.observer`): ``policy_fn`` then maps
        the filter's estimate ``y_hat`` to the command, and the closed loop is
        :math:`(z, \hat y) \mapsto (G(z, u), \hat y^- + K (y(G(z, u)) - \hat y^-))` with
        :math:`u = \pi(\hat y)`, the prior :math:`\hat y^-` of the filter's model
        (``A \hat y + B u + c`` for a linear one), the
        noise-free measurement ``y`` of the decoded state and the filter's steady-state
        gain ``K``, linearised at ``z_eq`` and the measurement of ``z_eq``.
    feedback : callable, optional
        For a residual policy (:class:`~symctl.rl.wrappers.Residual`): ``feedback(y (1,
        n_obs), r (1, n_u)) -> u (1, n_u)``, the applied command for the policy's residual
        ``r`` and the noise-free observation ``y`` of the decoded state.
    """
    g = plant.step()
    z0 = np.asarray(z_eq, np.float64).ravel()
    n = len(z0)
    if observer is not None:
        gain = observer.steady_gain()
        z0 = np.r_[z0, observer.measure(plant.decode(z0)[None])[0]]

    def closed(x: Array) -> tuple[Array, NDArray[Any]]:
        z = x[:n]
        y = plant.decode(z)
        u = np.asarray(policy_fn(y if observer is None else x[n:])).ravel()
        if u.shape != (plant.n_actions,):
            raise ValueError(f"policy_fn must return {plant.n_actions} commands, got {u.shape}")
        if feedback is not None:
            u = np.asarray(feedback(y[None], u[None]), np.float64).ravel()
        nxt = np.asarray(g(z, u.astype(np.float64)), np.float64).ravel()
        if observer is None:
            return nxt, u
        prior = observer.prior(x[n:][None], u[None])[0]
        seen = observer.measure(plant.decode(nxt)[None])[0]
        return np.r_[nxt, prior + gain @ (seen - prior)], u

    nxt, u0 = closed(z0)
    if step is None:
        dtype = u0.dtype if np.issubdtype(u0.dtype, np.floating) else np.float64
        step = float(np.finfo(dtype).eps) ** (1 / 3)
    columns = []
    for i, h in enumerate(step * np.maximum(1.0, np.abs(z0))):
        e = np.zeros_like(z0)
        e[i] = h
        columns.append((closed(z0 + e)[0] - closed(z0 - e)[0]) / (2 * h))
    jac = np.stack(columns, axis=1)
    eig = _eigenvalues(jac)
    radius = _radius(eig)
    return ClosedLoopJacobian(
        z=z0,
        u=u0.astype(np.float64),
        residual=float(np.linalg.norm(nxt - z0)),
        jacobian=jac,
        eigenvalues=eig,
        spectral_radius=radius,
        stable=radius < 1,
        step=float(step),
    )


# -- everything, for analysis.json -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AnalysisResult:
    """What :func:`analyse` found.

    Attributes
    ----------
    equilibria : tuple of EquilibriumAnalysis
        Nearest the target first; empty when none was found.
    fallback : EquilibriumAnalysis or None
        Without equilibria: the analysis at the encoded target, whose ``residual`` says how
        far it is from an equilibrium.
    fallback_reason : str or None
    reference_control : ndarray, shape (n_u,)
        The command :math:`u^*` of the equilibria.
    target : ndarray, shape (n_state,)
    region : LatentRegion
    n_starts, seed : int
        Sobol starts (the target is tried as well) and their seed.
    rootfinder_failures : int
        Starts that did not converge (the rootfinder raised, or returned a non-finite point
        or a residual above the tolerance).
    outside_region : int
        Converged starts whose root lies outside the region.
    conserved_states : tuple of int
        Latent coordinates the map conserves at :math:`u^*`
        (:attr:`~symctl.symbolic.latent_model.LatentModel.conserved_states`, control terms
        exactly zero there): the equilibria form a family along them, each with an
        eigenvalue exactly 1, and the search held them at the target's values.
    """

    equilibria: tuple[EquilibriumAnalysis, ...]
    fallback: EquilibriumAnalysis | None
    fallback_reason: str | None
    reference_control: Array
    target: Array
    region: LatentRegion
    n_starts: int
    seed: int
    rootfinder_failures: int
    outside_region: int
    conserved_states: tuple[int, ...] = ()

    @property
    def linearisation(self) -> EquilibriumAnalysis:
        """The point for LQR and the linear MPC: the nearest equilibrium, else the fallback."""
        if self.equilibria:
            return self.equilibria[0]
        if self.fallback is None:
            raise ValueError("this result has neither equilibria nor a fallback point")
        return self.fallback

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form for ``analysis.json`` (``json.dumps(allow_nan=False)`` works)."""
        fallback = None
        if self.fallback is not None:
            fallback = {"reason": self.fallback_reason, **self.fallback.to_dict()}
        return {
            "equilibria": [e.to_dict() for e in self.equilibria],
            "fallback": fallback,
            "reference_control": _list(self.reference_control),
            "target": _list(self.target),
            "region": self.region.to_dict(),
            "n_starts": self.n_starts,
            "seed": self.seed,
            "rootfinder_failures": self.rootfinder_failures,
            "outside_region": self.outside_region,
            "conserved_states": list(self.conserved_states),
        }


def analyse(
    plant: LatentPlant,
    region: LatentRegion | tuple[ArrayLike, ArrayLike] | None = None,
    target: ArrayLike | None = None,
    u: ArrayLike | None = None,
    n_starts: int = 64,
    seed: int = 0,
    tol: float = 1e-10,
    observation: ArrayLike | None = None,
    dt: float | bool = True,
    rank_rtol: float = 1e-10,
    merge_tol: float = 1e-6,
    max_iter: int = 100,
) -> AnalysisResult:
    """Find the equilibria in a region and analyse each; fall back to the encoded target.

    Parameters are those of :func:`find_equilibria` and :func:`analyse_equilibrium`;
    ``target`` defaults to the encoded reference ``plant.latent_reference(0)``. When no
    equilibrium is found, the result's ``fallback`` is the analysis at the target and
    ``fallback_reason`` says why (docs/design.md: linearise at the encoded target and report the
    residual).
    """
    search = _search(plant, u, region, target, n_starts, seed, tol, merge_tol, max_iter)
    u_star = plant.u_ref if u is None else np.asarray(u, np.float64).ravel()
    options: dict[str, Any] = {"observation": observation, "dt": dt, "rank_rtol": rank_rtol}
    found = tuple(analyse_equilibrium(plant, e.z, e.u, **options) for e in search.equilibria)
    fallback = reason = None
    if not found:
        reason = (
            f"no equilibrium of G(z, u*) = z in the region: {search.failures} of "
            f"{n_starts + 1} starts ({n_starts} Sobol points and the target) did not "
            f"converge, {search.outside} converged outside the region; linearised at the "
            "target"
        )
        logger.warning("%s", reason)
        fallback = analyse_equilibrium(plant, search.target, u_star, **options)
    return AnalysisResult(
        equilibria=found,
        fallback=fallback,
        fallback_reason=reason,
        reference_control=u_star,
        target=search.target,
        region=search.region,
        n_starts=n_starts,
        seed=seed,
        rootfinder_failures=search.failures,
        outside_region=search.outside,
        conserved_states=search.conserved,
    )
