"""The paper's experiments: train presets x seeds, then tabulate them (run on demand).

Run every point (a sweep, :func:`symctl.sweep.run_sweep`: finished run directories are
skipped, so it can be restarted; ``--max-parallel N`` runs N at once, one thread each)::

    .venv/bin/python benchmarks/paper_experiments.py run --out runs/paper --seeds 0,1,2 \
        --presets burgers-fo-baseline,burgers-fo-k5-paper,...

and write the report's table and figures from whatever has finished::

    .venv/bin/python benchmarks/paper_experiments.py table --out runs/paper \
        --markdown reports/ablations/paper-experiments-table.md
    .venv/bin/python benchmarks/paper_experiments.py figures --out runs/paper \
        --figures reports/figures

Each point is what ``symctl train PRESET --out runs/paper/PRESET/seed-S --seed S`` writes
(the same code path); the table gives mean ± std over training seeds of the final per-step
rewards (:func:`symctl.sweep.aggregate`, the columns of ``symctl aggregate``'s tables).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from symctl.config import PAPER_RESULTS, PRESETS, TrainConfig, load_config
from symctl.sweep import RESULT_COLUMNS, PointResult, SweepSpec, aggregate, result_cells, run_sweep

PAPER = {  # the paper's reported per-step rewards and real interactions (its protocol)
    preset: (f"{mean:.2f}" + (f" ± {std:.2f}" if std is not None else ""), steps)
    for preset, (mean, std, steps) in PAPER_RESULTS.items()
}


#: The ablation steps that led to the linear-identification presets: TOML files, not presets.
STEPS = Path(__file__).resolve().parent / "ablations" / "steps"


def entry(name: str) -> str:
    """A preset's name as the sweep takes it: the name, or an ablation step's TOML file."""
    return name if name in PRESETS else str(STEPS / f"{name}.toml")


def config_of(name: str) -> TrainConfig:
    """The config of a preset or of an ablation step."""
    return load_config(entry(name))


def run(out: Path, presets: list[str], seeds: list[int], max_parallel: int = 1) -> None:
    # out/NAME/seed-S (a step's runs are named after its file, which is its old name)
    spec = SweepSpec(presets=[entry(p) for p in presets], seeds=seeds, pipeline=False)

    def show(result: PointResult, done: int, total: int) -> None:
        cost = f" ({result.cpu_s:.0f} CPU s)" if result.cpu_s else ""
        print(f"[{done}/{total}] {result.name} {result.status}{cost}", flush=True)

    result = run_sweep(spec, out, max_parallel=max_parallel, progress=show)
    for failed in result.failed:
        print(f"{failed.name}: {failed.error}", file=sys.stderr)


def table(out: Path) -> list[str]:
    groups = aggregate(out, fast=False)["groups"]  # mean ± std over the training seeds
    lines = [
        "| preset | " + " | ".join(RESULT_COLUMNS) + " | paper (its protocol) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    steps = sorted(p.stem for p in STEPS.glob("*.toml"))
    for preset in [*PRESETS, *steps]:
        if preset not in groups:
            continue
        paper, paper_steps = PAPER.get(preset, ("—", None))
        cells = [preset, *result_cells(groups[preset])]
        lines.append(
            "| " + " | ".join(cells) + f" | {paper}{f' ({paper_steps})' if paper_steps else ''} |"
        )
    return lines


def baselines_table() -> list[str]:
    """The classical baselines on the evaluation cases of the presets (same seeds and ICs)."""
    from symctl.controllers import BASELINES, make_baseline
    from symctl.evaluation import evaluate, evaluation_task

    lines = [
        "| case | controller | train (NS: episode) | extrapolation |",
        "|---|---|---|---|",
    ]
    seen = set()
    for config in PRESETS.values():
        overrides = {k: v for k, v in config.env_overrides.items() if k != "episode_steps"}
        cases = [config.eval_case]
        if config.env.startswith("burgers"):
            cases.append(f"{config.eval_case}-bell")
        for case in cases:
            key = (case, tuple(sorted(overrides.items())))
            if key in seen:
                continue
            seen.add(key)
            task = evaluation_task(case, **overrides)
            label = case + "".join(f", {k} = {v}" for k, v in overrides.items())
            for name in BASELINES["ns" if case == "ns" else "burgers"]:
                result = evaluate(make_baseline(name, task), case, task=task)
                cells = [
                    f"{w.per_step_mean:.4g} ± {w.per_step_std:.2g}" for w in result.windows.values()
                ]
                cells += ["—"] * (2 - len(cells))
                lines.append(f"| {label} | {name} | {cells[0]} | {cells[1]} |")
    return lines


GROUPS = {
    "burgers-fo": ("burgers-fo-baseline", "burgers-fo-k5-paper", "burgers-fo-k10-paper"),
    "burgers-po": ("burgers-po-baseline", "burgers-po-k5-paper", "burgers-po-k10-paper"),
    "burgers-fo-nu001": ("burgers-fo-nu001-baseline", "burgers-fo-nu001-k5-paper"),
    "burgers-po-nu001": ("burgers-po-nu001-baseline", "burgers-po-nu001-k5-paper"),
    "ns": ("ns-baseline", "ns-k5-lat8-paper", "ns-k5-lat4-paper"),
    **{  # beyond the paper: the policy on the persistent projection, and behind a filter
        f"{env}-projected": (
            f"{env}-baseline-projected",
            f"{env}-k5-projected",
            f"{env}-k5-observed",
        )
        for env in ("burgers-fo", "burgers-po", "burgers-fo-nu001", "burgers-po-nu001")
    },
    "ns-projected": ("ns-baseline-projected", "ns-k5-linear-id", "ns-baseline"),
    **{  # the policy a residual on the P controller
        f"{env}-residual": (f"{env}-baseline-residual", f"{env}-k5-residual")
        for env in ("burgers-fo", "burgers-po", "burgers-fo-nu001", "burgers-po-nu001")
    },
    **{  # the observed presets without and with the mean conserved
        f"{env}-conserved": (f"{env}-k5-observed", f"{env}-k5-linear-id")
        for env in ("burgers-fo", "burgers-po", "burgers-fo-nu001", "burgers-po-nu001")
    },
}


def _finished(directory: Path) -> list[dict]:
    """The metrics of the full-budget runs in ``directory/seed-*``."""
    runs = [json.loads(p.read_text()) for p in sorted(directory.glob("seed-*/metrics.json"))]
    return [run for run in runs if not run["fast"]]


def figures(out: Path, directory: Path) -> list[Path]:
    """Reward against real interactions per group of presets.

    The median over training seeds (thick), every seed (thin), and the classical baselines
    on the same case (dashed). A group is drawn only when every one of its presets has
    finished runs in ``out``, so a figure never mixes, or loses, another directory's runs.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from symctl.controllers import BASELINES, make_baseline
    from symctl.evaluation import evaluate, evaluation_task

    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for group, presets in GROUPS.items():
        finished = {preset: _finished(out / preset) for preset in presets}
        if not all(finished.values()):  # a group is drawn whole (from one --out) or not at all
            continue
        fig, ax = plt.subplots(figsize=(6.4, 4))
        ns = group.startswith("ns")
        window = "episode" if ns else "train"
        for color, (preset, runs) in zip(("C0", "C1", "C2"), finished.items(), strict=False):
            length = min(len(r["curve"]) for r in runs)
            x = np.array([runs[0]["curve"][k]["fom_interactions"] for k in range(length)])
            y = np.array(
                [
                    [r["curve"][k]["windows"][window]["per_step_mean"] for k in range(length)]
                    for r in runs
                ]
            )
            for row in y:
                ax.plot(x, row, color=color, lw=0.6, alpha=0.5)
            ax.plot(
                x,
                np.median(y, axis=0),
                color=color,
                lw=2,
                marker=".",
                label=f"{preset} (median of {len(runs)})",
            )
        config = config_of(presets[0])
        overrides = {k: v for k, v in config.env_overrides.items() if k != "episode_steps"}
        task = evaluation_task(config.eval_case, **overrides)
        for style, name in zip(
            (":", "--", "-."), BASELINES["ns" if ns else "burgers"], strict=False
        ):
            result = evaluate(make_baseline(name, task), config.eval_case, task=task)
            ax.axhline(
                result.windows[window].per_step_mean,
                color="k",
                ls=style,
                lw=1,
                label=f"{name} control",
            )
        ax.set(
            xscale="log",
            xlabel="real env interactions (training)",
            title=group,
            ylabel=f"{window}-window reward per step",
        )
        ax.set_yscale("symlog", linthresh=0.01 if ns else 1.0)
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
    parser.add_argument("--max-parallel", type=int, default=1, help="points at once (run)")
    args = parser.parse_args()
    if args.action == "run":
        seeds = [int(s) for s in args.seeds.split(",")]
        run(args.out, args.presets.split(","), seeds, args.max_parallel)
        return
    if args.action == "figures":
        print("\n".join(map(str, figures(args.out, args.figures))))
        return
    lines = [*table(args.out), "", *baselines_table()]
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
