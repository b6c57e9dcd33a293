r"""What the true Burgers physics leaves a nonlinear latent model to gain (a benchmark).

Run on demand (about half an hour on two cores)::

    python benchmarks/headroom.py --json results/headroom.json --markdown reports/headroom.md

and re-render the Markdown from the JSON alone with ``--from results/headroom.json``.

Both measurements put the true PDE where a learned model would be, so that no fitting error
enters: they bound what a better model, nonlinear or not, can give, and how much of that is
the nonlinearity's.

**Prediction from one noisy observation** (the cases and held-out trajectories of
``benchmarks/model_quality.py``: its generators, the same first 16 per action family). The
state at every start is estimated from its one noisy observation by the best linear
(Gaussian) estimate, :math:`\hat x = \mu + P C^T (C P C^T + \sigma^2 I)^{-1} (y - C\mu)`,
with :math:`\mu, P` the mean and covariance of the true states at the starts of
:data:`PRIOR_TRAJECTORIES` further trajectories of the family (children 16 and on of the
same seed sequence; pooled over the start steps, so the estimate does not know the time, as
a model's encoder does not), and rolled forward with the true actions by

- ``true-pde``: the env's own solver;
- ``linearisation``: the exact linearisation at the zero field
  (:func:`~symctl.controllers.physics.burgers_linearisation`).

Errors are ``model_quality``'s normalised h-step errors against the noise-free observation
(the same denominator). ``true-pde`` is close to the floor of any model started from one
noisy observation (a model cannot beat the true dynamics; a nonlinear estimator could beat
the linear one by a little); ``linearisation - true-pde`` is all that nonlinear dynamics can
add there. (From the true state the linearisation's errors are in reports/model-quality.md.)

**Control from the noisy sensors** (:data:`CONTROL_CASES`, every ``test`` initial condition
of the leaderboard's protocol). The LQR gain of the exact linearisation
(:func:`~symctl.controllers.physics.lqr_gain`) behind two filters with the same prior (the
leaderboard's: :func:`~symctl.controllers.physics.initial_prior`, on the bell cases
:func:`~symctl.controllers.physics.empirical_prior` of the state after the warm-up), the same
sensor noise and no process noise:

- ``lqg``: :class:`~symctl.controllers.PhysicsLQG`, the Kalman filter of the linearisation
  (the leaderboard's reference without the process noise it tunes, which is none on the
  uniform cases);
- ``ekf-lqr``: :class:`~symctl.controllers.PhysicsEKF`, an extended Kalman filter on the
  true nonlinear solver (the committed results were measured with this benchmark's own copy
  of the filter, before it moved into the library; the two agree to 1e-9 relative).

Paired per initial condition, ``ekf-lqr - lqg`` per window with its 95 % bootstrap interval
(:func:`~symctl.evaluation.paired_difference`). Beside them, from
``results/leaderboard/leaderboard.json``: ``lqr-privileged`` (the same gain on the true
state), the ``oracle`` (open loops optimised on the true PDE, first 20 members) and the best
learned controller of the case. If the oracle and the privileged LQR agree, a nonlinear
control law has nothing to add given the state; if ``ekf-lqr`` does not beat ``lqg``, a
nonlinear model of the dynamics has nothing to add to the estimate either.

JSON (``symctl-headroom``, version 1; :func:`symctl.results.write_result`)::

    {"format", "format_version", "provenance",
     "settings": {"trajectories", "prior_trajectories", "horizons", "members", ...},
     "prediction": {case: {family: {"true-pde": {h: e}, "linearisation": {h: e}}}},
     "control": {case: {"wall_time_s": {controller: s},
                        "windows": {window: {"lqg": {"mean", "ci95"}, "ekf-lqr": {...},
                                             "difference": {"mean", "ci95", "p_value"},
                                             "leaderboard": {name: mean}}}}},
     "wall_time_s"}
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import model_quality as mq
import numpy as np
import result_cli
import torch
from numpy.typing import NDArray

from symctl.controllers import PhysicsEKF, PhysicsLQG
from symctl.controllers.physics import burgers_linearisation, empirical_prior
from symctl.evaluation import evaluate, evaluation_task, paired_difference, summarize
from symctl.evaluation.protocol import CASES
from symctl.results import read_result

Array = NDArray[np.float64]
FORMAT = ("symctl-headroom", 1)
PREDICTION_CASES = mq.PRESETS_MEASURED[:4]  # the Burgers runs of model_quality
PRIOR_TRAJECTORIES = 64
CONTROL_CASES = (
    "burgers-fo",
    "burgers-po",
    "burgers-fo-nu001",
    "burgers-po-nu001",
    "burgers-fo-bell",
    "burgers-po-bell",
)
LEADERBOARD = Path("results/leaderboard/leaderboard.json")
LEADERBOARD_FORMAT = ("symctl-leaderboard", 1)


def log(message: str) -> None:
    print(f"[headroom {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# -- prediction --------------------------------------------------------------------------------


def posterior_estimate(prior_states: Array, sensors: Array, noise_std: float, y: Array) -> Array:
    r"""The Gaussian posterior mean of the states behind observations ``y`` (rows).

    Prior: the sample mean and covariance of ``prior_states`` ``(M, n)``; ``y = C x + v``,
    :math:`v \sim N(0, \sigma^2 I)`.
    """
    mean, cov = prior_states.mean(axis=0), np.cov(prior_states, rowvar=False)
    innovation = sensors @ cov @ sensors.T + noise_std**2 * np.eye(len(sensors))
    gain = np.linalg.solve(innovation, sensors @ cov).T
    return np.asarray(mean + (y - mean @ sensors.T) @ gain.T)


def prediction_errors(case: mq.Case, family: str, trajectories: int) -> dict[str, dict[str, float]]:
    """The normalised h-step errors of the true PDE and of its linearisation from the estimate."""
    task = case.task
    data = mq.simulate(case, family, trajectories + PRIOR_TRAJECTORIES)
    if data.diverged:
        raise RuntimeError(f"{case.name}, {family}: {data.diverged} trajectories diverged")
    held = mq.Trajectories(
        data.noisy[:trajectories],
        data.clean[:trajectories],
        data.states[:trajectories],
        data.actions[:trajectories],
        0,
    )
    starts = mq.starts_of(held)
    sensors = np.asarray(task.sensor_matrix, dtype=np.float64)
    n = sensors.shape[1]
    prior = data.states[trajectories:, starts].reshape(-1, n)
    noisy = held.noisy[:, starts].reshape(-1, sensors.shape[0])
    estimate = posterior_estimate(prior, sensors, task.observation_noise_std, noisy)
    lin = burgers_linearisation(task)
    scale = mq.family_spread(held)
    errors: dict[str, dict[str, float]] = {}
    for name in ("true-pde", "linearisation"):
        x, errors[name] = estimate.copy(), {}
        for k in range(1, max(mq.HORIZONS) + 1):
            u = held.actions[:, starts + k - 1].reshape(-1, held.actions.shape[2])
            x = task.solver.step(x, u) if name == "true-pde" else x @ lin.A.T + u @ lin.B.T
            if k in mq.HORIZONS:
                target = mq.targets(held, k)
                errors[name][str(k)] = mq.normalised_error(target, x @ sensors.T, scale)
    return errors


# -- control -----------------------------------------------------------------------------------


def _controller(case: str, name: str) -> Any:
    """``lqg`` or ``ekf-lqr`` on ``case``, from the leaderboard's prior."""
    task = evaluation_task(case)
    warmup = CASES[case].warmup_steps
    prior = empirical_prior(task, warmup) if warmup else (None, None)
    return {"lqg": PhysicsLQG, "ekf-lqr": PhysicsEKF}[name](task, *prior)


