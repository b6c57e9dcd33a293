r"""The optimal-control oracle on the true PDE, per held-out initial condition (a benchmark).

Run (about 20 minutes with two jobs on two shared cores; ``--quick`` for a look in a few)::

    OMP_NUM_THREADS=1 nice -n 19 .venv/bin/python benchmarks/oracle.py --members 20 --jobs 2

For the first ``--members`` members of every case's ``test`` set, open-loop actions are
optimised on the real solver (:mod:`symctl.controllers.oracle`): Burgers by L-BFGS-B with
torch gradients, window by window (``train`` over actions 0-19, then ``extrapolation`` over
actions 20-99 with the first fixed); the cavity by L-BFGS-B on a piecewise linear lid of 21
knots with central finite differences. The cost of a step is the full noise-free state's,
so a fully and a partially observed case share one problem: four problems in all (nu = 1,
nu = 0.01, the bell, the cavity), solved once each.

Written:

- ``results/oracle/oracle.json`` (:func:`symctl.results.write_result`): per case the
  per-member window means of the oracle, replayed through
  :func:`~symctl.evaluation.evaluate` with :class:`~symctl.controllers.ActionSequence`
  exactly as the leaderboard scores a controller, and of the baselines on the same members;
  per problem the optimiser's history, starts, iterations and wall time.
- ``results/oracle/actions-<case>.npz``: ``actions`` (members, steps, n_actions), no pickle.
- ``reports/oracle.md``, rendered from the JSON alone (``--report-only`` renders it again).

The figures are the best the optimiser found within its iterations: a reference, not a
bound.
"""

from __future__ import annotations

import argparse
import io
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from symctl.artifacts import atomic_write_bytes, atomic_write_text
from symctl.controllers import ActionSequence, PhysicsLQR, make_baseline
from symctl.controllers.oracle import (
    burgers_oracle,
    held_out_states,
    navier_stokes_oracle,
)
from symctl.evaluation import CASES, evaluate, evaluation_task
from symctl.results import provenance, read_result, write_result

ORACLE_FORMAT = ("symctl-oracle", 1)
PROBLEMS = {
    "burgers-nu1": ("burgers-fo", "burgers-po"),
    "burgers-nu001": ("burgers-fo-nu001", "burgers-po-nu001"),
    "burgers-bell": ("burgers-fo-bell", "burgers-po-bell"),
    "ns": ("ns",),
}
"""The optimisation problems and the cases that share each (same physics, same states)."""
ITERATIONS = {"train": 40, "extrapolation": 15, "episode": 30}
TIME_LIMITS_S = {"train": 300.0, "extrapolation": 300.0, "episode": 600.0}
"""Wall-time budget of each window's optimisation (the machine is shared: the budget, not
the iterations, is what usually stops a run; the report gives the convergence reached)."""
QUICK_ITERATIONS = {"train": 4, "extrapolation": 2, "episode": 2}
BASELINES = {"burgers": ("zero", "p", "lqr-privileged"), "ns": ("zero", "constant", "open-loop")}
_ROOT = Path(__file__).resolve().parents[1]


def solve(problem: str, members: int, iterations: dict[str, int]) -> dict[str, Any]:
    """Optimise one problem on the first ``members`` test members (one process, one thread)."""
    import torch

    torch.set_num_threads(1)
    case = PROBLEMS[problem][0]
    task, states = evaluation_task(case), held_out_states(case, members)
    for other in PROBLEMS[problem][1:]:  # the cases that share the problem share its states
        if not np.array_equal(held_out_states(other, members), states):
            raise RuntimeError(f"{case} and {other} start from different states")
    tic = time.perf_counter()
    if problem == "ns":
        result = navier_stokes_oracle(
            task,
            states,
            max_iterations=iterations["episode"],
            time_limit_s=TIME_LIMITS_S["episode"],
        )
    else:
        windows = CASES[case].windows
        limits = {w: iterations[w] for w in windows}
        budgets = {w: TIME_LIMITS_S[w] for w in windows}
        result = burgers_oracle(task, states, windows, limits, time_limit_s=budgets)
    took = time.perf_counter() - tic
    print(f"{problem}: {members} members optimised in {took:.0f} s", flush=True)
    return {
        "problem": problem,
        "actions": result.actions,
        "rewards": result.rewards,
        "stages": [s.to_dict() for s in result.stages],
        "wall_time_s": took,
        "wall_time_per_ic_s": took / members,
    }


