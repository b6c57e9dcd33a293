r"""How long a latent MPC step takes: the linear MPC (sparse and condensed QP) and the NMPC.

Run on finished Dyna runs (a minute on one core)::

    python benchmarks/mpc_latency.py

On each run's plant (its deployed latent model, linearised at the point of its
``analysis.json``) and along the episodes of its ``buffer.npz`` (real observations, in
order, each controller carrying its warm start through an episode as in the benchmark):

- ``lmpc``: :class:`symctl.control.LinearMPC`'s ``predict`` (encoding, QP update, OSQP,
  warm start), one observation per call, N = 20;
- ``lmpc solve``: its :meth:`~symctl.control.LinearMPC.solve` from the encoded state;
- ``anchor``: the QP as ``LinearMPC`` built it before it had two forms
  (always condensed: the states eliminated, a dense Hessian over the moves), OSQP with
  the same settings, timed over its update and solve alone (none of ``LinearMPC``'s
  bookkeeping, which flatters it);
- ``nmpc``: :class:`symctl.control.LatentNMPC`'s ``predict``, N = 20.

Prints medians (and 95th percentiles) in milliseconds, measured in one run, the ratio of
the anchor's median to ``lmpc solve``'s, and the largest difference between their first
moves. The controllers in
a run's benchmark act behind its Kalman filter where the run has one; the filter's step is
not timed here.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import osqp
import scipy.sparse as sp

from symctl.control.linear import LinearMPC
from symctl.control.nmpc import LatentNMPC
from symctl.control.plant import linearise
from symctl.pipeline.control import _linearisation_point, _run_plant
from symctl.runs import load_buffer

DEFAULT_RUNS = (
    "runs/leaderboard/burgers-fo-k5-linear-id/seed-0",
    "runs/leaderboard/ns-k5/seed-0",
)
HORIZON = 20


def condensed_qp(mpc: LinearMPC) -> tuple[osqp.OSQP, np.ndarray, np.ndarray, np.ndarray]:
    """OSQP set up on the condensed QP of ``mpc`` (no soft state bounds).

    Returns the solver and the maps of its linear term ``q = F dz_0 + W (S_c - r)``: ``F``,
    ``W`` and ``S_c`` (``r`` the stacked reference deviations).
    """
    lin, n_steps = mpc.linearisation, mpc.horizon
    n, m = lin.B.shape
    powers = [np.eye(n)]
    for _ in range(n_steps):
        powers.append(lin.A @ powers[-1])
    sx = np.vstack(powers[1:])
    su = np.zeros((n_steps * n, n_steps * m))
    for k in range(1, n_steps + 1):
        for j in range(k):
            su[(k - 1) * n : k * n, j * m : (j + 1) * m] = powers[k - 1 - j] @ lin.B
    sc = np.concatenate([np.sum(powers[:k], axis=0) @ lin.c for k in range(1, n_steps + 1)])
    weights = sp.block_diag([lin.Q] * (n_steps - 1) + [mpc.riccati]).toarray()
    weighted = 2.0 * su.T @ weights
    hessian = weighted @ su + 2.0 * np.kron(np.eye(n_steps), lin.R)
    low = np.tile(mpc.plant.action_low - lin.u_eq, n_steps)
    high = np.tile(mpc.plant.action_high - lin.u_eq, n_steps)
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(hessian)),
        weighted @ sc,
        sp.identity(n_steps * m, format="csc"),
        low,
        high,
        verbose=False,
        warm_starting=True,
        polishing=False,
        eps_abs=1e-6,
        eps_rel=1e-6,
        max_iter=4000,
    )
    return solver, weighted @ sx, weighted, sc


def episodes(directory: str) -> list[np.ndarray]:
    """The buffer's observations, one array ``(T + 1, n_obs)`` per episode."""
    buf = load_buffer(directory, verify=False)
    out = []
    for eid in np.unique(buf.episode_ids):
        rows = np.flatnonzero(buf.episode_ids == eid)
        out.append(np.r_[buf.observations[rows], buf.next_observations[rows[-1:]]])
    return out


def _ms(times: list[float]) -> str:
    t = 1e3 * np.asarray(times)
    return f"{np.median(t):.3f} ({np.percentile(t, 95):.3f})"


def measure(directory: str, n_episodes: int) -> dict[str, str]:
    rp = _run_plant(directory, "benchmark")
    point = _linearisation_point(rp)
    lin = linearise(rp.plant, point["z"], point["u"])
    lmpc, solver = LinearMPC(rp.plant, lin, horizon=HORIZON), LinearMPC(rp.plant, lin, HORIZON)
    nmpc = LatentNMPC(rp.plant, horizon=HORIZON)
    dense, f_map, w_map, s_c = condensed_qp(lmpc)
    refs = rp.plant.latent_references() - lin.z_eq
    times: dict[str, list[float]] = {"lmpc": [], "lmpc solve": [], "anchor": [], "nmpc": []}
    difference = 0.0
    for obs in episodes(directory)[:n_episodes]:
        states: dict[str, object] = {"lmpc": None, "nmpc": None}
        previous = None
        for t, y in enumerate(obs):
            for name, controller in (("lmpc", lmpc), ("nmpc", nmpc)):
                tic = time.perf_counter()
                _, states[name] = controller.predict(y, states[name])  # type: ignore[attr-defined]
                times[name].append(time.perf_counter() - tic)
            z = rp.plant.encode(y)
            tic = time.perf_counter()
            previous = solver.solve(z, t, previous)
            times["lmpc solve"].append(time.perf_counter() - tic)
            tic = time.perf_counter()
            r = refs[np.clip(t + np.arange(1, HORIZON + 1), 0, len(refs) - 1)].ravel()
            dense.update(q=f_map @ (z - lin.z_eq) + w_map @ (s_c - r))
            out = dense.solve(raise_error=False)
            first = np.clip(
                lin.u_eq + out.x[: lin.B.shape[1]], rp.plant.action_low, rp.plant.action_high
            )
            times["anchor"].append(time.perf_counter() - tic)
            difference = max(difference, float(np.abs(first - previous.u).max()))
    model = f"{rp.plant.n_state} + {rp.plant.latent.n_control}, {rp.plant.n_actions} actuators"
    row = {"run": directory, "model": model, **{k: _ms(v) for k, v in times.items()}}
    ratio = np.median(times["anchor"]) / np.median(times["lmpc solve"])
    return {
        **row,
        "form": lmpc.form,
        "anchor / solve": f"{ratio:.1f}",
        "first-move difference": f"{difference:.1e}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", default=list(DEFAULT_RUNS))
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    rows = [measure(d, args.episodes) for d in args.runs]
    head = list(rows[0])
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(row[k] for k in head) + " |")
    print("\nmedian (95th percentile) in ms per control step, one observation per call")


if __name__ == "__main__":
    main()
