"""Is the fresh last refit still needed? The output-error presets against their warm-last ablation.

Run after the leaderboard's sweep and the ablation's (a few minutes on one core)::

    symctl sweep benchmarks/ablations/sweeps/warm-last-refit.toml --out runs/warm-last-refit
    python benchmarks/warm_last_refit.py [--markdown FILE]

``fresh_last_refit = true`` (every Burgers output-error preset) makes the Dyna loop's refit
after its last collection a fit of the whole buffer from the instrumental start, because a
chain of short warm refits drifted; since every output-error fit starts with the
Gauss-Newton state steps, ``benchmarks/refit_drift.py --state-steps 2`` finds no drift. Per
preset and training seed, the run of the leaderboard's sweep (fresh last refit) and the run
of ``benchmarks/ablations/*-warm-last-refit.toml`` (every refit warm-started), compared as
in ``benchmarks/ablation_pairs.py``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ablation_pairs import emit, pair_table

PRESETS = ("burgers-fo-k5", "burgers-po-k5", "burgers-fo-nu001-k5", "burgers-po-nu001-k5")


def ablation(preset: str) -> str:
    """The ablation config's name of ``preset``: ``burgers-fo-k5`` -> ``fo-k5-warm-last-refit``."""
    return f"{preset.removeprefix('burgers-')}-warm-last-refit"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fresh", default="runs/leaderboard", help="the presets' runs")
    parser.add_argument("--warm", default="runs/warm-last-refit", help="the ablation's runs")
    parser.add_argument("--markdown", help="also write the tables to this file")
    args = parser.parse_args()
    labels = ("fresh last refit", "warm last refit")
    tables = (
        pair_table(Path(args.fresh) / p, Path(args.warm) / ablation(p), labels) for p in PRESETS
    )
    emit(tables, args.markdown)


if __name__ == "__main__":
    main()
