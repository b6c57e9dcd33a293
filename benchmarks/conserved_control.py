r"""The latent MPCs, LQR and PPO of the conserved presets' runs on the real PDE, over seeds.

Run on demand, on the finished runs of ``paper_experiments.py run --out runs/conserved``
(two runs at a time, one thread each; a few minutes in all)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/conserved_control.py \\
        --markdown reports/ablations/conserved-control.md

For every run directory matching ``--runs``: the pipeline's equations stage at the run's
own threshold (0.15), its analysis stage and its benchmark stage with every controller
(``symctl equations``, ``symctl analyze``, ``symctl benchmark`` with their defaults: the
evaluation seeds 42, 123, 789, 2024, 5678, MPC horizon 20; the model-based controllers act
through the run's filter, as its policy does). The table gives, per preset, case (the
run's evaluation case and the out-of-distribution bell) and window, the mean ± std (ddof
0) over the training seeds of each controller's per-step reward, and how many seeds'
controller beat the P controller; and the sparse model's active terms per run.
"""

from __future__ import annotations

import argparse
import glob
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from symctl.pipeline.control import analyze_run, benchmark_run
from symctl.pipeline.equations import export_equations

CONTROLLERS = ("ppo", "nmpc", "lmpc", "lqr", "p", "zero")
CASES = ("nominal", "bell")  # the evaluation case, and the out-of-distribution bell


def _benchmark(directory: str) -> dict[str, Any]:
    """The three stages on one run; its per-controller per-step rewards (nominal case)."""
    equations = export_equations(directory)
    analyze_run(directory)
    result = benchmark_run(directory)
    rewards = {
        name: {
            (case, window): entry["cases"][case]["windows"][window]["per_step_mean"]
            for case in CASES
            for window in ("train", "extrapolation")
        }
        for name, entry in result["controllers"].items()
        if "unavailable" not in entry
    }
    preset = json.loads((Path(directory) / "config.json").read_text())["name"]
    return {
        "run": directory,
        "preset": preset,
        "rewards": rewards,
        "terms": equations.latent.active_terms,
    }


def table(results: list[dict[str, Any]]) -> list[str]:
    """One row per preset, case and window: mean ± std over the seeds, seeds ahead of P."""
    lines = [
        "| preset | case | window | seeds | " + " | ".join(CONTROLLERS) + " | ahead of P: "
        "PPO, NMPC, LQR | active terms |",
        "|---|---|---|---|" + "---|" * len(CONTROLLERS) + "---|---|",
    ]
    for preset in sorted({r["preset"] for r in results}):
        runs = [r for r in results if r["preset"] == preset]
        terms = ", ".join(str(r["terms"]) for r in runs)
        for key in ((case, window) for case in CASES for window in ("train", "extrapolation")):
            cells, values = [], {}
            for name in CONTROLLERS:
                values[name] = np.array([r["rewards"][name][key] for r in runs])
                cells.append(f"{values[name].mean():.4g} ± {values[name].std():.2g}")
            ahead = ", ".join(
                str(int((values[name] > values["p"]).sum())) for name in ("ppo", "nmpc", "lqr")
            )
            lines.append(
                f"| `{preset}` | {key[0]} | {key[1]} | {len(runs)} | "
                + " | ".join(cells)
                + f" | {ahead} | {terms} |"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="runs/conserved/burgers-*-k5-conserved/seed-*")
    parser.add_argument("--max-parallel", type=int, default=2)
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    directories = sorted(glob.glob(args.runs))
    if not directories:
        raise SystemExit(f"no run directories match {args.runs!r}")
    with ProcessPoolExecutor(args.max_parallel) as pool:
        results = list(pool.map(_benchmark, directories))
    lines = table(results)
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
