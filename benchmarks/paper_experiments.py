"""The paper's experiments: train presets x seeds, then tabulate them (run on demand).

Run every point (finished run directories are skipped, so it can be restarted)::

    .venv/bin/python benchmarks/paper_experiments.py run --out runs/paper --seeds 0,1,2 \
        --presets burgers-fo-baseline,burgers-fo-k5,...

and write the report's table and figures from whatever has finished::

    .venv/bin/python benchmarks/paper_experiments.py table --out runs/paper \
        --markdown reports/paper-experiments-table.md
    .venv/bin/python benchmarks/paper_experiments.py figures --out runs/paper \
        --figures reports/figures

Each point is ``symctl train PRESET --out runs/paper/PRESET/seed-S --seed S`` (the same code
path); the table gives mean ± std over training seeds of the final per-step rewards.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from symctl.config import PRESETS

PAPER = {  # the paper's reported per-step rewards and real interactions (its protocol)
    "burgers-fo-baseline": ("-8.52 ± 3.47", 12000),
    "burgers-fo-k5": ("-17.24", 2400),
    "burgers-fo-k10": ("-17.22", 1200),
    "burgers-po-baseline": ("-85.42", 12000),
    "burgers-po-k5": ("-51.95", 2400),
    "burgers-po-k10": ("-82.52", 1200),
    "ns-baseline": ("-24.88", 97280),
    "ns-k5-lat8": ("-3.61", 19456),
    "ns-k5-lat4": ("-60.09", 19456),
}


def run(out: Path, presets: list[str], seeds: list[int]) -> None:
    for preset in presets:
        for seed in seeds:
            directory = out / preset / f"seed-{seed}"
            if (directory / "metrics.json").exists():
                continue
            command = [
                sys.executable,
                "-m",
                "symctl.cli",
                "train",
                preset,
                "--out",
                str(directory),
                "--seed",
                str(seed),
            ]
            print(" ".join(command), flush=True)
            subprocess.run(command, check=False)


def _stat(values: list[float]) -> str:
    if not values:
        return "—"
    return (
        f"{np.mean(values):.4g} ± {np.std(values):.2g}" if len(values) > 1 else f"{values[0]:.4g}"
    )


def table(out: Path) -> list[str]:
    lines = [
        "| preset | seeds | real steps | train (NS: episode) | extrapolation | bell train "
        "| bell extrapolation "
        "| diverged | wall time | paper (its protocol) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for preset in PRESETS:
        runs = [
            json.loads(p.read_text()) for p in sorted((out / preset).glob("seed-*/metrics.json"))
        ]
        runs = [r for r in runs if not r["fast"]]
        if not runs:
            continue
        windows = [r["final"]["windows"] for r in runs]
        names = list(windows[0])  # train, extrapolation (Burgers) or episode (NS)
        cells = [_stat([w[name]["per_step_mean"] for w in windows]) for name in names]
        cells += ["—"] * (2 - len(cells))
        bell = [r["final"].get("bell") for r in runs]
        bell_cells = [
            _stat([b["windows"][w]["per_step_mean"] for b in bell if b])
            for w in ("train", "extrapolation")
        ]
        paper, paper_steps = PAPER.get(preset, ("—", None))
        lines.append(
            f"| {preset} | {len(runs)} | {runs[0]['fom_interactions']} | "
            f"{cells[0]} | {cells[1]} | "
            f"{bell_cells[0]} | {bell_cells[1]} | {sum(r['final']['diverged'] for r in runs)} | "
            f"{_stat([r['wall_time_s'] for r in runs])} s | "
            f"{paper}{f' ({paper_steps})' if paper_steps else ''} |"
        )
    return lines


GROUPS = {
    "burgers-fo": ("burgers-fo-baseline", "burgers-fo-k5", "burgers-fo-k10"),
    "burgers-po": ("burgers-po-baseline", "burgers-po-k5", "burgers-po-k10"),
    "burgers-fo-nu001": ("burgers-fo-nu001-baseline", "burgers-fo-nu001-k5"),
    "burgers-po-nu001": ("burgers-po-nu001-baseline", "burgers-po-nu001-k5"),
    "ns": ("ns-baseline", "ns-k5-lat8", "ns-k5-lat4"),
}


def figures(out: Path, directory: Path) -> list[Path]:
    """Reward against real interactions per group of presets (mean ± std over seeds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for group, presets in GROUPS.items():
        fig, ax = plt.subplots(figsize=(6, 3.8))
        plotted = False
        for preset in presets:
            runs = [
                json.loads(p.read_text())
                for p in sorted((out / preset).glob("seed-*/metrics.json"))
            ]
            runs = [r for r in runs if not r["fast"]]
            if not runs:
                continue
            window = "episode" if group == "ns" else "train"
            length = min(len(r["curve"]) for r in runs)
            x = np.array([runs[0]["curve"][k]["fom_interactions"] for k in range(length)])
            y = np.array(
                [
                    [r["curve"][k]["windows"][window]["per_step_mean"] for k in range(length)]
                    for r in runs
                ]
            )
            ax.plot(x, y.mean(axis=0), marker=".", label=f"{preset} ({len(runs)} seeds)")
            ax.fill_between(
                x, y.mean(axis=0) - y.std(axis=0), y.mean(axis=0) + y.std(axis=0), alpha=0.2
            )
            plotted = True
        if not plotted:
            plt.close(fig)
            continue
        ax.set(
            xscale="log",
            xlabel="real env interactions",
            title=group,
            ylabel=f"{'episode' if group == 'ns' else 'train'}-window reward per step",
        )
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = directory / f"curve-{group}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "table", "figures"))
    parser.add_argument("--figures", type=Path, default=Path("reports/figures"))
    parser.add_argument("--out", type=Path, default=Path("runs/paper"))
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    if args.action == "run":
        run(args.out, args.presets.split(","), [int(s) for s in args.seeds.split(",")])
        return
    if args.action == "figures":
        print("\n".join(map(str, figures(args.out, args.figures))))
        return
    lines = table(args.out)
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