def _run_control(case: str, name: str) -> tuple[Array, float]:
    """One controller's per-step rewards on every ``test`` member, and its wall time."""
    torch.set_num_threads(1)
    controller = _controller(case, name)
    tic = time.perf_counter()
    result = evaluate(controller, case, seeds="test", controller_name=name)
    return result.rewards, time.perf_counter() - tic


def control_headroom(cases: tuple[str, ...], jobs: int) -> dict[str, Any]:
    """``lqg`` and ``ekf-lqr`` on every case, paired, with the leaderboard's figures."""
    board = read_result(LEADERBOARD, LEADERBOARD_FORMAT)["cases"]
    tasks = [(case, name) for case in cases for name in ("lqg", "ekf-lqr")]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        cases_of, names_of = [c for c, _ in tasks], [n for _, n in tasks]
        done = dict(zip(tasks, pool.map(_run_control, cases_of, names_of), strict=True))
    out: dict[str, Any] = {}
    for case in cases:
        entry: dict[str, Any] = {"wall_time_s": {}, "windows": {}}
        for window, (first, stop) in CASES[case].windows.items():
            means = {}
            for name in ("lqg", "ekf-lqr"):
                rewards, took = done[(case, name)]
                entry["wall_time_s"][name] = took
                means[name] = rewards[:, first:stop].mean(axis=1)
            difference = paired_difference(means["ekf-lqr"], means["lqg"])
            controllers = board[case]["controllers"]
            learned = {k: v for k, v in controllers.items() if "/" in k}
            best = max(learned, key=lambda k: learned[k]["windows"][window]["mean"])
            entry["windows"][window] = {
                **{
                    name: {"mean": summarize(m).mean, "ci95": list(summarize(m).ci95)}
                    for name, m in means.items()
                },
                "difference": {
                    "mean": difference.mean,
                    "ci95": list(difference.ci95),
                    "p_value": difference.p_value,
                },
                "leaderboard": {
                    "lqg": controllers["lqg"]["windows"][window]["mean"],
                    "lqr-privileged": controllers["lqr-privileged"]["windows"][window]["mean"],
                    "oracle": controllers.get("oracle", {})
                    .get("windows", {})
                    .get(window, {})
                    .get("mean"),
                    f"best learned ({best})": learned[best]["windows"][window]["mean"],
                },
            }
        out[case] = entry
    return out


