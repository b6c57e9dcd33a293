"""One warm output-error refit, decoding every state against the latent-space form (a benchmark).

Run: ``.venv/bin/python benchmarks/output_error_refit.py [--repeats 3]`` (about three minutes
on 2 cores; reads the leaderboard's ``seed-0`` runs, ``runs/leaderboard``, which
``symctl sweep benchmarks/leaderboard/sweep.toml --out runs/leaderboard`` makes).

For each default Dyna preset's run: the refit a Dyna loop makes after a collection, with the
presets' settings (100 iterations, windows of 20 every 10 steps, two Gauss-Newton state
steps; the FO presets hold the sensor mean) on the run's whole buffer, from its saved model.
Once as :func:`~symctl.surrogate.fit_output_error` computes it for a linear state
autoencoder (``_LinearOutputs``: one product of the distinct observations with the
effective decoder and encoder per iteration, the terms in the latent space) and once
decoding every state into the observation space through the two layers (``_Outputs``, the
form every autoencoder has), alternating, ``--repeats`` times each, on one thread and on
two. Prints the median wall times, their ratio, and how far the two refits' weights end
apart (largest difference of a tensor over its largest entry: the rounding of 100 Adam
steps).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

import symctl.surrogate.output_error as oe
from symctl.config import PRESETS
from symctl.data import TransitionBuffer
from symctl.surrogate.fit import STATE_STEPS
from symctl.surrogate.io import load_model

PRESET_NAMES = ("burgers-fo-k5", "burgers-po-k5", "burgers-fo-nu001-k5", "burgers-po-nu001-k5")
PRESET_NAMES += ("ns-k5",)
FORMS = {"latent": oe._LinearOutputs, "decoded": oe._Outputs}


def refit(run: Path, form: str) -> tuple[float, dict[str, torch.Tensor]]:
    """One warm refit of the run's saved model on its buffer: wall time and the weights."""
    config = PRESETS[run.parent.name].surrogate
    model = load_model(run / "surrogate")
    buffer = TransitionBuffer.load(run / "buffer.npz")
    settings = oe.OutputErrorFit(
        horizon=config.horizon,
        stride=config.horizon // 2,
        iterations=config.refit_epochs or 100,
        lr=config.lr,
        state_steps=STATE_STEPS,
        hold_mean=model.architecture.conserved_mean and "-fo-" in run.parent.name,
    )
    original = oe._LinearOutputs
    oe._LinearOutputs = FORMS[form]  # type: ignore[misc]
    try:
        tic = time.perf_counter()
        oe.fit_output_error(model, buffer, None, settings)
        return time.perf_counter() - tic, model.state_dict()
    finally:
        oe._LinearOutputs = original  # type: ignore[misc]


def main() -> None:
    options = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    options.add_argument("--runs", type=Path, default=Path("runs/leaderboard"))
    options.add_argument("--repeats", type=int, default=3)
    args = options.parse_args()
    print("| run | threads | decoded | latent | decoded / latent | weights apart |")
    print("|---|---|---|---|---|---|")
    for name in PRESET_NAMES:
        run = args.runs / name / "seed-0"
        for threads in (1, 2):
            torch.set_num_threads(threads)
            times: dict[str, list[float]] = {form: [] for form in FORMS}
            weights: dict[str, dict[str, torch.Tensor]] = {}
            for _ in range(args.repeats):
                for form in FORMS:
                    seconds, weights[form] = refit(run, form)
                    times[form].append(seconds)
            apart = max(
                float((weights["latent"][k] - v).abs().max() / v.abs().max().clamp_min(1e-30))
                for k, v in weights["decoded"].items()
            )
            decoded, latent = (statistics.median(times[f]) for f in ("decoded", "latent"))
            print(
                f"| `{name}` | {threads} | {decoded:.2f} s | {latent:.2f} s | "
                f"{decoded / latent:.1f} | {apart:.1e} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
