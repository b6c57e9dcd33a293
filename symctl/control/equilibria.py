r"""Equilibria of the latent map: multistart Newton in the latent region the data covers.

The latent plant on real commands is :math:`z_{k+1} = G(z_k, u_k) = F(z_k, \varphi_u(u_k))`
(:meth:`~symctl.control.LatentPlant.step`). :func:`find_equilibria` finds its equilibria
:math:`z^* = G(z^*, u^*)` at a fixed command (default ``u_ref``) by Newton's method
(``casadi.rootfinder``) on :math:`r(z) = G(z, u^*) - z` from scrambled Sobol points in a
:class:`LatentRegion`, de-duplicated and sorted by distance to a target.

A coordinate that the latent map conserves (:attr:`LatentModel.conserved_states
<symctl.symbolic.latent_model.LatentModel.conserved_states>`) at a command whose control
terms vanish exactly makes every value of it an equilibrium coordinate: the equilibria form
a family along it and Newton's Jacobian is singular there. The search then holds such
coordinates at the target's values and solves for the others.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from symctl.control._util import Array
from symctl.control.plant import LatentPlant

__all__ = ["DEFAULT_HALF_WIDTH", "Equilibrium", "LatentRegion", "find_equilibria", "latent_region"]

logger = logging.getLogger(__name__)

#: Half-width of the box around the target searched when no region is given.
DEFAULT_HALF_WIDTH = 2.0


@dataclass(frozen=True, eq=False)
class LatentRegion:
    """A box ``lower <= z <= upper`` in latent space.

    Attributes
    ----------
    lower, upper : ndarray, shape (n_state,)
    """

    lower: Array
    upper: Array

    def __post_init__(self) -> None:
        lower = np.asarray(self.lower, np.float64).ravel()
        upper = np.asarray(self.upper, np.float64).ravel()
        if lower.shape != upper.shape or not np.all(np.isfinite(lower) & np.isfinite(upper)):
            raise ValueError(f"region bounds must be finite of one shape: {lower}, {upper}")
        if np.any(lower > upper):
            raise ValueError(f"region bounds must be ordered, lower <= upper: {lower}, {upper}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def contains(self, z: ArrayLike) -> bool:
        """Whether ``z`` lies in the box (bounds included)."""
        z = np.asarray(z, np.float64)
        return bool(np.all((z >= self.lower) & (z <= self.upper)))

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready ``{"lower": [...], "upper": [...]}``."""
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist()}


def latent_region(latent_states: ArrayLike, margin: float = 0.1) -> LatentRegion:
    """The bounding box of encoded states, widened by ``margin`` times its width per side.

    Parameters
    ----------
    latent_states : array_like, shape (n_samples, n_state)
        Encoded states, e.g. the encoded observations of the transition buffer.
    margin : float
        Relative widening; a coordinate of zero width is widened by ``margin`` itself.
    """
    z = np.asarray(latent_states, np.float64)
    if z.ndim != 2 or len(z) == 0 or not np.all(np.isfinite(z)):
        raise ValueError(f"expected finite latent states of shape (n, n_state), got {z.shape}")
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    lower, upper = z.min(axis=0), z.max(axis=0)
    width = upper - lower
    pad = margin * np.where(width > 0, width, 1.0)
    return LatentRegion(lower - pad, upper + pad)


def _as_region(region: Any, target: Array) -> LatentRegion:
    if region is None:
        return LatentRegion(target - DEFAULT_HALF_WIDTH, target + DEFAULT_HALF_WIDTH)
    if isinstance(region, LatentRegion):
        return region
    lower, upper = region
    return LatentRegion(lower, upper)


# -- equilibria ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Equilibrium:
    r"""One equilibrium ``z = G(z, u)`` found by :func:`find_equilibria`.

    Attributes
    ----------
    z : ndarray, shape (n_state,)
    u : ndarray, shape (n_u,)
        The (real) command it is an equilibrium for.
    residual : float
        :math:`\|G(z, u) - z\|_2`.
    distance : float
        Euclidean distance to the target the list is sorted by.
    hits : int
        Number of starts whose Newton iteration converged to it.
    """

    z: Array
    u: Array
    residual: float
    distance: float
    hits: int


