"""The latent-MPC-vs-PPO benchmark of trained runs, written as a Markdown report.

Run::

    .venv/bin/python benchmarks/control_benchmark.py RUN[=THRESHOLD] ... --out REPORT.md

For each Dyna run directory (written by ``symctl train``): the equations stage (at the run's
own threshold, or refit at ``THRESHOLD``), the analysis stage and the benchmark stage with
every controller, then one section per run with the equations, the equilibria and the
benchmark table (the latency is per control step, measured in the closed loop on the real
PDE with the five evaluation seeds batched). Anything in an existing report above the line
``<!-- generated part -->`` (the findings written by hand) is kept.

A second part measures solver latency alone on a known toy latent model (a 2-state cubic
map with one input, identity encoders), where every solve is well posed: the NMPC with
``sqpmethod`` and with IPOPT, the linear MPC and LQR, single observations, N = 20.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from symctl.control import LatentNMPC, LatentPlant, LinearMPC, LQRController, linearise
from symctl.pipeline.control import analyze_run, benchmark_run
from symctl.pipeline.equations import export_equations
from symctl.runs import read_run
from symctl.symbolic import LatentModel

MARKER = "<!-- generated part -->"


def _toy() -> LatentPlant:
    # z1+ = 0.9 z1 + 0.2 z2 - 0.1 z1^3 + 0.5 u,  z2+ = -0.3 z1 + 1.05 z2 + 0.2 u (unstable at 0)
    exponents = np.array([[1, 0, 0], [0, 1, 0], [3, 0, 0], [0, 0, 1]])
    coefficients = np.array([[0.9, -0.3], [0.2, 1.05], [-0.1, 0.0], [0.5, 0.2]])
    return LatentPlant.identity(LatentModel(exponents, coefficients, 2, 1), [-2.0], [2.0])


def toy_latency(steps: int = 400) -> list[dict[str, Any]]:
    """Median and p95 per-step latency of each controller in closed loop on the toy map."""
    plant = _toy()
    lin = linearise(plant, [0.0, 0.0])
    step = plant.step()
    controllers = {
        "nmpc (sqpmethod)": LatentNMPC(plant, horizon=20),
        "nmpc (ipopt)": LatentNMPC(plant, horizon=20, solver="ipopt"),
        "lmpc (OSQP)": LinearMPC(plant, lin, horizon=20),
        "lqr": LQRController(plant, lin),
    }
    rng = np.random.default_rng(0)
    rows = []
    for name, controller in controllers.items():
        times, state = [], None
        for episode in range(steps // 40):
            z = rng.uniform(-1.5, 1.5, 2)
            start = np.array([True])
            for _ in range(40):
                tic = time.perf_counter()
                u, state = controller.predict(z[None], state, start)
                times.append(time.perf_counter() - tic)
                start = np.array([False])
                z = np.asarray(step(z, np.ravel(u))).ravel()
            del episode
        ms = 1e3 * np.array(times)
        rows.append(
            {
                "controller": name,
                "median_ms": float(np.median(ms)),
                "p95_ms": float(np.percentile(ms, 95)),
                "failures": int(getattr(controller, "n_failures", 0)),
                "steps": len(ms),
            }
        )
    return rows


def _run_section(directory: Path, threshold: float | None) -> str:
    equations = export_equations(directory, threshold)
    analysis = analyze_run(directory)
    benchmark = benchmark_run(directory)
    info = read_run(directory)
    lines = [f"## `{benchmark['run']}` ({analysis['preset']}, case `{benchmark['env']}`)", ""]
    lines += [
        f"Trained with `symctl train {info.config.name} --seed {info.seed} --out {directory}` "
        f"({info.metrics['fom_interactions']} real steps, {info.metrics['wall_time_s']:.0f} s"
        + (", fast" if info.fast else "")
        + ").",
        "",
    ]
    lines += [f"{equations.label()}.", "", equations.render("markdown").split("\n\n", 1)[1], ""]
    for e in analysis["equilibria"][:3]:
        radius = e["closed_loop_spectral_radius"]
        lines.append(
            f"- equilibrium at z = [{', '.join(f'{v:.3g}' for v in e['z'])}]: spectral radius "
            f"{e['spectral_radius']:.3g} ({'stable' if e['stable'] else 'unstable'}), "
            f"controllability rank {e['ctrb_rank']}/{len(e['z'])}, LQR closed-loop radius "
            + (f"{radius:.3g}" if radius is not None else f"n/a ({e.get('lqr_failure')})")
        )
    if not analysis["equilibria"]:
        lines.append(f"- no equilibrium: {analysis['fallback']['reason']}")
    loop = analysis["ppo_closed_loop"]
    lines += [
        f"- PPO's closed-loop latent Jacobian at that point: spectral radius "
        f"{loop['spectral_radius']:.3g}",
        "",
        "| controller | case | window | per-step reward | diverged | solver failures | "
        "latency median (p95) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, entry in benchmark["controllers"].items():
        if "unavailable" in entry:
            lines.append(f"| {name} | - | - | unavailable: {entry['unavailable']} | | | |")
            continue
        lat = entry["latency_ms"]
        for case, result in entry["cases"].items():
            for window, w in result["windows"].items():
                lines.append(
                    f"| {name} | {case} | {window} | {w['per_step_mean']:.4g} ± "
                    f"{w['per_step_std']:.2g} | {result['diverged']}/{len(result['seeds'])} | "
                    f"{entry['failures']} | {lat['median']:.3g} ms ({lat['p95']:.3g}) |"
                )
    return "\n".join(lines) + "\n"


def main() -> None:
    """Benchmark the given runs and write the report."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="RUN or RUN=THRESHOLD")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    sections = []
    for spec in args.runs:
        path, _, value = spec.partition("=")
        print(f"benchmarking {path} ...", file=sys.stderr)
        sections.append(_run_section(Path(path), float(value) if value else None))
    toy = toy_latency()
    table = ["| controller | median | p95 | failures | steps |", "|---|---|---|---|---|"]
    table += [
        f"| {r['controller']} | {r['median_ms']:.3g} ms | {r['p95_ms']:.3g} ms | "
        f"{r['failures']} | {r['steps']} |"
        for r in toy
    ]
    command = "benchmarks/control_benchmark.py " + " ".join(args.runs) + f" --out {args.out}"
    kept = ""
    if args.out.is_file() and MARKER in args.out.read_text():
        kept = args.out.read_text().split(MARKER)[0]
    text = (
        kept
        + f"{MARKER}\n<!-- generated by `.venv/bin/python {command}` -->\n\n"
        + "\n".join(sections)
        + "\n## Solver latency on a well-posed toy model\n\n"
        + "2-state cubic map, one input, identity encoders, N = 20, single observations, "
        + "closed loop on the map itself.\n\n"
        + "\n".join(table)
        + "\n"
    )
    args.out.write_text(text)
    print(json.dumps(toy, indent=1))


if __name__ == "__main__":
    main()
