"""Whether a fitted Burgers surrogate sees its actuators (a diagnostic, not a test).

Run: ``.venv/bin/python benchmarks/control_sensitivity.py``.

Fits the ``burgers-fo`` surrogate on the paper's warm-up data — 10 random-action episodes,
actions U[-1, 1], with the paper's sensor noise 0.5 and without — under several loss
weightings, and measures how much the predicted spatial mean of the next observation of
50 recorded states moves when the action goes from 0 to 1 on every actuator. The real env
moves it by exactly 0.05 (the actuators cover the domain; the mean is otherwise conserved).
"""

from __future__ import annotations

import numpy as np
from surrogate import burgers_buffer

from symctl.surrogate import LossWeights, Surrogate

VARIANTS = [  # (label, loss weights, epochs)
    ("presets: λ1 = λ2 = 1, consistency 1", LossWeights(consistency=1.0), 100),
    ("λ2 = 1e-3", LossWeights(sparsity=1e-3, consistency=1.0), 100),
    ("λ2 = 0, 1000 epochs", LossWeights(sparsity=0.0, consistency=1.0), 1000),
    (
        "λ1 = 0.01, λ2 = 0, no consistency, 1000 epochs",
        LossWeights(reconstruction=0.01, sparsity=0.0),
        1000,
    ),
    (
        "λ2 = 0, consistency 1, 10-step term",
        LossWeights(sparsity=0.0, consistency=1.0, multistep=1.0, horizon=10),
        100,
    ),
    (
        "λ1 = 0.01, λ2 = 0, 19-step term, 300 epochs",
        LossWeights(reconstruction=0.01, sparsity=0.0, multistep=1.0, horizon=19),
        300,
    ),
]


def main() -> None:
    print(
        "| data | loss | predicted response of the mean to u = 1 | real response | "
        "val. prediction loss |"
    )
    print("|---|---|---|---|---|")
    for label_data, noise in (("sensor noise 0.5", 0.5), ("noise-free", 0.0)):
        buffer = burgers_buffer(n_episodes=10, noise=noise)
        states = buffer.observations[buffer.steps > 0][:50]  # smooth states (t > 0)
        for label, weights, epochs in VARIANTS:
            surrogate = Surrogate("burgers-fo", weights=weights, epochs=epochs, seed=0).fit(buffer)
            mean = [surrogate.predict(states, np.full((len(states), 8), a)).mean() for a in (0, 1)]
            print(
                f"| {label_data} | {label} | {mean[1] - mean[0]:.4f} | 0.0500 | "
                f"{surrogate.result_.validation['prediction']:.4g} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