@dataclass(frozen=True)
class _Search:
    equilibria: list[Equilibrium]
    region: LatentRegion
    target: Array
    failures: int
    outside: int
    conserved: tuple[int, ...]


def _residual_function(plant: LatentPlant) -> Any:
    import casadi

    z = casadi.SX.sym("z", plant.n_state)
    u = casadi.SX.sym("u", plant.n_actions)
    return casadi.Function("r", [z, u], [plant.step()(z, u) - z], ["z", "u"], ["r"])


def _held_coordinates(plant: LatentPlant, r: Any, goal: Array, u_star: Array) -> tuple[int, ...]:
    """The conserved coordinates whose residual is exactly zero at ``u_star``."""
    residual = np.asarray(r(goal, u_star), np.float64).ravel()
    return tuple(j for j in plant.latent.conserved_states if residual[j] == 0.0)


def _reduced_residual(plant: LatentPlant, held: tuple[int, ...]) -> Any:
    """``r`` of the coordinates not held, as a function of them, the held ones and ``u``."""
    import casadi

    rest = [j for j in range(plant.n_state) if j not in held]
    w = casadi.SX.sym("w", len(rest))
    p = casadi.SX.sym("p", len(held))
    u = casadi.SX.sym("u", plant.n_actions)
    parts = {j: w[i] for i, j in enumerate(rest)} | {j: p[i] for i, j in enumerate(held)}
    z = casadi.vertcat(*(parts[j] for j in range(plant.n_state)))
    r = plant.step()(z, u) - z
    return casadi.Function("r_rest", [w, p, u], [r[rest]], ["w", "p", "u"], ["r"])


def _rootfinder(residual: Any, tol: float, max_iter: int) -> Any:
    """CasADi's Newton rootfinder on ``residual``'s first input, or None.

    None when the Jacobian is structurally singular: no isolated root exists.
    """
    import casadi

    options = {
        "abstol": 0.1 * tol,
        "max_iter": max_iter,
        "error_on_fail": False,
        "show_eval_warnings": False,
        "print_iteration": False,
    }
    try:
        return casadi.rootfinder("equilibrium", "newton", residual, options)
    except RuntimeError as err:
        logger.debug("no rootfinder for this map: %s", err)
        return None


