r"""How much of the LQR's control a latent model of a given size could express (privileged).

Run on demand (a minute on one core)::

    python benchmarks/latent_control_cap.py burgers-fo-nu001 burgers-fo-bell

For each case, on the five ``dev`` initial conditions with the true noise-free state (the
leaderboard's ``lqr-privileged`` setting), the control law :math:`u = -W K_r V_r^\top x`:
:math:`K_r` the LQR gain of the exact zero-state linearisation projected on the first
``r`` Fourier modes :math:`V_r` (:func:`quadratic_capacity.fourier_basis`), the state cost
of the other modes charged to the action as :func:`~symctl.controllers.physics.lqr_gain`
charges the dead modes', and the actions restricted to the ``m`` right-singular directions
``W`` of :math:`V_r^\top B` that move those modes most (what ``m`` latent controls could
command). ``m = 8`` is no restriction. Printed: the per-step reward of each window.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import quadratic_capacity as qc
import scipy.linalg

from symctl.controllers.physics import burgers_linearisation, lqr_gain
from symctl.evaluation import evaluate, evaluation_task
from symctl.evaluation.protocol import CASES

SIZES = ((2, 8), (4, 8), (4, 4), (4, 2), (8, 8), (8, 4), (16, 8), (16, 4))  # (r, m)


class LinearLaw:
    """``u = clip(-G x)`` on the full state (SB3's ``predict``)."""

    def __init__(self, gain: np.ndarray, low: np.ndarray, high: np.ndarray) -> None:
        self.gain, self.low, self.high = gain, low, high

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """The clipped action of every row of ``obs``; no state."""
        return np.clip(-np.atleast_2d(obs) @ self.gain.T, self.low, self.high), None


def reduced_gain(lin: Any, r: int, m: int) -> np.ndarray:
    """The gain ``W K_r V_r'`` (module docstring), shape (n_actuators, n_grid)."""
    q, b = lin.q_weight, lin.B
    v = qc.fourier_basis(len(lin.A), r).T
    a_r, b_r = v.T @ lin.A @ v, v.T @ b
    w = np.linalg.svd(b_r)[2][:m].T
    b_w = b_r @ w
    r_eff = lin.r_weight * np.eye(m) + q * (w.T @ b.T @ b @ w - b_w.T @ b_w)
    r_eff = (r_eff + r_eff.T) / 2
    p = scipy.linalg.solve_discrete_are(a_r, b_w, q * np.eye(r), r_eff)
    k = np.linalg.solve(r_eff + b_w.T @ p @ b_w, b_w.T @ p @ a_r)
    return np.asarray(w @ k @ v.T)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="+", choices=[c for c in CASES if c != "ns"])
    args = parser.parse_args(argv)
    for case in args.cases:
        task = evaluation_task(case, n_sensors=256, sensor_noise_std=0.0)
        lin = burgers_linearisation(task)
        laws = {"full LQR": lqr_gain(lin)}
        laws.update({f"r = {r}, m = {m}": reduced_gain(lin, r, m) for r, m in SIZES})
        for name, gain in laws.items():
            law = LinearLaw(gain, task.action_low, task.action_high)
            rewards = evaluate(law, case, seeds="dev", task=task).rewards
            windows = CASES[case].windows.items()
            cells = ", ".join(f"{w} {rewards[:, a:b].mean():.2f}" for w, (a, b) in windows)
            print(f"{case}  {name:14s}  {cells}", flush=True)


if __name__ == "__main__":
    main()
