r"""The output-error ablation of the nu = 0.01 linear-identification presets, on ``dev``.

Compares, per case (Burgers nu = 0.01 FO and PO), the Dyna runs of
``benchmarks/ablations/{fo,po}-nu001-k5-output-error.toml`` with those of the preset they
modify (``burgers-{fo,po}-nu001-k5-conserved``), training seed by training seed (a seed draws
the same warm-up data in both). Every controller of each run's ``symctl benchmark`` (PPO, the
latent NMPC, LMPC and LQR behind the run's filter, zero, P) is scored on the five ``dev``
initial conditions; the table gives the mean over the training seeds of the per-step mean
reward, and the paired difference (output error minus instrumental) with a t interval over
the seeds. This is the tuning set: a claim needs the ``test`` set of the leaderboard.

The arms differ in more than the fit (:data:`DIFFERENCES`): the ablation's settings follow
from its fit, but the comparison is of the two configurations, not of the fit alone.


Make the runs (``OMP_NUM_THREADS=1``; about 5 minutes each on 2 cores)::

    symctl run benchmarks/ablations/fo-nu001-k5-output-error.toml \
        --out runs/oe/fo-nu001-k5-output-error/seed-0 --seed 0      # seeds 0-2, fo and po

then ``python benchmarks/output_error_dyna.py`` writes ``results/output-error-dyna.json``
and ``reports/output-error-dyna.md`` (``--from`` re-renders the Markdown from the JSON).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from symctl.artifacts import atomic_write_text
from symctl.results import read_result, write_result

FORMAT = ("symctl-output-error-dyna", 1)
CASES = {"fo": "burgers-fo-nu001-k5-conserved", "po": "burgers-po-nu001-k5-conserved"}
SEEDS = (0, 1, 2)
CONTROLLERS = ("ppo", "nmpc", "lmpc", "lqr", "zero", "p")
WINDOWS = ("train", "extrapolation")
SITUATIONS = ("nominal", "bell")
DIFFERENCES = (
    "the fit: output error (the linear autoencoders learned with it) against instrumental "
    "variables behind a fixed projection",
    "the library: linear (state_degree = 1) against cubic with every nonlinear row zero",
    "thresholding: at 0.01 at every refit, the mask frozen, against 0.15 once at the end",
    "refits: warm-started (100 iterations) against re-estimated from the whole buffer",
    "PPO: one more round of updates (8 x 4 against 7 x 4), on the final sparse model, with no "
    "more real steps",
    "the instrumental runs were trained before models with a conserved mean stopped "
    "centring on their data; the output-error runs after",
)


def run_figures(directory: Path) -> dict[str, Any]:
    """Per controller, situation and window the per-step mean; the fits' times and terms."""
    bench = json.loads((directory / "benchmark.json").read_text())
    metrics = json.loads((directory / "metrics.json").read_text())
    scores = {
        name: {
            situation: {
                w: bench["controllers"][name]["cases"][situation]["windows"][w]["per_step_mean"]
                for w in WINDOWS
            }
            for situation in SITUATIONS
        }
        for name in CONTROLLERS
    }
    fits = [f["wall_time_s"] for f in metrics["surrogate_fits"]]
    latent = json.loads((directory / "latent_model.json").read_text())
    active = int(np.count_nonzero(np.asarray(latent["coefficients"])))
    return {
        "run": str(directory),
        "scores": scores,
        "first_fit_s": fits[0],
        "median_refit_s": float(np.median(fits[1:])) if len(fits) > 1 else None,
        "train_wall_time_s": metrics["wall_time_s"],
        "active_terms": active,
    }


def paired(a: list[float], b: list[float]) -> dict[str, float]:
    """Mean of ``a - b`` and its 95 % t interval over the pairs."""
    d = np.asarray(a) - np.asarray(b)
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return {"mean": float(d.mean()), "low": float(d.mean() - half), "high": float(d.mean() + half)}


