"""The NLP of :class:`~symctl.control.nmpc.LatentNMPC`: variables, stage costs, solver options.

Kept apart from the controller so that its step logic reads on its own; see the controller's
module docstring for why the variables are scaled and the solver is set up as it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from symctl.control.plant import LatentPlant
from symctl.controllers.base import Array

_MAX_ITER_EIG = 1000  # sweeps of CasADi's eigen-decomposition for eigen-clip (default 50)


def _stage_parameters(plant: LatentPlant, cost: str) -> Array:
    """The NLP parameters of every reference row, shape ``(T, n_p)``.

    ``latent``: ``(z_ref, vec Q_z)`` per row; ``exact``: the observation reference itself.
    """
    if cost == "exact":
        return plant.obs_ref.copy()
    z_refs = plant.latent_references()
    weights = plant.state_weight(z_refs)
    return np.concatenate([z_refs, weights.reshape(len(z_refs), -1)], axis=1)


def _variable_scale(n_z: int, n_u: int, horizon: int) -> Array:
    """Scale ``d`` of the decision variables, ``w = d * w_solver``, shape ``(N (n_z+n_u)+n_z,)``.

    Spread over ``[1, 2]`` within each latent state and each command. A latent cost
    ``q I`` plus small dynamics curvature (near the target, or an identity decoder) gives
    Hessian blocks with clustered eigenvalues, on which CasADi's eigen-decomposition for
    eigen-clip does not converge (casadi/casadi#2973: the QR sweeps ignore splits inside a
    block); in the scaled variables the same block is ``q D^2 + ...``, well separated.
    """
    stage = np.concatenate([np.linspace(1.0, 2.0, n_z), np.linspace(1.0, 2.0, n_u)])
    return np.concatenate([np.tile(stage, horizon), stage[:n_z]])


def _nlp(plant: LatentPlant, horizon: int, cost: str, n_p: int, scale: Array) -> dict[str, Any]:
    """The multiple-shooting NLP ``{x, p, f, g}``, decision variables stage by stage.

    The solver sees ``w / scale`` (:func:`_variable_scale`). The latent cost is one SX graph
    (the fastest to evaluate for small latent models). The exact cost is an MX graph calling
    the SX functions of the stage cost and the map once per stage: inlining a decoder with
    hundreds of outputs twenty times, and its Hessian, takes tens of seconds to build on SX.
    """
    import casadi

    n_z, n_u = plant.n_state, plant.n_actions
    kind: Any = casadi.SX if cost == "latent" else casadi.MX
    w_solver = kind.sym("w", horizon * (n_z + n_u) + n_z)
    w = w_solver * casadi.DM(scale)
    s = n_z + n_u
    z = [w[k * s : k * s + n_z] for k in range(horizon + 1)]
    u = [w[k * s + n_z : (k + 1) * s] for k in range(horizon)]
    p = [kind.sym("z_init", n_z)] + [kind.sym(f"p_{k + 1}", n_p) for k in range(horizon)]
    stage = _stage_cost(plant, cost)
    step = plant.step()
    # Zero at every feasible point (z_0 is fixed to z_init by its bounds), but it gives the
    # z_0 block of the Hessian curvature: a block of small dynamics curvature alone, with
    # its eigenvalues clustered at zero, is where CasADi's eigen-clip fails to converge.
    f = 0.5 * casadi.sumsqr(z[0] - p[0])
    f += sum(stage(z[k + 1], u[k], p[k + 1]) for k in range(horizon))
    g = [z[k + 1] - step(z[k], u[k]) for k in range(horizon)]
    return {"x": w_solver, "p": casadi.vertcat(*p), "f": f, "g": casadi.vertcat(*g)}


def _stage_cost(plant: LatentPlant, cost: str) -> Any:
    """``casadi.Function`` ``l(z, u, p)`` of one stage; ``p`` as in :func:`_stage_parameters`."""
    import casadi

    n_z = plant.n_state
    z, u = casadi.SX.sym("z", n_z), casadi.SX.sym("u", plant.n_actions)
    if cost == "latent":
        p = casadi.SX.sym("p", n_z + n_z * n_z)
        dz = z - p[:n_z]
        state = casadi.bilin(casadi.reshape(p[n_z:], n_z, n_z), dz, dz)
    else:
        p = casadi.SX.sym("p", plant.n_obs)
        state = plant.q_weight * casadi.sumsqr(plant.decode_state(z) - p)
    control = plant.r_weight * casadi.sumsqr(u - casadi.DM(plant.u_ref))
    return casadi.Function("stage_cost", [z, u, p], [state + control], ["z", "u", "p"], ["l"])


def _options(
    solver: str, max_iter: int, tol: float, warm: bool, extra: Mapping[str, Any]
) -> dict[str, Any]:
    """Silent ``nlpsol`` options of a solver, with ``extra`` merged over them."""
    opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    opts["show_eval_warnings"] = False  # NaN in a prediction is a reported failure
    if solver == "sqpmethod":
        opts |= {
            "qpsol": "qrqp",
            "hessian_approximation": "exact",
            "convexify_strategy": "eigen-clip",
            # CasADi's eigen-decomposition can need many sweeps (casadi/casadi#2973, #3177);
            # its work vector grows with this limit (about 4 us per call and 1000 sweeps)
            "max_iter_eig": _MAX_ITER_EIG,
            "max_iter": max_iter,
            "tol_pr": tol,
            "tol_du": tol,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "qpsol_options": {
                "print_iter": False,
                "print_header": False,
                "print_info": False,
                "error_on_fail": False,
            },
        }
    else:
        ipopt: dict[str, Any] = {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol}
        if warm:
            ipopt |= {
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9,
                "warm_start_mult_bound_push": 1e-9,
            }
        opts["ipopt"] = ipopt
    for key, value in extra.items():
        nested = key in ("qpsol_options", "ipopt") and isinstance(value, Mapping)
        opts[key] = {**opts.get(key, {}), **value} if nested else value
    return opts