def _baseline(name: str, case: str) -> tuple[Any, Any]:
    """A baseline controller of ``case`` and the task it runs on (the LQR: the true state)."""
    task = evaluation_task(case)
    if name == "lqr-privileged":
        privileged = evaluation_task(case, n_sensors=task.state_shape[0], sensor_noise_std=0.0)
        return PhysicsLQR(privileged), privileged
    return make_baseline(name, task), task


def score_case(case: str, solved: dict[str, Any], members: int) -> dict[str, Any]:
    """Replay the oracle through ``evaluate`` and score the baselines on the same members."""
    replay = evaluate(ActionSequence(solved["actions"]), case, seeds="test", members=members)
    family = "ns" if case == "ns" else "burgers"
    rows = {"oracle": replay.rewards}
    for name in BASELINES[family]:
        controller, task = _baseline(name, case)
        rows[name] = evaluate(controller, case, seeds="test", members=members, task=task).rewards
    windows = {}
    for window, (start, stop) in CASES[case].windows.items():
        means = {name: r[:, start:stop].mean(axis=1) for name, r in rows.items()}
        optimiser = solved["rewards"][:, start:stop].mean(axis=1)
        zero, best = means["zero"].mean(), means["oracle"].mean()
        windows[window] = {
            "steps": [start, stop],
            "controllers": {
                name: {"mean": float(m.mean()), "per_member": m.tolist()}
                for name, m in means.items()
            },
            "gap_closed": {
                name: float((m.mean() - zero) / (best - zero)) if best != zero else None
                for name, m in means.items()
                if name not in ("oracle", "zero")
            },
            "replay_max_abs_diff": float(np.abs(means["oracle"] - optimiser).max()),
        }
    return {
        "members": members,
        "actions": f"actions-{case}.npz",
        "diverged": replay.diverged,
        "windows": windows,
    }


def _npz_bytes(actions: np.ndarray, rewards: np.ndarray) -> bytes:
    """``actions`` (members, steps, n_actions) and the optimiser's ``rewards`` (members, steps)."""
    buffer = io.BytesIO()
    np.savez(buffer, actions=actions, rewards=rewards)
    return buffer.getvalue()


def _stopped_by(message: str) -> str:
    """A short form of L-BFGS-B's stopping message."""
    if "time limit" in message:
        return "time limit"
    if "ITERATIONS" in message:
        return "iterations"
    return "converged" if "CONVERGENCE" in message else message


