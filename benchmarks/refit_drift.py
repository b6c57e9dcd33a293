r"""Does a chain of short warm-started output-error refits drift? One run's buffer, measured.

Run on a finished Dyna run of an output-error preset (a minute or two on one core)::

    python benchmarks/refit_drift.py runs/leaderboard/burgers-fo-nu001-k5/seed-0

On the run's buffer: one output-error fit from the instrumental initialisation (the linear
latent map behind linear autoencoders of the run's latent sizes, 1,500 full-batch
iterations), the same fit continued to 4,000 iterations, and the 1,500-iteration fit
followed by ten warm-started refits of 100 iterations on the same data (what the Dyna loop
does between collections, without the new data), at two learning rates. Each model is
scored as in ``benchmarks/model_quality.py``: the 20-step error from one encoded noisy
observation on its held-out trajectories (mean over the three action families), and the
reconstruction of the noise-free field through the autoencoder. Prints a Markdown table.
``--state-steps 2`` starts every fit with the Gauss-Newton steps on the windows' initial
states that the Dyna loop's refits take (``OutputErrorFit.state_steps``); the default 0
measures the refits without them.
"""

from __future__ import annotations

import argparse
import copy
import sys

import model_quality as mq
import numpy as np

from symctl.surrogate import AESINDyC, OutputErrorFit, fit_output_error

REFITS, REFIT_ITERATIONS = 10, 100


def main(argv: list[str] | None = None) -> None:
    """Fit, refit and score; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a Dyna run directory of an output-error preset")
    parser.add_argument("--trajectories", type=int, default=16, metavar="N")
    parser.add_argument(
        "--state-steps",
        type=int,
        default=0,
        metavar="K",
        help="Gauss-Newton steps on the windows' initial states before every fit "
        "(OutputErrorFit.state_steps; the Dyna loop's Surrogate takes 2)",
    )
    args = parser.parse_args(argv)
    case = mq.load_case("run", args.run)
    data = {family: mq.simulate(case, family, args.trajectories) for family in mq.FAMILIES}

    def score(model: AESINDyC) -> tuple[float, float]:
        predictor = mq.TorchModel(copy.deepcopy(model))
        error = np.mean([mq.horizon_errors(predictor, d.noisy, d)["20"] for d in data.values()])
        floor = np.mean([mq.reconstruction_floor(predictor, d) for d in data.values()])
        return float(error), float(floor)

    steps = args.state_steps
    rows = [("the run's deployed model", *score(case.deployed))]
    initial = mq.instrumental_start(case, degree=1)
    fitted = copy.deepcopy(initial)
    fit_output_error(
        fitted, case.buffer, settings=OutputErrorFit(iterations=1500, state_steps=steps)
    )
    rows.append(("one fit, 1,500 iterations", *score(fitted)))
    longer = copy.deepcopy(initial)
    fit_output_error(
        longer, case.buffer, settings=OutputErrorFit(iterations=4000, state_steps=steps)
    )
    rows.append(("one fit, 4,000 iterations", *score(longer)))
    for lr in (3e-3, 3e-4):
        chained = copy.deepcopy(fitted)
        for _ in range(REFITS):
            settings = OutputErrorFit(iterations=REFIT_ITERATIONS, lr=lr, state_steps=steps)
            fit_output_error(chained, case.buffer, settings=settings)
        label = f"the 1,500-iteration fit, then {REFITS} refits of {REFIT_ITERATIONS} at lr {lr:g}"
        rows.append((label, *score(chained)))
    print(
        f"Run {args.run}; {len(case.buffer)} transitions, the same data for every fit; "
        f"{steps} state steps before each.\n"
    )
    print("| model | 20-step error (noisy start) | reconstruction of the noise-free field |")
    print("|---|---:|---:|")
    for label, error, floor in rows:
        print(f"| {label} | {error:.3f} | {floor:.3f} |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
