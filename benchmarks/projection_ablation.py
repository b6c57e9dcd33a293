r"""Which ingredient of the projected and observed presets does what.

Run on demand (three training seeds per variant, two at a time, one thread each; finished
runs are skipped, so it can be restarted)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py \\
        --out runs/ablation --markdown reports/ablations/projection-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants observed \\
        --out runs/ablation --markdown reports/ablations/observer-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants po \\
        --out runs/ablation --markdown reports/ablations/po-observed-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants ns \\
        --out runs/ablation --markdown reports/ablations/ns-projected-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants critic \\
        --out runs/ablation --markdown reports/ablations/critic-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants exploration \\
        --out runs/ablation --markdown reports/ablations/exploration-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants conserved \\
        --out runs/conserved --seeds 0,1,2,3,4 --markdown reports/ablations/conserved-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants nu001 \\
        --out runs/conserved --seeds 0,1,2,3,4 --markdown reports/ablations/nu001-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants warmup \\
        --out runs/conserved --seeds 0,1,2,3,4 --markdown reports/ablations/warmup-ablation.md
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/projection_ablation.py --variants warmup \\
        --out runs/heldout --seeds 5,6,7,8,9 --markdown reports/ablations/warmup-heldout.md
    .venv/bin/python benchmarks/projection_ablation.py --variants warmup --table-only \\
        --out runs/conserved --pool runs/heldout --markdown reports/ablations/warmup-ten-seeds.md

The ``projected`` variants are ``burgers-fo-k5-predictive`` and ``burgers-fo-k5-projected``
and TOML files in ``benchmarks/ablations/``, each one change away from one of the two
presets; the ``observed`` variants are ``burgers-fo-k5-observed`` and the TOML files one
change away from it, and the ``po`` variants are ``burgers-po-k5-observed`` and those one
change away from it; the ``critic`` variants are what PPO's critic, its exploration and the
policy's output can be given on top of ``burgers-po-k5-observed`` (a smaller exploration
noise, the residual on P; the reward scaling and the privileged critic it also measured were
retired, their configurations with them: reports/ablations/critic-ablation.md), and the
``exploration`` variants carry the smaller exploration noise to the other cases; the
``conserved`` variants take the observations' mean as conserved (``conserved_mean``), the
autoencoder linear and PPO's epochs per update fewer, one at a time and together, on
``burgers-po-k5-observed``, on the other cases and on the residual presets; the ``nu001``
variants are one change each on ``burgers-fo-nu001-k5-conserved`` (latent dimensions,
samples per update, learning rate, exploration noise, the split of the real steps, the
residual on P), and the ``warmup`` variants split the same 2,400 real steps of every
conserved preset into a longer random warm-up and fewer collections, with the residual on P
at FO nu = 0.01 (run again on held-out training seeds); the ``ns`` variants are
``ns-k5-projected`` and the TOML files one change away from it. Every point is what ``symctl
train CONFIG --out OUT/NAME/seed-S --seed S`` writes; the table gives the final
``train``-window per-step reward, mean ± std (ddof 0, as ``symctl aggregate``) over the
training seeds, and every seed's value, and the same for the ``extrapolation`` window (NS:
its one 199-step ``episode`` window), and the surrogate episodes that diverged in each run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from paper_experiments import run

from symctl.config import load_config

HERE = Path(__file__).parent
VARIANTS = {  # (config, what it changes)
    "projected": [
        (
            str(HERE / "ablations/steps/burgers-fo-k5-predictive.toml"),
            "the surrogate from least squares, gradient fit, raw observation",
        ),
        (
            str(HERE / "ablations/fo-k5-predictive-noise.toml"),
            "… plus the sensor noise in the surrogate",
        ),
        (
            str(HERE / "ablations/steps/burgers-fo-k5-projected.toml"),
            "the preset: instrumental model, projection, sensor noise",
        ),
        (
            str(HERE / "ablations/fo-k5-projected-no-noise.toml"),
            "the preset without the sensor noise",
        ),
        (
            str(HERE / "ablations/fo-k5-projected-raw-observation.toml"),
            "the preset with the policy on the raw observation",
        ),
        (
            str(HERE / "ablations/fo-k5-projected-gradient.toml"),
            "the preset with the paper's gradient fit (100 epochs, warm starts)",
        ),
    ],
    "observed": [
        (
            str(HERE / "ablations/steps/burgers-fo-k5-observed.toml"),
            "the preset: Kalman filter, 1000 warm-up steps, PPO on 1024 samples at 1e-4",
        ),
        (
            str(HERE / "ablations/fo-k5-observed-no-observer.toml"),
            "the preset without the filter (the policy on the projection)",
        ),
        (
            str(HERE / "ablations/fo-k5-observed-warmup200.toml"),
            "the paper's split of the 2400 steps: 200 warm-up, 11 collections",
        ),
        (
            str(HERE / "ablations/fo-k5-observed-paper-ppo.toml"),
            "the paper's PPO updates: 256 samples at 3e-4",
        ),
        (str(HERE / "ablations/fo-k5-observed-s2048.toml"), "2048 samples at 3e-4"),
        (str(HERE / "ablations/fo-k5-observed-s2048-lr1e4.toml"), "2048 samples at 1e-4"),
        (str(HERE / "ablations/fo-k5-observed-s4096-lr1e4.toml"), "4096 samples at 1e-4"),
        (
            str(HERE / "ablations/fo-k5-observed-floor0001.toml"),
            "the filter's process noise from the residuals alone (floor 1e-3, not 0.03)",
        ),
    ],
    "po": [
        (
            str(HERE / "ablations/steps/burgers-po-k5-observed.toml"),
            "the preset: Kalman filter on 2 directions, 1000 warm-up steps, 1024 samples at 1e-4",
        ),
        (str(HERE / "ablations/po-k5-observed-s4096.toml"), "4096 samples at 1e-4"),
        (
            str(HERE / "ablations/po-k5-observed-lat4.toml"),
            "4 filter and latent dimensions (as at nu = 0.01), not 2",
        ),
        (
            str(HERE / "ablations/po-k5-observed-warmup1400.toml"),
            "1400 warm-up steps and 5 collections, not 1000 and 7",
        ),
    ],
    "critic": [
        (
            str(HERE / "ablations/steps/burgers-po-k5-observed.toml"),
            "the preset: the critic on the filter's estimate",
        ),
        (
            str(HERE / "ablations/steps/burgers-po-k5-residual.toml"),
            "the policy a residual on P (gain 5)",
        ),
        (
            str(HERE / "ablations/po-k5-observed-std02.toml"),
            "exploration with std 0.2 in physical units, not 1",
        ),
    ],
    "exploration": [  # the critic ablation's std 0.2 on the other cases (P: see the report)
        (
            str(HERE / "ablations/po-k5-observed-lat4-std02.toml"),
            "PO, 4 filter and latent dimensions, exploration std 0.2",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-observed-std02.toml"),
            "FO at nu = 0.01, exploration std 0.2",
        ),
    ],
    "conserved": [  # conserved_mean, the linear autoencoder and PPO's epochs, apart and together
        (
            str(HERE / "ablations/steps/burgers-po-k5-observed.toml"),
            "PO: the observed preset (30 PPO epochs per update)",
        ),
        (str(HERE / "ablations/po-k5-observed-identity.toml"), "PO: a linear autoencoder"),
        (
            str(HERE / "ablations/po-k5-observed-conserved.toml"),
            "PO: the mean conserved (sigmoid autoencoder)",
        ),
        (str(HERE / "ablations/po-k5-conserved-epochs30.toml"), "PO: both, with 30 PPO epochs"),
        (str(HERE / "ablations/po-k5-conserved-epochs10.toml"), "PO: both, with 10 PPO epochs"),
        (str(HERE / "ablations/po-k5-conserved-epochs3.toml"), "PO: both, with 3 PPO epochs"),
        ("burgers-po-k5-conserved", "PO: both, with 1 PPO epoch: the conserved preset"),
        (
            str(HERE / "ablations/po-k5-observed-epochs1.toml"),
            "PO: the observed preset with 1 PPO epoch",
        ),
        (
            str(HERE / "ablations/po-k5-conserved-epochs10-s4096.toml"),
            "PO: both, 10 epochs of 4096 samples",
        ),
        (
            str(HERE / "ablations/po-k5-conserved-epochs3-s4096.toml"),
            "PO: both, 3 epochs of 4096 samples",
        ),
        (
            str(HERE / "ablations/po-k5-conserved-std02.toml"),
            "PO: both, 30 epochs, exploring with std 0.2, not 1",
        ),
        (
            str(HERE / "ablations/po-k5-conserved-epochs10-std02.toml"),
            "PO: both, 10 epochs, exploring with std 0.2",
        ),
        (str(HERE / "ablations/fo-k5-conserved-epochs30.toml"), "FO: both, with 30 PPO epochs"),
        (str(HERE / "ablations/fo-k5-conserved-epochs3.toml"), "FO: both, with 3 PPO epochs"),
        ("burgers-fo-k5-conserved", "FO: the conserved preset (1 epoch)"),
        (
            str(HERE / "ablations/fo-k5-observed-epochs1.toml"),
            "FO: the observed preset with 1 PPO epoch",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-epochs30.toml"),
            "FO at nu = 0.01: both, with 30 PPO epochs",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-epochs3.toml"),
            "FO at nu = 0.01: both, with 3 PPO epochs",
        ),
        ("burgers-fo-nu001-k5-conserved", "FO at nu = 0.01: the conserved preset (1 epoch)"),
        (
            str(HERE / "ablations/fo-nu001-k5-observed-epochs1.toml"),
            "FO at nu = 0.01: the observed preset with 1 PPO epoch",
        ),
        (
            str(HERE / "ablations/po-nu001-k5-conserved-epochs30.toml"),
            "PO at nu = 0.01: both, with 30 PPO epochs",
        ),
        (
            str(HERE / "ablations/po-nu001-k5-conserved-epochs3.toml"),
            "PO at nu = 0.01: both, with 3 PPO epochs",
        ),
        ("burgers-po-nu001-k5-conserved", "PO at nu = 0.01: the conserved preset (1 epoch)"),
        (
            str(HERE / "ablations/po-nu001-k5-observed-epochs1.toml"),
            "PO at nu = 0.01: the observed preset with 1 PPO epoch",
        ),
        (
            str(HERE / "ablations/fo-k5-residual-conserved-identity.toml"),
            "FO: the residual preset with both (30 epochs)",
        ),
        (
            str(HERE / "ablations/po-k5-residual-conserved-identity.toml"),
            "PO: the residual preset with both (30 epochs)",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-residual-conserved-identity.toml"),
            "FO at nu = 0.01: the residual preset with both (30 epochs)",
        ),
        (
            str(HERE / "ablations/po-nu001-k5-residual-conserved-identity.toml"),
            "PO at nu = 0.01: the residual preset with both (30 epochs)",
        ),
    ],
    "nu001": [  # one change at a time on the conserved preset of FO at nu = 0.01
        ("burgers-fo-nu001-k5-conserved", "the conserved preset: 4 + 4 latent, 1 epoch"),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-lat2.toml"),
            "2 + 2 latent dimensions and filter directions (those of nu = 1)",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-lat8.toml"),
            "8 + 4 latent dimensions, 8 filter directions",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-s4096.toml"),
            "4096 surrogate samples per PPO update, not 1024",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-lr3e4.toml"),
            "the paper's learning rate 3e-4, not 1e-4",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-std02.toml"),
            "exploring with std 0.2, not 1",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-warmup1400.toml"),
            "1400 warm-up steps and 5 collections, not 1000 and 7",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-residual-conserved-epochs1.toml"),
            "the policy a residual on P (gain 5)",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-residual-conserved-warmup1400.toml"),
            "the residual on P and 1400 warm-up steps",
        ),
    ],
    "warmup": [  # the split of the 2400 real steps between warm-up and collections
        *(
            entry
            for case, label in (
                ("fo", "FO"),
                ("po", "PO"),
                ("fo-nu001", "FO at nu = 0.01"),
                ("po-nu001", "PO at nu = 0.01"),
            )
            for entry in (
                (f"burgers-{case}-k5-conserved", f"{label}: the conserved preset (1000 + 7 x 200)"),
                (
                    str(HERE / f"ablations/{case}-k5-conserved-warmup1400.toml"),
                    f"{label}: 1400 warm-up steps and 5 collections",
                ),
            )
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-conserved-warmup1800.toml"),
            "FO at nu = 0.01: 1800 warm-up steps and 3 collections",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-residual-conserved-epochs1.toml"),
            "FO at nu = 0.01: the residual on P (gain 5)",
        ),
        (
            str(HERE / "ablations/fo-nu001-k5-residual-conserved-warmup1400.toml"),
            "FO at nu = 0.01: the residual on P and 1400 warm-up steps",
        ),
    ],
    "ns": [
        (
            "ns-k5-projected",
            "the preset: instrumental model, projection onto 6 directions, 1024 samples at 1e-4",
        ),
        (
            str(HERE / "ablations/ns-k5-projected-paper-ppo.toml"),
            "the paper's PPO updates: 128 samples at 3e-4",
        ),
        (str(HERE / "ablations/ns-k5-projected-s2048.toml"), "2048 samples at 1e-4"),
        (
            str(HERE / "ablations/ns-k5-projected-lat4.toml"),
            "the paper's 4-dim latent space (3 + 1), projection onto 3 directions",
        ),
        (
            str(HERE / "ablations/ns-k5-projected-raw-observation.toml"),
            "the policy on the raw 882-value observation",
        ),
        (
            str(HERE / "ablations/ns-k5-projected-gradient.toml"),
            "the paper's gradient fit of the surrogate (100 epochs, warm starts)",
        ),
    ],
}


def _cells(runs: list[dict], window: str, digits: int) -> tuple[str, str]:
    values = [r["final"]["windows"][window]["per_step_mean"] for r in runs]
    mean, std = np.mean(values), np.std(values)  # ddof 0, as symctl aggregate
    return f"{mean:.{digits}f} ± {std:.{digits}f}", ", ".join(f"{v:.{digits}f}" for v in values)


def table(outs: list[Path], variants: str) -> list[str]:
    """The table of ``variants``, each row over the finished runs in every one of ``outs``."""
    ns = variants == "ns"  # NS has one 199-step window, and rewards per step of order 0.05
    windows, digits = (("episode",), 4) if ns else (("train", "extrapolation"), 1)
    names = {"train": "train-window reward per step", "episode": "episode reward per step"}
    header = " | ".join(f"{names.get(w, w)} | per seed" for w in windows)
    lines = [
        f"| variant | what it changes | {header} | surrogate divergences |",
        "|---|---|" + "---|---|" * len(windows) + "---|",
    ]
    for config, change in VARIANTS[variants]:
        name = load_config(config).name
        paths = [p for out in outs for p in sorted((out / name).glob("seed-*/metrics.json"))]
        runs = [json.loads(p.read_text()) for p in paths]
        runs = [r for r in runs if not r["fast"]]
        if not runs:
            continue
        cells = [c for w in windows for c in _cells(runs, w, digits)]
        diverged = ", ".join(str(sum(r["faults"]["surrogate_divergences"])) for r in runs)
        lines.append(f"| `{name}` | {change} | " + " | ".join(cells) + f" | {diverged} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ablation"))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--variants", choices=sorted(VARIANTS), default="projected")
    parser.add_argument("--table-only", action="store_true")
    parser.add_argument(
        "--pool", default="", help="comma-separated further run directories the table pools"
    )
    args = parser.parse_args()
    if not args.table_only:
        seeds = [int(s) for s in args.seeds.split(",")]
        run(args.out, [config for config, _ in VARIANTS[args.variants]], seeds, max_parallel=2)
    pooled = [Path(d) for d in args.pool.split(",") if d]
    lines = table([args.out, *pooled], args.variants)
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