def render(data: dict[str, Any]) -> str:
    """``reports/oracle.md`` from the content of ``oracle.json``."""
    command = data["provenance"]["command"]
    windows = [w for entry in data["cases"].values() for w in entry["windows"].values()]
    worst = max(w["replay_max_abs_diff"] for w in windows)
    lines = [
        "# The optimal-control oracle on the true PDE",
        "",
        f"Generated by `{command}` (from `results/oracle/oracle.json`; re-render with "
        "`benchmarks/oracle.py --report-only`).",
        "",
        "Open loops optimised per held-out initial condition on the real solver, knowing its "
        "full state: a benchmark reference (the best the optimiser found within its "
        "iterations), not a proven bound. Burgers: L-BFGS-B with torch gradients, the "
        "`train` window over actions 0-19 first, then the `extrapolation` window over "
        "actions 20-99 with those fixed, bounds +-10; the cavity: a piecewise linear lid "
        "(21 knots) in [-1, 5], central finite differences. Each entry is the mean over the "
        "members of the per-member mean reward of the window (higher is better), the "
        "oracle's replayed through `evaluate`.",
        "",
        f"Members: the first {data['members']} of each `test` set"
        + (" (quick mode: a smoke run, not a result)." if data["quick"] else "."),
        f"Total wall time {data['wall_time_s'] / 60:.1f} min with {data['jobs']} job(s).",
        "",
        "## Figures",
        "",
        "Gap closed by a controller: (J - J_zero) / (J_oracle - J_zero) on the same members. "
        "The windows are optimised lexicographically: the `extrapolation` window starts from "
        "the state the oracle's `train` actions leave at step 20, which the first window "
        "does not value, so a feedback that steers the whole episode (the privileged LQR) "
        "can score better there; the `train` window is the oracle's best figure.",
        "",
        "| case | window | oracle | zero | baselines | gap closed |",
        "|---|---|---|---|---|---|",
    ]
    for case, entry in data["cases"].items():
        for window, w in entry["windows"].items():
            c = w["controllers"]
            others = [n for n in c if n not in ("oracle", "zero")]
            base = ", ".join(f"{n} {c[n]['mean']:.6g}" for n in others)
            gap = ", ".join(
                f"{n} {g:.4f}" if g is not None else f"{n} -" for n, g in w["gap_closed"].items()
            )
            lines.append(
                f"| {case} | {window} | {c['oracle']['mean']:.6g} | {c['zero']['mean']:.6g} "
                f"| {base} | {gap} |"
            )
    lines += [
        "",
        "Replay check: the largest difference between a member's window mean replayed "
        f"through `evaluate` and the optimiser's own figure is {worst:.2g}.",
        "",
        "## Cost and convergence",
        "",
        "Objective: mean window cost (-reward) over the members. Starts: the objective of "
        "each warm start; members choose the better one. Relative improvement: "
        "(J before the last 10 iterations - J final) / J final.",
        "",
        "| problem | cases | window | starts | start used | final | iterations (evals) "
        "| rel. improvement, last 10 | stopped by | wall time per IC |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for problem, p in data["problems"].items():
        for stage in p["stages"]:
            starts = ", ".join(f"{k} {v:.6g}" for k, v in stage["starts"].items())
            used = ", ".join(
                f"{k} x{stage['start_used'].count(k)}" for k in sorted(set(stage["start_used"]))
            )
            lines.append(
                f"| {problem} | {', '.join(p['cases'])} | {stage['window']} | {starts} | {used} "
                f"| {stage['objective'][-1]:.6g} | {stage['iterations']} "
                f"({stage['evaluations']}) | {stage['relative_improvement_last_10']:.2e} "
                f"| {_stopped_by(stage['message'])} "
                f"| {stage['wall_time_s'] / data['members']:.1f} s |"
            )
    lines += [
        "",
        "Wall time per IC: the stage's wall time divided by the members (all members are "
        "optimised in one batched problem on one thread). Budgets: "
        + ", ".join(f"{w} {data['iterations'][w]} iterations" for w in data["iterations"])
        + "; wall-time limits "
        + ", ".join(f"{w} {t:g} s" for w, t in data.get("time_limits_s", {}).items())
        + " (the machine was shared: where the time limit stopped a stage, the figure is "
        "the best reached by then, and the relative improvement says how far from "
        "converged it was).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Compute the oracle, write the JSON, the actions and the report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=20, help="test members per case")
    parser.add_argument(
        "--cases", nargs="+", default=list(CASES), choices=list(CASES), help="cases to compute"
    )
    parser.add_argument("--quick", action="store_true", help="3 members, a few iterations")
    parser.add_argument("--jobs", type=int, default=1, help="problems solved in parallel")
    parser.add_argument("--out", type=Path, default=_ROOT / "results" / "oracle")
    parser.add_argument("--report", type=Path, default=_ROOT / "reports" / "oracle.md")
    parser.add_argument("--report-only", action="store_true", help="re-render the report")
    args = parser.parse_args(argv)
    if args.report_only:
        data = read_result(args.out / "oracle.json", ORACLE_FORMAT)
        atomic_write_text(args.report, render(data))
        return 0
    members = 3 if args.quick else args.members
    iterations = QUICK_ITERATIONS if args.quick else ITERATIONS
    origin = provenance()
    args.out.mkdir(parents=True, exist_ok=True)
    tic = time.perf_counter()
    problems = [p for p, cases in PROBLEMS.items() if set(cases) & set(args.cases)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {p: pool.submit(solve, p, members, iterations) for p in problems}
        solved = {p: f.result() for p, f in futures.items()}
    cases, summary = {}, {}
    for problem, out in solved.items():
        names = [c for c in PROBLEMS[problem] if c in args.cases]
        summary[problem] = {
            "cases": names,
            "members": members,
            "stages": out["stages"],
            "wall_time_s": out["wall_time_s"],
            "wall_time_per_ic_s": out["wall_time_per_ic_s"],
        }
        for case in names:
            cases[case] = score_case(case, out, members) | {"problem": problem}
            atomic_write_bytes(
                args.out / f"actions-{case}.npz", _npz_bytes(out["actions"], out["rewards"])
            )
    data = {
        "members": members,
        "quick": bool(args.quick),
        "jobs": args.jobs,
        "iterations": iterations,
        "time_limits_s": TIME_LIMITS_S,
        "wall_time_s": time.perf_counter() - tic,
        "cases": {c: cases[c] for c in CASES if c in cases},
        "problems": summary,
    }
    path = write_result(args.out / "oracle.json", ORACLE_FORMAT, data, origin=origin)
    atomic_write_text(args.report, render(read_result(path, ORACLE_FORMAT)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