# -- report ------------------------------------------------------------------------------------


def prediction_table(data: dict[str, Any]) -> list[str]:
    """Every horizon's errors of the true PDE and of the linearisation, per case and family."""
    head = [f"{f} h={h}" for f in mq.FAMILIES for h in mq.HORIZONS]
    lines = ["| case | dynamics | " + " | ".join(head) + " |", "|---|---|" + "---:|" * len(head)]
    for case, families in data["prediction"].items():
        for name in ("true-pde", "linearisation"):
            cells = [f"{families[f][name][str(h)]:.3g}" for f in mq.FAMILIES for h in mq.HORIZONS]
            lines.append(f"| `{case}` | {name} | " + " | ".join(cells) + " |")
    return lines


def twenty_step_table(data: dict[str, Any]) -> list[str]:
    """The 20-step errors only: ``true-pde / linearisation`` per case and family."""
    h = str(max(mq.HORIZONS))
    lines = ["| case | " + " | ".join(mq.FAMILIES) + " |", "|---|" + "---:|" * len(mq.FAMILIES)]
    for case, families in data["prediction"].items():
        cells = [
            f"{families[f]['true-pde'][h]:.3g} / {families[f]['linearisation'][h]:.3g}"
            for f in mq.FAMILIES
        ]
        lines.append(f"| `{case}` | " + " | ".join(cells) + " |")
    return lines


