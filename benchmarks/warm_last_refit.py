"""Is the fresh last refit still needed? The output-error presets against their warm-last ablation.

Run after the leaderboard's sweep and the ablation's (a few minutes on one core)::

    symctl sweep benchmarks/ablations/sweeps/warm-last-refit.toml --out runs/warm-last-refit
    python benchmarks/warm_last_refit.py [--markdown FILE]

``fresh_last_refit = true`` (every Burgers output-error preset) makes the Dyna loop's refit
after its last collection a fit of the whole buffer from the instrumental start, because a
chain of short warm refits drifted; since every output-error fit starts with the
Gauss-Newton state steps, ``benchmarks/refit_drift.py --state-steps 2`` finds no drift. Per
preset and training seed, the run of the leaderboard's sweep (fresh last refit) and the run
of ``benchmarks/ablations/*-warm-last-refit.toml`` (every refit warm-started), compared on:

- the deployed sparse model's 20-step error on ``benchmarks/model_quality.py``'s held-out
  trajectories (16 per action family, mean over the three), started from one noisy
  observation and from the run's Kalman estimate;
- its active terms;
- the run's own benchmark on the five ``dev`` initial conditions, train window, per-step
  reward of the NMPC and of the PPO policy (the LMPC scores what the NMPC does: the models
  are linear);
- the wall time of the last refit (the fits ran in two different sweeps, on a shared
  machine: an indication, not a benchmark).
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import model_quality as mq
import numpy as np

PRESETS = ("burgers-fo-k5", "burgers-po-k5", "burgers-fo-nu001-k5", "burgers-po-nu001-k5")
SEEDS = (0, 1, 2)
METRICS = (
    ("20-step error, noisy start", "noisy", 3),
    ("20-step error, Kalman start", "kalman", 3),
    ("active terms", "active", 0),
    ("NMPC on dev, train window", "nmpc", 3),
    ("PPO on dev, train window", "ppo", 3),
    ("last refit, s", "last_fit_s", 1),
)


def ablation(preset: str) -> str:
    """The ablation config's name of ``preset``: ``burgers-fo-k5`` -> ``fo-k5-warm-last-refit``."""
    return f"{preset.removeprefix('burgers-')}-warm-last-refit"


def held_out(directory: Path) -> dict[str, mq.Trajectories]:
    """The held-out trajectories of the case of the run in ``directory``, 16 per family."""
    case = mq.load_case(directory.name, directory)
    return {family: mq.simulate(case, family, 16) for family in mq.FAMILIES}


def measure(directory: Path, data: dict[str, mq.Trajectories]) -> dict[str, float]:
    """One run's figures on the held-out trajectories ``data``."""
    case = mq.load_case(directory.name, directory)
    model = mq.TorchModel(copy.deepcopy(case.deployed))
    noisy = [mq.horizon_errors(model, d.noisy, d)["20"] for d in data.values()]
    kalman = [np.nan]
    if case.observer is not None:
        kalman = [
            mq.horizon_errors(model, mq.kalman_reconstruction(case.observer, d), d)["20"]
            for d in data.values()
        ]
    metrics = json.loads((directory / "metrics.json").read_text())
    benchmark = json.loads((directory / "benchmark.json").read_text())["controllers"]
    active = metrics["threshold"]["active_terms"]

    def train_window(name: str) -> float:
        return benchmark[name]["cases"]["nominal"]["windows"]["train"]["per_step_mean"]

    return {
        "noisy": float(np.mean(noisy)),
        "kalman": float(np.mean(kalman)),
        "active": float(active[-1] if isinstance(active, list) else active),
        "nmpc": train_window("nmpc"),
        "ppo": train_window("ppo"),
        "last_fit_s": metrics["surrogate_fits"][-1]["wall_time_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fresh", default="runs/leaderboard", help="the presets' runs")
    parser.add_argument("--warm", default="runs/warm-last-refit", help="the ablation's runs")
    parser.add_argument("--markdown", help="also write the tables to this file")
    args = parser.parse_args()
    lines = []
    for preset in PRESETS:
        rows: dict[str, list[dict[str, float]]] = {"fresh": [], "warm": []}
        data = held_out(Path(args.fresh) / preset / f"seed-{SEEDS[0]}")
        for seed in SEEDS:
            for label, root, name in (
                ("fresh", args.fresh, preset),
                ("warm", args.warm, ablation(preset)),
            ):
                rows[label].append(measure(Path(root) / name / f"seed-{seed}", data))
        lines += [
            f"### `{preset}` against `{ablation(preset)}`",
            "",
            "| measure | fresh last refit, mean | warm last refit, mean | warm - fresh by seed |",
            "|---|---|---|---|",
        ]
        for title, key, digits in METRICS:
            fresh = np.array([r[key] for r in rows["fresh"]])
            warm = np.array([r[key] for r in rows["warm"]])
            per_seed = ", ".join(f"{d:+.{digits}f}" for d in warm - fresh)
            lines.append(
                f"| {title} | {fresh.mean():.{digits}f} | {warm.mean():.{digits}f} | {per_seed} |"
            )
        lines.append("")
        print("\n".join(lines[-len(METRICS) - 5 :]), flush=True)
    if args.markdown:
        Path(args.markdown).write_text("\n".join(lines))


if __name__ == "__main__":
    main()
