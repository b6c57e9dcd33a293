r"""A preset's runs against an ablation's runs of the same training seeds, side by side.

Run after the leaderboard's sweep and the ablation's (a few minutes on one core), for example::

    symctl sweep benchmarks/ablations/sweeps/nu001-lat8.toml --out runs/nu001-lat8
    python benchmarks/ablation_pairs.py \
        runs/leaderboard/burgers-fo-nu001-k5=runs/nu001-lat8/fo-nu001-k5-lat8 [--markdown FILE]

Per pair ``PRESET_RUNS=ABLATION_RUNS`` (directories holding ``seed-0`` ... ``seed-2``) and
training seed, the two runs compared on:

- the deployed sparse model's 20-step error on ``benchmarks/model_quality.py``'s held-out
  trajectories of the case (16 per action family, mean over the three), started from one
  noisy observation and from the run's Kalman estimate;
- its active terms;
- the run's own benchmark on the five ``dev`` initial conditions, train window, per-step
  reward of the NMPC and of the PPO policy (the LMPC scores what the NMPC does where the
  models are linear); with ``--bell`` also the LMPC's, and the three on the bell case;
- the wall time of the last refit (the runs come from two sweeps on a shared machine: an
  indication, not a benchmark).
"""

from __future__ import annotations

import argparse
import copy
import json
from collections.abc import Iterable
from pathlib import Path

import model_quality as mq
import numpy as np

SEEDS = (0, 1, 2)
METRICS = (
    ("20-step error, noisy start", "noisy", 3),
    ("20-step error, Kalman start", "kalman", 3),
    ("active terms", "active", 0),
    ("NMPC on dev, train window", "nmpc", 3),
    ("PPO on dev, train window", "ppo", 3),
    ("last refit, s", "last_fit_s", 1),
)
BELL_METRICS = (
    ("LMPC on dev, train window", "lmpc", 3),
    ("NMPC on dev, bell train window", "nmpc_bell", 1),
    ("LMPC on dev, bell train window", "lmpc_bell", 1),
    ("PPO on dev, bell train window", "ppo_bell", 1),
)


def held_out(directory: Path) -> dict[str, mq.Trajectories]:
    """The held-out trajectories of the case of the run in ``directory``, 16 per family."""
    case = mq.load_case(directory.name, directory)
    return {family: mq.simulate(case, family, 16) for family in mq.FAMILIES}


def measure(
    directory: Path, data: dict[str, mq.Trajectories], bell: bool = False
) -> dict[str, float]:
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

    def train_window(name: str, case: str = "nominal") -> float:
        return benchmark[name]["cases"][case]["windows"]["train"]["per_step_mean"]

    return {
        "noisy": float(np.mean(noisy)),
        "kalman": float(np.mean(kalman)),
        "active": float(active[-1] if isinstance(active, list) else active),
        "nmpc": train_window("nmpc"),
        "ppo": train_window("ppo"),
        "lmpc": train_window("lmpc"),
        **{f"{c}_bell": train_window(c, "bell") for c in ("nmpc", "lmpc", "ppo") if bell},
        "last_fit_s": metrics["surrogate_fits"][-1]["wall_time_s"],
    }


def pair_table(
    base: Path, ablation: Path, labels: tuple[str, str], bell: bool = False
) -> list[str]:
    """The Markdown table of one pair: means and the per-seed differences.

    With ``bell`` also the LMPC's train window and the learned controllers' on the bell case.
    """
    data = held_out(base / f"seed-{SEEDS[0]}")
    rows = [
        [measure(root / f"seed-{seed}", data, bell) for seed in SEEDS] for root in (base, ablation)
    ]
    lines = [
        f"### `{base.name}` against `{ablation.name}`",
        "",
        f"| measure | {labels[0]}, mean | {labels[1]}, mean | {labels[1]} - {labels[0]} by seed |",
        "|---|---|---|---|",
    ]
    for title, key, digits in METRICS + (BELL_METRICS if bell else ()):
        first, second = (np.array([r[key] for r in runs]) for runs in rows)
        per_seed = ", ".join(f"{d:+.{digits}f}" for d in second - first)
        lines.append(
            f"| {title} | {first.mean():.{digits}f} | {second.mean():.{digits}f} | {per_seed} |"
        )
    return [*lines, ""]


def emit(tables: Iterable[list[str]], markdown: str | None) -> None:
    """Print each table as it comes and, with ``markdown``, write them all to that file."""
    lines = []
    for table in tables:
        print("\n".join(table), flush=True)
        lines += table
    if markdown:
        Path(markdown).write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pairs", nargs="+", metavar="PRESET_RUNS=ABLATION_RUNS")
    parser.add_argument("--labels", nargs=2, default=("preset", "ablation"))
    parser.add_argument("--markdown", help="also write the tables to this file")
    parser.add_argument(
        "--bell", action="store_true", help="also the LMPC and the bell case's train window"
    )
    args = parser.parse_args()
    pairs = []
    for pair in args.pairs:
        base, sep, ablation = pair.partition("=")
        if not sep:
            raise SystemExit(f"expected PRESET_RUNS=ABLATION_RUNS, got {pair!r}")
        pairs.append((Path(base), Path(ablation)))
    labels = (args.labels[0], args.labels[1])
    tables = (pair_table(base, ablation, labels, args.bell) for base, ablation in pairs)
    emit(tables, args.markdown)


if __name__ == "__main__":
    main()