def control_table(data: dict[str, Any]) -> list[str]:
    """LQG against the EKF's LQR per case and window, with the leaderboard's figures."""
    lines = [
        "| case | window | lqg | ekf-lqr | ekf-lqr - lqg | lqr-privileged | oracle (20) "
        "| best learned |",
        "|---|---|---:|---:|---|---:|---:|---|",
    ]
    for case, entry in data["control"].items():
        for window, w in entry["windows"].items():
            board = w["leaderboard"]
            (best,) = [k for k in board if k.startswith("best learned")]
            oracle = board["oracle"]
            lines.append(
                f"| `{case}` | {window} | {w['lqg']['mean']:.4g} | {w['ekf-lqr']['mean']:.4g} "
                f"| {result_cli.interval_cell(w['difference'], 4)} | {board['lqr-privileged']:.4g} "
                f"| {'-' if oracle is None else f'{oracle:.4g}'} "
                f"| {board[best]:.4g} `{best[len('best learned (') : -1]}` |"
            )
    return lines


def markdown(data: dict[str, Any]) -> str:
    command = data["provenance"].get("command", "python benchmarks/headroom.py")
    settings = data["settings"]
    lines = [
        f"<!-- generated by `{command}`; re-render with `python benchmarks/headroom.py --from "
        f"{settings['json']} --markdown <this file>` -->",
        "",
        "# What the true Burgers physics leaves a nonlinear model to gain",
        "",
        "The true PDE in place of a learned model (`benchmarks/headroom.py`; its docstring "
        "defines every measure): what a perfect model could do from the benchmark's noisy "
        "sensors, and how much of it is the nonlinearity's.",
        "",
        "## Prediction from one noisy observation",
        "",
        f"`benchmarks/model_quality.py`'s held-out trajectories ({settings['trajectories']} "
        "per action family, same generators, same normalisation: 1 is predicting the "
        "family's mean). Each start's state estimated from its one noisy observation by the "
        f"Gaussian posterior mean (prior: {settings['prior_trajectories']} further "
        "trajectories of the family), then rolled forward with the true actions by the true "
        "solver (`true-pde`) or by the exact linearisation at the zero field "
        "(`linearisation`). The first is near the floor of any model from one noisy "
        "observation; the difference is all that nonlinear dynamics could add.",
        "",
        *prediction_table(data),
        "",
        "## Control from the noisy sensors",
        "",
        f"Every `test` initial condition ({settings['members']} per case), mean reward per "
        "step of the window (higher is better). `lqg`: the exact linearisation's LQR gain "
        "behind its Kalman filter (the leaderboard's reference without its tuned process "
        "noise, which is none on the uniform cases); `ekf-lqr`: the same gain "
        "behind an extended Kalman filter on the true nonlinear solver (same prior, same "
        "noise, no process noise). `ekf-lqr - lqg`: paired mean difference and 95 % "
        "bootstrap interval. From the leaderboard: `lqr-privileged` (the same gain on the "
        "true state), the `oracle` (open loops optimised on the true PDE, first 20 members) "
        "and the best learned controller of the case.",
        "",
        *control_table(data),
        "",
        f"Total wall time {data['wall_time_s'] / 60:.1f} min.",
        "",
    ]
    return "\n".join(lines)


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """The prediction and control measurements, and the settings."""
    tic = time.perf_counter()
    torch.set_num_threads(1)
    prediction = {}
    for name in PREDICTION_CASES:
        case = mq.load_case(name, mq.DEFAULT_CASES[name])
        prediction[name] = {f: prediction_errors(case, f, args.trajectories) for f in mq.FAMILIES}
        log(f"prediction: {name} done")
    control = control_headroom(CONTROL_CASES, args.jobs)
    log("control done")
    settings = {
        "trajectories": args.trajectories,
        "prior_trajectories": PRIOR_TRAJECTORIES,
        "horizons": list(mq.HORIZONS),
        "members": "every member of the test set",
        "finite_difference": PhysicsEKF.FINITE_DIFFERENCE,
        "json": str(args.json),
    }
    return {
        "settings": settings,
        "prediction": prediction,
        "control": control,
        "wall_time_s": time.perf_counter() - tic,
    }


def main(argv: list[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "headroom")
    options.add_argument("--trajectories", type=int, default=16, metavar="N")
    options.add_argument("--jobs", type=int, default=2)
    result_cli.run(options, argv, "benchmarks/headroom.py", FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
