r"""What thresholding's refits do to an output-error model, with and without the state steps.

Run on a finished Dyna run of an output-error preset (a minute on one core)::

    python benchmarks/threshold_refit.py runs/leaderboard/burgers-fo-k5/seed-0

On the run's buffer: one output-error fit from the instrumental start (1,500 iterations, no
state steps, ``OutputErrorFit``'s defaults as in ``benchmarks/model_quality.py``: a learning
rate of 3e-3 where the presets' surrogate takes 1e-3), then a thresholding like the run's
(threshold 0.01, two rounds, each a warm refit of 100 iterations with the mask frozen;
written out here, since ``symctl.surrogate.threshold`` refits through ``Surrogate``, which
always takes the state steps), once with every
window's initial state re-encoded at the refit's start (``state_steps = 0``, what the
refits did before) and once with the states first solved by Gauss-Newton with the model
held (``state_steps = 2``, what ``Surrogate`` does now). Beside them the run's own saved
models: the dense one (``surrogate-dense/``) and the deployed one (``surrogate/``). Each is
scored as in ``benchmarks/model_quality.py``: the mean 20-step error over its three action
families from one encoded noisy observation and from the noise-free one, and the median
gain of the mean's response to a unit step of the actuators (1 is the truth). Prints a
Markdown table.
"""

from __future__ import annotations

import argparse
import copy
import sys

import model_quality as mq
import numpy as np

from symctl.runs import load_surrogate
from symctl.surrogate import AESINDyC, OutputErrorFit, fit_output_error
from symctl.surrogate.threshold import apply_threshold

THRESHOLD, ROUNDS, REFIT_ITERATIONS = 0.01, 2, 100


def thresholded(dense: AESINDyC, case: mq.Case, state_steps: int) -> AESINDyC:
    """``dense`` thresholded as the run's thresholding does, with ``state_steps``."""
    model = copy.deepcopy(dense)
    settings = OutputErrorFit(iterations=REFIT_ITERATIONS, state_steps=state_steps)
    for _ in range(ROUNDS):
        apply_threshold(model, THRESHOLD)
        fit_output_error(model, case.buffer, settings=settings)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run")
    args = parser.parse_args()
    case = mq.load_case("run", args.run)
    data = {f: mq.simulate(case, f, 16) for f in mq.FAMILIES}
    setup = mq.response_setup(case)
    truth = mq.true_response(case, setup)
    fitted = mq.instrumental_start(case, 1)
    fit_output_error(fitted, case.buffer, settings=OutputErrorFit())
    models = {
        "the run's deployed model": case.deployed,
        "the run's dense model": load_surrogate(args.run, dense=True, verify=False),
        "one output-error fit (dense)": fitted,
        "thresholded, states re-encoded": thresholded(fitted, case, 0),
        "thresholded, state steps": thresholded(fitted, case, 2),
    }
    print(f"`python benchmarks/threshold_refit.py {args.run}`\n")
    print("| model | active terms | 20-step, noisy start | 20-step, noise-free start | gain |")
    print("|---|---|---|---|---|")
    for name, model in models.items():
        p = mq.TorchModel(copy.deepcopy(model))
        noisy = np.mean([mq.horizon_errors(p, d.noisy, d)["20"] for d in data.values()])
        clean = np.mean([mq.horizon_errors(p, d.clean, d)["20"] for d in data.values()])
        response = mq.response(mq.model_response(p, case, setup), truth, setup.quantities)
        gain = response["median_gain"][setup.quantities[0]]
        active = int((model.coefficients.detach().abs() > 0).sum())
        print(f"| {name} | {active} | {noisy:.3f} | {clean:.3f} | {gain:.2f} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
