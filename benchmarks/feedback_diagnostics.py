r"""How a trained Burgers run acts on the spatial mean, and what its surrogate believes.

Run (a diagnostic, not a test)::

    .venv/bin/python benchmarks/feedback_diagnostics.py \\
        runs/projected/burgers-fo-k5-projected/seed-*

For each run directory: the policy's feedback gain on the spatial mean (minus its mean
action on a constant observation ``m``, divided by ``m``, for ``m = ±0.05``; the P
controller's is 5), and, for a Dyna run whose model has no gradient steps (``epochs = 0``,
its encoders the linear initialisation), the model that the run's own
surrogate settings estimate from its whole buffer (what the last refit saw): how much of
the mean mode its two state directions span (1: all of it), how much of the uniform action
its control directions span, and the response of its decoded spatial mean to a unit action
on every actuator (the real one is 0.05; the exact projection onto its state and control
directions would give 0.05 times the squares of the two spans).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from symctl.data import TransitionBuffer
from symctl.rl.train import make_surrogate
from symctl.runs import load_run


def gain(controller: Any, n_obs: int) -> float:
    """Minus the mean action per unit of a constant observation (P control: 5)."""
    values = []
    for m in (-0.05, 0.05):
        action, _ = controller.predict(np.full((1, n_obs), m))
        values.append(-float(action.mean()) / m)
    return float(np.mean(values))


def main() -> None:
    print("| run | feedback gain | mean mode spanned | uniform action spanned | response |")
    print("|---|---|---|---|---|")
    for directory in sys.argv[1:]:
        run = load_run(directory)
        buffer_path = f"{directory}/buffer.npz"
        n_obs = run.controller.model.observation_space.shape[0]
        cells = [f"{gain(run.controller, n_obs):.1f}", "—", "—", "—"]
        if run.config.method == "dyna" and run.config.surrogate.epochs == 0:
            # a model without gradient steps: its encoders are the linear initialisation,
            # whose first-layer rows are the directions
            buffer = TransitionBuffer.load(buffer_path)
            model = make_surrogate(run.config, run.seed).fit(buffer).model_
            state = model.state_ae.encoder[0].weight.detach().double().numpy()
            control = model.control_ae.encoder[0].weight.detach().double().numpy()
            k, ku = model.architecture.n_latent_state, model.architecture.n_latent_control
            rows = [
                w[:n] / np.linalg.norm(w[:n], axis=1, keepdims=True)
                for w, n in ((state, k), (control, ku))
            ]
            spans = [np.linalg.norm(v @ (np.ones(v.shape[1]) / np.sqrt(v.shape[1]))) for v in rows]
            surrogate = make_surrogate(run.config, run.seed).warm_start(model)
            x = np.zeros((1, buffer.n_obs))
            moved = [
                surrogate.predict(x, np.full((1, buffer.n_actions), a)).mean() for a in (0.0, 1.0)
            ]
            cells[1:] = [f"{spans[0]:.2f}", f"{spans[1]:.2f}", f"{moved[1] - moved[0]:.4f}"]
        print(f"| {directory} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
