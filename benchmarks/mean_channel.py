"""Holding a conserved mean's coordinate in the output-error fit, measured (a benchmark).

Run on the leaderboard's runs of the Burgers output-error presets (a few minutes on one
core)::

    python benchmarks/mean_channel.py [RUN ...]

On each run's buffer, one output-error fit from the instrumental start (the settings of a
fresh fit of the presets: 1,500 iterations at lr 1e-3, horizon 20, two state steps), twice:
with the conserved coordinate held (``OutputErrorFit.hold_mean``, what the FO presets' fits
do, where the sensors see every grid point) and without (the PO presets' fits, and every
fit before). Each model is scored
as in ``benchmarks/model_quality.py``: the 20-step error on its held-out trajectories (16
per action family: random / smooth / closed-loop) from the noise-free observation, from one
noisy observation and from the run's Kalman estimate; and the conserved coordinate itself:
the spread across the sensors of the field its unit step decodes to (std over mean; 0 is a
uniform field) and how far a uniform field moves the other coordinates (relative to the
first). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import copy

import model_quality as mq
import numpy as np
import torch

from symctl.surrogate import AESINDyC, OutputErrorFit, fit_output_error

RUNS = tuple(
    f"runs/leaderboard/{preset}/seed-0"
    for preset in ("burgers-fo-k5", "burgers-po-k5", "burgers-fo-nu001-k5", "burgers-po-nu001-k5")
)
HELD = OutputErrorFit(iterations=1500, lr=1e-3, state_steps=2, hold_mean=True)
FREE = OutputErrorFit(iterations=1500, lr=1e-3, state_steps=2)


def coordinate(model: AESINDyC) -> tuple[float, float]:
    """Spread of the first coordinate's decoded field, and a uniform field's leak."""
    m = copy.deepcopy(model).double()
    n, k = m.architecture.n_obs, m.architecture.n_latent_state
    with torch.no_grad():
        zero = m.decode(torch.zeros(1, k, dtype=torch.float64))[0]
        column = (m.decode(torch.eye(k, dtype=torch.float64)[:1])[0] - zero).numpy()
        uniform = (m.encode(torch.ones(1, n, dtype=torch.float64)) - m.encode(0 * zero[None]))[0]
    leak = float(np.abs(uniform[1:].numpy()).max() / abs(float(uniform[0])))
    return float(column.std() / abs(column.mean())), leak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="*", default=list(RUNS))
    args = parser.parse_args()
    print("| run | fit | noise-free start | noisy start | Kalman start | spread | leak |")
    print("|---|---|---|---|---|---|---|")
    for run in args.runs:
        case = mq.load_case(run, run)
        data = {family: mq.simulate(case, family, 16) for family in mq.FAMILIES}
        start = mq.instrumental_start(case, degree=1)
        for label, settings in (("held", HELD), ("free", FREE)):
            model = copy.deepcopy(start)
            fit_output_error(model, case.buffer, settings=settings)
            predictor = mq.TorchModel(copy.deepcopy(model))
            cells = []
            for name in ("clean", "noisy", "kalman"):
                errors = []
                for d in data.values():
                    if name == "kalman" and case.observer is None:
                        continue
                    first = {"clean": d.clean, "noisy": d.noisy}.get(name)
                    if first is None:
                        first = mq.kalman_reconstruction(case.observer, d)
                    errors.append(mq.horizon_errors(predictor, first, d)["20"])
                cells.append(" / ".join(f"{e:.3f}" for e in errors) or "-")
            spread, leak = coordinate(model)
            row = [run, label, *cells, f"{spread:.3f}", f"{leak:.1e}"]
            print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
