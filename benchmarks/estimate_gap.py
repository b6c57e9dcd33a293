r"""Where the learned latent controllers lose to the LQG: latent size, control law or estimate.

Run on demand after the leaderboard's sweep and the 8-state ablation's (below; about six
minutes on two cores)::

    python benchmarks/estimate_gap.py \
        --json results/estimate-gap.json --markdown reports/estimate-gap.md

and re-render the Markdown from the JSON alone with ``--from results/estimate-gap.json``.

On the ν = 0.01 cases and their bell cases the presets' latent controllers lose to the
leaderboard's ``lqg`` by far, with 4 latent states. These rows take the candidate causes
apart, every one scored on every ``test`` initial condition and paired per
initial condition against that ``lqg`` (:func:`~symctl.evaluation.case_lqg`, its process
noise tuned by :func:`~symctl.evaluation.tune_lqg`):

- ``ideal r-state model`` (:class:`IdealLatentLQG`): what a perfectly identified linear
  latent model of ``r`` states would score behind its own Kalman filter on the case's noisy
  sensors. Its states are the first ``r`` Fourier modes :math:`V_r` of the field
  (``quadratic_capacity.fourier_basis``), its model the exact linearisation projected on
  them, :math:`z_{t+1} = V_r^\top A V_r z_t + V_r^\top B u_t`, :math:`y_t = C V_r z_t + e_t`,
  the modes it leaves out counted as measurement noise with their exact free-evolution
  moments from the case's prior :math:`(m_0, P_0)` (the ``lqg``'s), :math:`e_t \sim
  N(C \Pi A^t m_0,\ \sigma^2 I + C \Pi A^t P_0 A^{t\top} \Pi C^\top)`, :math:`\Pi = I - V_r
  V_r^\top` (which commutes with the circulant :math:`A`); its law the LQR of the projected
  model with the actions restricted to the ``m`` directions that move the modes most
  (``latent_control_cap.reduced_gain``). No process noise: with ``r`` the full grid it is the
  ``lqg`` without process noise (the same rewards to 1e-12 relative, checked on ``dev``).
- ``ideal r-state model, physics gain`` (FO, r = 4 and 8): the same filter with the
  ``lqg``'s full-state gain on the field it estimates, :math:`V_r z`: the estimate's cost
  alone, as in the rows below.
- ``PRESET latent LQR``: the preset's own runs (``runs/leaderboard``, every training seed),
  the latent LQR of its learned model on its filter's estimate, as the leaderboard scores it;
  on FO also the runs of the 8-state ablation ``fo-nu001-k5-lat8``
  (``symctl sweep benchmarks/ablations/sweeps/nu001-lat8.toml --out runs/nu001-lat8``), the
  same preset with 8 latent states and 8 filter directions.
- ``PRESET physics LQR on its filter`` (FO only, where the sensors see every grid point): the
  ``lqg``'s gain applied to the same runs' filter's reconstruction of the field less its
  reconstruction of the zero field (the reconstruction keeps the directions outside the
  filter's span at the data's mean, which a full-state gain would fight at every step): the
  learned estimate kept, the learned control law replaced. Beside it, with the same gain:
  ``PRESET ideal model on its coordinates`` (the ideal filter on the span of the run's
  filter's directions: there :math:`\Pi` does not commute with :math:`A`, so the model is
  the projection of the linearisation and the left-out part's pull on the coordinates is
  left out, as any model of those coordinates leaves it) and ``PRESET its filter with the
  exact model`` (the run's filter with its identified ``a, b, c`` replaced by the
  linearisation projected on its coordinates, its noise covariances and prior kept). From
  the ideal Fourier filter to the run's filter, each step changes one thing: the
  coordinates, the noise model (the run's ``Q``, ``R`` and prior), the identified dynamics.

The ideal rows against ``lqg`` give what the latent size costs given a perfect model; the
learned law against the physics law on the same filter what the learned control law costs;
the physics law on the learned filter against ``lqg`` what the learned estimate costs.

JSON (``symctl-estimate-gap``, version 1; :func:`symctl.results.write_result`)::

    {"format", "format_version", "provenance", "settings": {"sizes", "runs"},
     "cases": {case: {"reference": {"process_noise", "windows": {window: mean}},
                      "rows": [{"name", "kind", "windows": {window: {"mean", "difference":
                                {"mean", "ci95", "p_value"}}}}]}},
     "wall_time_s"}
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import quadratic_capacity as qc
import result_cli
from latent_control_cap import reduced_gain

from symctl.controllers import PhysicsLQR
from symctl.controllers.physics import burgers_linearisation, lqr_gain
from symctl.evaluation import (
    CASES,
    case_lqg,
    case_prior,
    evaluate,
    evaluation_task,
    paired_difference,
    paired_two_level,
    tune_lqg,
)
from symctl.pipeline.control import build_controller, run_plant
from symctl.rl.observer import FilteredController

FORMAT = ("symctl-estimate-gap", 1)
SIZES = ((4, 4), (8, 8), (16, 8))  # (r, m): latent states, latent controls
RUN_SETS = {  # sensors: (name, directory of seed-0 ... seed-2)
    "fo": (
        ("burgers-fo-nu001-k5", Path("runs/leaderboard/burgers-fo-nu001-k5")),
        ("fo-nu001-k5-lat8", Path("runs/nu001-lat8/fo-nu001-k5-lat8")),
    ),
    "po": (("burgers-po-nu001-k5", Path("runs/leaderboard/burgers-po-nu001-k5")),),
}
SEEDS = (0, 1, 2)
CASES_OF = {  # case: the sensors of its runs
    "burgers-fo-nu001": "fo",
    "burgers-fo-bell": "fo",
    "burgers-po-nu001": "po",
    "burgers-po-bell": "po",
}
HORIZON = 20  # the pipeline's


class IdealLatentLQG:
    """``u = clip(-L V z)`` on the Kalman estimate ``z`` in a basis ``V`` (module docstring).

    Parameters
    ----------
    task : BurgersTask
    prior : tuple
        Mean and covariance of the first state.
    steps : int
        Controlled steps of an episode.
    basis : ndarray, shape (n_grid, r)
        Orthonormal columns: the latent coordinates.
    law : ndarray, shape (n_actuators, n_grid)
        The full-state control law applied to the field ``V z``.
    """

    def __init__(self, task: Any, prior: tuple[Any, Any], steps: int, basis: Any, law: Any) -> None:
        lin = burgers_linearisation(task)
        n = len(lin.A)
        self.v = np.asarray(basis)
        self.gain = np.asarray(law) @ self.v
        self.a, self.b = self.v.T @ lin.A @ self.v, self.v.T @ lin.B
        self.c, self.low, self.high = lin.C @ self.v, task.action_low, task.action_high
        mean, cov = prior
        rest = np.eye(n) - self.v @ self.v.T
        self.moments = []  # per step: the left-out modes' mean and covariance at the sensors
        for _ in range(steps + 1):
            self.moments.append((lin.C @ rest @ mean, lin.C @ rest @ cov @ rest @ lin.C.T))
            mean, cov = lin.A @ mean, lin.A @ cov @ lin.A.T
        self.z0, self.p0 = self.v.T @ prior[0], self.v.T @ prior[1] @ self.v
        self.noise = float(task.observation_noise_std) ** 2 * np.eye(len(lin.C))

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, int]]:
        """Update with ``obs``, act, predict; the state: the prediction, its covariance, t.

        Every member starts together (the evaluation's episodes have one length), so the
        covariance and the step are shared.
        """
        obs = np.atleast_2d(obs)
        if state is None:
            z, p, t = np.tile(self.z0, (len(obs), 1)), self.p0, 0
        else:
            z, p, t = state
        offset, left_out = self.moments[min(t, len(self.moments) - 1)]
        gain = np.linalg.solve(self.c @ p @ self.c.T + left_out + self.noise, self.c @ p).T
        z = z + (obs - z @ self.c.T - offset) @ gain.T
        p = p - gain @ self.c @ p
        u = np.clip(-z @ self.gain.T, self.low, self.high)
        return u, (z @ self.a.T + u @ self.b.T, self.a @ p @ self.a.T, t + 1)


class Centred:
    """A filter whose reconstruction is relative to its reconstruction of the zero field."""

    def __init__(self, observer: Any, n_obs: int) -> None:
        self.observer = observer
        self.offset = observer.reconstruct(observer.measure(np.zeros((1, n_obs))))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.observer, name)

    def reconstruct(self, estimates: Any) -> np.ndarray:
        """The deviation from the zero field that the estimates stand for."""
        return np.asarray(self.observer.reconstruct(estimates) - self.offset)


def _estimates(
    observer: Any, task: Any, privileged: Any, prior: tuple[Any, Any], steps: int
) -> dict[str, Any]:
    """The physics gain on three estimates in a run's filter's coordinates (FO).

    ``ideal model on its coordinates``: :class:`IdealLatentLQG` on the span of the filter's
    directions; ``its filter with the exact model``: the run's filter with its identified
    ``a, b, c`` replaced by the exact linearisation projected on its coordinates
    (``W A W^+``, ``W B``, ``W (A - I) mean`` for ``y = W (x - mean)``), its noise
    covariances and prior kept; ``physics LQR on its filter``: the run's filter as it is.
    """
    lin = burgers_linearisation(task)
    law = lqr_gain(lin)
    w = observer.directions / observer.scale[None, :]  # y = W (x - mean) on FO's full grid
    galerkin = dataclasses.replace(
        observer,
        a=w @ lin.A @ np.linalg.pinv(w),
        b=w @ lin.B,
        c=w @ (lin.A - np.eye(len(lin.A))) @ observer.mean,
    )
    physics = PhysicsLQR(privileged)
    ideal = IdealLatentLQG(task, prior, steps, np.linalg.qr(w.T)[0], law)
    return {
        "ideal model on its coordinates, physics gain": ideal,
        "its filter with the exact model, physics gain": FilteredController(
            physics, Centred(galerkin, task.n_obs)
        ),
        "physics LQR on its filter": FilteredController(physics, Centred(observer, task.n_obs)),
    }


def _windows(controller: Any, case: str, task: Any) -> dict[str, np.ndarray]:
    rewards = evaluate(controller, case, seeds="test", task=task).rewards
    return {w: rewards[:, a:b].mean(axis=1) for w, (a, b) in CASES[case].windows.items()}


def _row(name: str, kind: str, values: list[dict[str, np.ndarray]], reference: Any) -> dict:
    windows = {}
    for w, ref in reference.items():
        rows = np.stack([v[w] for v in values])
        diff = paired_difference(rows[0], ref) if len(rows) == 1 else paired_two_level(rows, ref)
        windows[w] = {
            "mean": float(rows.mean()),
            "difference": {"mean": diff.mean, "ci95": list(diff.ci95), "p_value": diff.p_value},
        }
    return {"name": name, "kind": kind, "windows": windows}


def measure(case: str) -> dict[str, Any]:
    """Every row of one case."""
    task = evaluation_task(case)
    prior = case_prior(case, task)
    noise = tune_lqg(case, prior=prior).value
    reference = _windows(case_lqg(case, task, noise, prior), case, task)
    steps, lin = CASES[case].steps, burgers_linearisation(task)
    n = len(lin.A)
    rows = []
    for r, m in SIZES:
        basis = qc.fourier_basis(n, r).T
        ideal = IdealLatentLQG(task, prior, steps, basis, reduced_gain(lin, r, m))
        name = f"ideal {r}-state model, {m} controls"
        rows.append(_row(name, "ideal", [_windows(ideal, case, task)], reference))
    sensors = CASES_OF[case]
    if sensors == "fo":  # the estimate alone: the physics gain on every estimate below
        for r in (4, 8):
            basis = qc.fourier_basis(n, r).T
            ideal = IdealLatentLQG(task, prior, steps, basis, lqr_gain(lin))
            name = f"ideal {r}-state model, physics gain"
            rows.append(_row(name, "ideal", [_windows(ideal, case, task)], reference))
    privileged = evaluation_task(case, sensor_noise_std=0.0)
    for label, directory in RUN_SETS[sensors]:
        found: dict[str, list[dict[str, np.ndarray]]] = {}
        for seed in SEEDS:
            rp = run_plant(directory / f"seed-{seed}")
            controllers = {"latent LQR": build_controller("lqr", rp, HORIZON, None, task)}
            if sensors == "fo":
                controllers.update(_estimates(rp.observer, task, privileged, prior, steps))
            for name, controller in controllers.items():
                found.setdefault(name, []).append(_windows(controller, case, task))
        for name, values in found.items():
            kind = "learned" if name == "latent LQR" else "learned filter"
            rows.append(_row(f"{label} {name}", kind, values, reference))
    means = {w: float(v.mean()) for w, v in reference.items()}
    return {"reference": {"process_noise": noise, "windows": means}, "rows": rows}


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """Every case, ``--jobs`` processes."""
    tic = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        cases = dict(zip(CASES_OF, pool.map(measure, CASES_OF), strict=True))
    runs = {sensors: {name: str(d) for name, d in sets} for sensors, sets in RUN_SETS.items()}
    settings = {"sizes": [list(s) for s in SIZES], "runs": runs}
    return {"settings": settings, "cases": cases, "wall_time_s": time.perf_counter() - tic}


def markdown(data: dict[str, Any]) -> str:
    """The report: per case, every row's windows and its paired difference to ``lqg``."""
    command = data["provenance"].get("command", "python benchmarks/estimate_gap.py")
    lines = [
        f"<!-- generated by `{command}`; re-render with `python benchmarks/estimate_gap.py "
        "--from results/estimate-gap.json --markdown <this file>` -->",
        "",
        "# Where the learned latent controllers lose to the LQG",
        "",
        "Every `test` initial condition, mean reward per step of each window (higher is "
        "better) and the paired difference to the leaderboard's `lqg` (its process noise "
        "tuned) with its 95 % bootstrap interval (the learned rows: over the three training "
        "seeds x the initial conditions). `ideal r-state model`: the exact linearisation "
        "projected on the first r Fourier modes behind its own Kalman filter on the noisy "
        "sensors (the left-out modes as measurement noise of known moments), the LQR of "
        "that model on m action directions: a perfectly identified linear latent model of "
        "r states (`physics gain`: the `lqg`'s gain on the field it estimates instead). "
        "`latent LQR`: the preset's runs as the leaderboard scores them. FO only, the "
        "`lqg`'s gain on three estimates in the coordinates of the same runs' filter: the "
        "ideal filter on them, the runs' filter with the exact linearisation projected on "
        "them in place of its identified model, and the runs' filter as it is. "
        "`benchmarks/estimate_gap.py`'s docstring defines every row.",
        "",
    ]
    for case, entry in data["cases"].items():
        ref = entry["reference"]
        windows = list(ref["windows"])
        head = " | ".join(f"{w} | {w} - lqg" for w in windows)
        lines += [
            f"## `{case}`",
            "",
            f"| controller | {head} |",
            "|---|" + "---:|---|" * len(windows),
            f"| `lqg` (process noise {ref['process_noise']:g}) | "
            + " | ".join(f"{ref['windows'][w]:.4g} | reference" for w in windows)
            + " |",
        ]
        for row in entry["rows"]:
            cells = []
            for w in windows:
                cells += [
                    f"{row['windows'][w]['mean']:.4g}",
                    result_cli.interval_cell(row["windows"][w]["difference"]),
                ]
            lines.append(f"| {row['name']} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [f"Total wall time {data['wall_time_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "estimate-gap")
    options.add_argument("--jobs", type=int, default=2)
    result_cli.run(options, argv, "benchmarks/estimate_gap.py", FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
