r"""Which ingredient of the ``burgers-fo-k5-projected`` preset does what (run on demand).

Run (three training seeds per variant, two at a time, one thread each; finished runs are
skipped, so it can be restarted)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py \\
        --out runs/ablation --markdown reports/projection-ablation.md

The variants are ``burgers-fo-k5-predictive`` and ``burgers-fo-k5-projected`` and the TOML
files in ``benchmarks/ablations/``, each one change away from one of the two presets. Every
point is what ``symctl train CONFIG --out OUT/NAME/seed-S --seed S`` writes; the table gives
the final ``train``-window per-step reward, mean ± std (ddof 0, as ``symctl aggregate``)
over the training seeds, and every seed's value.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from paper_experiments import run

from symctl.config import load_config

HERE = Path(__file__).parent
VARIANTS = [  # (config, what it changes)
    ("burgers-fo-k5-predictive", "the surrogate from least squares, gradient fit, raw observation"),
    (
        str(HERE / "ablations/fo-k5-predictive-noise.toml"),
        "… plus the sensor noise in the surrogate",
    ),
    ("burgers-fo-k5-projected", "the preset: instrumental model, projection, sensor noise"),
    (str(HERE / "ablations/fo-k5-projected-no-noise.toml"), "the preset without the sensor noise"),
    (
        str(HERE / "ablations/fo-k5-projected-raw-observation.toml"),
        "the preset with the policy on the raw observation",
    ),
    (
        str(HERE / "ablations/fo-k5-projected-gradient.toml"),
        "the preset with the paper's gradient fit (100 epochs, warm starts)",
    ),
]


def table(out: Path) -> list[str]:
    lines = [
        "| variant | what it changes | train-window reward per step | per seed |",
        "|---|---|---|---|",
    ]
    for config, change in VARIANTS:
        name = load_config(config).name
        runs = [json.loads(p.read_text()) for p in sorted((out / name).glob("seed-*/metrics.json"))]
        values = [r["final"]["windows"]["train"]["per_step_mean"] for r in runs if not r["fast"]]
        if not values:
            continue
        per_seed = ", ".join(f"{v:.1f}" for v in values)
        mean, std = np.mean(values), np.std(values)  # ddof 0, as symctl aggregate
        lines.append(f"| `{name}` | {change} | {mean:.1f} ± {std:.1f} | {per_seed} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ablation"))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--table-only", action="store_true")
    args = parser.parse_args()
    if not args.table_only:
        seeds = [int(s) for s in args.seeds.split(",")]
        run(args.out, [config for config, _ in VARIANTS], seeds, max_parallel=2)
    lines = table(args.out)
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