def _search(
    plant: LatentPlant,
    u: ArrayLike | None,
    region: Any,
    target: ArrayLike | None,
    n_starts: int,
    seed: int,
    tol: float,
    merge_tol: float,
    max_iter: int,
) -> _Search:
    from scipy.stats import qmc

    if n_starts < 1:
        raise ValueError(f"n_starts must be >= 1, got {n_starts}")
    u_star = plant.u_ref if u is None else np.asarray(u, np.float64).ravel()
    goal = plant.latent_reference(0) if target is None else np.asarray(target, np.float64)
    if goal.shape != (plant.n_state,):
        raise ValueError(f"target must have shape ({plant.n_state},), got {goal.shape}")
    box = _as_region(region, goal)
    if box.lower.shape != (plant.n_state,):
        raise ValueError(f"region has {len(box.lower)} coordinates; the plant {plant.n_state}")
    r = _residual_function(plant)
    held = _held_coordinates(plant, r, goal, u_star)
    rest = np.array([j for j in range(plant.n_state) if j not in held], dtype=np.int64)
    roots: list[tuple[float, Array]] = []
    failures = outside = 0
    if len(rest) == 0:  # every coordinate conserved: every point is an equilibrium
        roots.append((float(np.linalg.norm(np.asarray(r(goal, u_star)))), goal.copy()))
        starts = goal[None]
    else:
        unit = qmc.Sobol(len(rest), scramble=True, rng=seed).random_base2(
            int(np.ceil(np.log2(n_starts)))
        )[:n_starts]
        starts = np.repeat(goal[None], n_starts, axis=0)
        starts[:, rest] = box.lower[rest] + unit * (box.upper[rest] - box.lower[rest])
        if box.contains(goal):
            starts = np.vstack([goal, starts])
        solver = _rootfinder(_reduced_residual(plant, held) if held else r, tol, max_iter)
        if solver is None:  # a structurally singular Jacobian: no isolated root anywhere
            failures = len(starts)
        for z0 in starts if solver is not None else []:
            try:
                if held:
                    z = goal.copy()
                    z[rest] = np.asarray(solver(z0[rest], goal[list(held)], u_star)).ravel()
                else:
                    z = np.asarray(solver(z0, u_star), np.float64).ravel()
            except RuntimeError as err:  # e.g. a singular Jacobian, an infinite step
                logger.debug("rootfinder failed from %s: %s", z0, err)
                failures += 1
                continue
            finite = np.all(np.isfinite(z))
            residual = float(np.linalg.norm(np.asarray(r(z, u_star)))) if finite else np.inf
            if not residual < tol:  # Newton may report success on NaN or stop early
                failures += 1
            elif not box.contains(z):
                outside += 1
            else:
                roots.append((residual, z))
    kept: list[list[Any]] = []  # [residual, z, hits], best residual first
    for residual, z in sorted(roots, key=lambda item: item[0]):
        near = [k for k in kept if np.linalg.norm(k[1] - z) <= merge_tol]
        if near:
            near[0][2] += 1
        else:
            kept.append([residual, z, 1])
    found = [
        Equilibrium(z, u_star.copy(), res, float(np.linalg.norm(z - goal)), hits)
        for res, z, hits in kept
    ]
    found.sort(key=lambda e: (e.distance, *e.z))  # ties in a fixed order
    logger.debug(
        "%d equilibria from %d starts (%d failures, %d outside the region)",
        len(found),
        len(starts),
        failures,
        outside,
    )
    return _Search(found, box, goal, failures, outside, held)


def find_equilibria(
    plant: LatentPlant,
    u: ArrayLike | None = None,
    region: LatentRegion | tuple[ArrayLike, ArrayLike] | None = None,
    n_starts: int = 64,
    seed: int = 0,
    tol: float = 1e-10,
    target: ArrayLike | None = None,
    merge_tol: float = 1e-6,
    max_iter: int = 100,
) -> list[Equilibrium]:
    r"""Equilibria of the latent map on real commands, nearest the target first.

    Solves :math:`r(z) = G(z, u^*) - z = 0` with CasADi's ``newton`` rootfinder (with line
    search) from the target and ``n_starts`` scrambled Sobol points in ``region``. A start
    counts as converged when the iterate is finite and :math:`\|r(z)\|_2 <` ``tol`` (the
    rootfinder's own status is not trusted: it can report success on NaN). Converged roots
    closer than ``merge_tol`` are merged, and roots outside the region are dropped.

    Parameters
    ----------
    plant : LatentPlant
    u : array_like, shape (n_u,), optional
        The real command :math:`u^*` (default ``plant.u_ref``).
    region : LatentRegion or (lower, upper), optional
        The latent box the data covers, e.g. :func:`latent_region` of the encoded buffer
        (default: the box of half-width :data:`DEFAULT_HALF_WIDTH` around the target).
    n_starts : int
        Number of Sobol starts (drawn as the first ``n_starts`` of ``2^m`` points).
    seed : int
        Seed of the Sobol scrambling; one seed gives the same equilibria.
    tol : float
        Residual norm below which a root is accepted.
    target : array_like, shape (n_state,), optional
        Sort key (default: the encoded reference, ``plant.latent_reference(0)``).
    merge_tol : float
        Distance in latent units below which two roots are the same equilibrium.
    max_iter : int
        Newton iterations per start.

    Returns
    -------
    list of Equilibrium
        Possibly empty. Failed starts are counted, never raised (see :func:`analyse`).
    """
    return _search(plant, u, region, target, n_starts, seed, tol, merge_tol, max_iter).equilibria


# -- one point -------------------------------------------------------------------------------
