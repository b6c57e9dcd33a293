r"""The default Dyna presets against the linear-identification ones they start from, on ``dev``.

Compares, per Burgers case (FO and PO at nu = 1 and nu = 0.01), the Dyna runs of the
output-error preset (``burgers-fo-k5``, ...; the surrogate fitted by
:func:`symctl.surrogate.fit_output_error`) with those of its ``-linear-id`` preset (the
instrumental-variable model behind a fixed projection), training seed by training seed (a
seed draws the same warm-up data in both). Every controller of each run's ``symctl
benchmark`` (PPO, the latent NMPC, LMPC and LQR behind the run's filter, zero, P) is scored on
the five ``dev`` initial conditions; the table gives the mean over the training seeds of the
per-step mean reward, and the paired difference (output error minus linear identification)
with a t interval over the seeds. This is the tuning set; the last table is the same
difference on the held-out ``test`` set, from the leaderboard's per-initial-condition values
(``--values``, :func:`on_test`).

The arms differ in more than the fit (:data:`DIFFERENCES`): the settings of the output-error
presets follow from their fit, but the comparison is of the two presets, not of the fit alone.

The runs are the leaderboard's (``benchmarks/leaderboard/sweep.toml``)::

    symctl sweep benchmarks/leaderboard/sweep.toml --out runs/leaderboard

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

FORMAT = ("symctl-output-error-dyna", 3)
CASES = ("burgers-fo-k5", "burgers-po-k5", "burgers-fo-nu001-k5", "burgers-po-nu001-k5")
ARMS = {"output-error": "", "linear-id": "-linear-id"}  # the preset's name, and its suffix
SEEDS = (0, 1, 2)
CONTROLLERS = ("ppo", "nmpc", "lmpc", "lqr", "zero", "p")
WINDOWS = ("train", "extrapolation")
SITUATIONS = ("nominal", "bell")
#: The leaderboard cases of each preset's runs (a run at nu = 0.01 also meets the bell case).
TEST_CASES = {
    "burgers-fo-k5": ("burgers-fo",),
    "burgers-po-k5": ("burgers-po",),
    "burgers-fo-nu001-k5": ("burgers-fo-nu001", "burgers-fo-bell"),
    "burgers-po-nu001-k5": ("burgers-po-nu001", "burgers-po-bell"),
    "ns-k5": ("ns",),
}
LEARNED = ("ppo", "nmpc", "lmpc", "lqr")
DIFFERENCES = (
    "the fit: output error (the linear autoencoders learned with it) against instrumental "
    "variables behind a fixed projection",
    "the library: linear (state_degree = 1) against cubic with every nonlinear row zero",
    "thresholding: at 0.01 at every refit, the mask frozen, against 0.15 once at the end",
    "refits: warm-started (100 iterations), the last one a fit of the whole buffer (1,500), "
    "against re-estimated from the whole buffer",
    "PPO: one more round of updates, on the final sparse model, with no more real steps",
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


def measure(runs: Path) -> dict[str, Any]:
    """Both arms of every case, and their paired differences."""
    out: dict[str, Any] = {}
    for preset in CASES:
        arms = {
            arm: [run_figures(runs / f"{preset}{suffix}" / f"seed-{s}") for s in SEEDS]
            for arm, suffix in ARMS.items()
        }
        differences = {
            name: {
                situation: {
                    w: paired(
                        [r["scores"][name][situation][w] for r in arms["output-error"]],
                        [r["scores"][name][situation][w] for r in arms["linear-id"]],
                    )
                    for w in WINDOWS
                }
                for situation in SITUATIONS
            }
            for name in CONTROLLERS
        }
        out[preset] = {"preset": preset, "arms": arms, "differences": differences}
    return out


def on_test(values_path: Path) -> dict[str, Any]:
    """Output error minus linear identification on the leaderboard's ``test`` values.

    Per preset, case, window and controller: the paired difference over training seeds x
    initial conditions (:func:`~symctl.pipeline.leaderboard.paired_from_values`). These
    comparisons are not among the leaderboard's declared families (no Holm correction).
    """
    from symctl.pipeline.leaderboard import paired_from_values, read_values

    values = read_values(values_path)
    out: dict[str, Any] = {}
    for preset, cases in TEST_CASES.items():
        for case in cases:
            windows = list(values["cases"][case][f"{preset}/ppo"])
            out.setdefault(preset, {})[case] = {
                w: {
                    name: _interval(
                        paired_from_values(
                            values, case, w, f"{preset}/{name}", f"{preset}-linear-id/{name}"
                        )
                    )
                    for name in LEARNED
                }
                for w in windows
            }
    return out


def _interval(stats_: Any) -> dict[str, float]:
    return {"mean": float(stats_.mean), "low": float(stats_.ci95[0]), "high": float(stats_.ci95[1])}


def _mean(arm: list[dict[str, Any]], name: str, situation: str, w: str) -> float:
    return float(np.mean([r["scores"][name][situation][w] for r in arm]))


def markdown(data: dict[str, Any]) -> str:
    """The report, from the JSON alone."""
    prov = data["provenance"]
    lines = [
        f"<!-- generated by `{prov['command']}`; re-render with `python "
        "benchmarks/output_error_dyna.py --from results/output-error-dyna.json` -->",
        "",
        "# Output error against linear identification in the Dyna loop (dev; test at the end)",
        "",
        "The runs of the output-error presets (`burgers-fo-k5`, ...) against those of their "
        "`-linear-id` presets, training seeds 0-2, every controller of each run's "
        "`symctl benchmark` on the five `dev` initial conditions (the tuning set; the last "
        "section is on `test`). Per-step mean reward, mean over the training seeds; "
        "difference: output error minus linear identification, paired by training seed (the same "
        "warm-up data), 95 % t interval over the three seeds. "
        "(`benchmarks/output_error_dyna.py`.) The arms differ in more than the fit:",
        "",
        *(f"- {d}" for d in data.get("differences", DIFFERENCES)),
        "",
    ]
    for case, entry in data["cases"].items():
        lines += [
            f"## `{case}` against `{case}-linear-id`",
            "",
            "| controller | situation | window | linear-id | output error | difference [95 % CI] |",
            "|---|---|---|---:|---:|---|",
        ]
        for name in CONTROLLERS:
            for situation in SITUATIONS:
                for w in WINDOWS:
                    iv = _mean(entry["arms"]["linear-id"], name, situation, w)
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
    test = data.get("test")
    if test:
        lines += [
            "## On `test` (the leaderboard's values)",
            "",
            "Output error minus linear identification, per controller, paired over training "
            "seeds x the held-out initial conditions of each leaderboard case (95 % CI; these "
            "comparisons are not among the leaderboard's declared Holm families).",
            "",
            *test_table(test),
            "",
        ]
    return "\n".join(lines)


def test_table(test: dict[str, Any]) -> list[str]:
    """The ``test`` differences (:func:`on_test`), one row per preset, case and window."""
    lines = [
        "| preset | case | window | " + " | ".join(LEARNED) + " |",
        "|---|---|---|" + "---|" * len(LEARNED),
    ]
    for preset, cases in test.items():
        for case, windows in cases.items():
            for w, per in windows.items():
                cells = " | ".join(
                    f"{per[n]['mean']:+.3g} [{per[n]['low']:+.3g}, {per[n]['high']:+.3g}]"
                    for n in LEARNED
                )
                lines.append(f"| `{preset}` | `{case}` | {w} | {cells} |")
    return lines


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/leaderboard"))
    parser.add_argument(
        "--values", type=Path, default=Path("results/leaderboard/values.json"), help="test"
    )
    parser.add_argument("--json", type=Path, default=Path("results/output-error-dyna.json"))
    parser.add_argument("--markdown", type=Path, default=Path("reports/output-error-dyna.md"))
    parser.add_argument("--from", dest="source", type=Path, help="only re-render this JSON")
    args = parser.parse_args(argv)
    if args.source is None:
        argv_used = sys.argv[1:] if argv is None else list(argv)
        command = shlex.join(["python", "benchmarks/output_error_dyna.py", *argv_used])
        data = {
            "cases": measure(args.runs),
            "differences": list(DIFFERENCES),
            "test": on_test(args.values),
        }
        write_result(args.json, FORMAT, data, command)
    source = args.json if args.source is None else args.source
    atomic_write_text(args.markdown, markdown(read_result(source, FORMAT)))


if __name__ == "__main__":
    main()