def measure(runs: Path, leaderboard: Path) -> dict[str, Any]:
    """Both arms of both cases, and their paired differences."""
    out: dict[str, Any] = {}
    for case, preset in CASES.items():
        arms = {
            "output-error": [
                run_figures(runs / f"{case}-nu001-k5-output-error" / f"seed-{s}") for s in SEEDS
            ],
            "instrumental": [run_figures(leaderboard / preset / f"seed-{s}") for s in SEEDS],
        }
        differences = {
            name: {
                situation: {
                    w: paired(
                        [r["scores"][name][situation][w] for r in arms["output-error"]],
                        [r["scores"][name][situation][w] for r in arms["instrumental"]],
                    )
                    for w in WINDOWS
                }
                for situation in SITUATIONS
            }
            for name in CONTROLLERS
        }
        out[case] = {"preset": preset, "arms": arms, "differences": differences}
    return out


def _mean(arm: list[dict[str, Any]], name: str, situation: str, w: str) -> float:
    return float(np.mean([r["scores"][name][situation][w] for r in arm]))


def markdown(data: dict[str, Any]) -> str:
    """The report, from the JSON alone."""
    prov = data["provenance"]
    lines = [
        f"<!-- generated by `{prov['command']}`; re-render with `python "
        "benchmarks/output_error_dyna.py --from results/output-error-dyna.json` -->",
        "",
        "# Output error against instrumental variables in the Dyna loop (nu = 0.01, dev)",
        "",
        "The runs of `benchmarks/ablations/{fo,po}-nu001-k5-output-error.toml` against those "
        "of the presets they modify, training seeds 0-2, every controller of each run's "
        "`symctl benchmark` on the five `dev` initial conditions (the tuning set; no claim "
        "on `test` is made here). Per-step mean reward, mean over the training seeds; "
        "difference: output error minus instrumental, paired by training seed (the same "
        "warm-up data), 95 % t interval over the three seeds. "
        "(`benchmarks/output_error_dyna.py`.) The arms differ in more than the fit:",
        "",
        *(f"- {d}" for d in data.get("differences", DIFFERENCES)),
        "",
    ]
    for case, entry in data["cases"].items():
        lines += [
            f"## {case.upper()}, nu = 0.01 (`{entry['preset']}` and its output-error ablation)",
            "",
            "| controller | situation | window | instrumental | output error | difference "
            "[95 % CI] |",
            "|---|---|---|---:|---:|---|",
        ]
        for name in CONTROLLERS:
            for situation in SITUATIONS:
                for w in WINDOWS:
                    iv = _mean(entry["arms"]["instrumental"], name, situation, w)
                    oe = _mean(entry["arms"]["output-error"], name, situation, w)
                    d = entry["differences"][name][situation][w]
                    lines.append(
                        f"| {name} | {situation} | {w} | {iv:.4g} | {oe:.4g} | "
                        f"{d['mean']:+.3g} [{d['low']:+.3g}, {d['high']:+.3g}] |"
                    )
        lines += [
            "",
            "| arm | seed | active terms | first fit (s) | median refit (s) | "
            "training wall time (s) |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for arm, runs in entry["arms"].items():
            for seed, r in zip(SEEDS, runs, strict=True):
                refit = "-" if r["median_refit_s"] is None else f"{r['median_refit_s']:.2f}"
                lines.append(
                    f"| {arm} | {seed} | {r['active_terms']} | {r['first_fit_s']:.2f} | "
                    f"{refit} | {r['train_wall_time_s']:.0f} |"
                )
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/oe"))
    parser.add_argument("--leaderboard", type=Path, default=Path("runs/leaderboard"))
    parser.add_argument("--json", type=Path, default=Path("results/output-error-dyna.json"))
    parser.add_argument("--markdown", type=Path, default=Path("reports/output-error-dyna.md"))
    parser.add_argument("--from", dest="source", type=Path, help="only re-render this JSON")
    args = parser.parse_args(argv)
    if args.source is None:
        argv_used = sys.argv[1:] if argv is None else list(argv)
        command = shlex.join(["python", "benchmarks/output_error_dyna.py", *argv_used])
        cases = measure(args.runs, args.leaderboard)
        write_result(args.json, FORMAT, {"cases": cases, "differences": list(DIFFERENCES)}, command)
    source = args.json if args.source is None else args.source
    atomic_write_text(args.markdown, markdown(read_result(source, FORMAT)))


if __name__ == "__main__":
    main()
