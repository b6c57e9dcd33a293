"""Whether a fitted Burgers surrogate sees its actuators (a diagnostic, not a test).

Run: ``.venv/bin/python benchmarks/control_sensitivity.py``.

Fits the ``burgers-fo`` surrogate (the presets' loss: λ1 = λ2 = 1 plus latent consistency,
and the same with λ2 = 1e-3) on the paper's warm-up data — 10 random-action episodes,
actions U[-1, 1], sensor noise 0.5 — and predicts the next observations of 50 recorded
states under the constant actions 0, 1 and 5 on every actuator. The real env moves the
spatial mean by 0.05 per unit of action per step (the actuators cover the domain).
"""

from __future__ import annotations

import numpy as np
from surrogate import burgers_buffer

from symctl.surrogate import LossWeights, Surrogate


def main() -> None:
    buffer = burgers_buffer(n_episodes=10)
    states = buffer.observations[:50]
    print("| λ2 | action | predicted mean | real mean (expected) | control coefficients |")
    print("|---|---|---|---|---|")
    for sparsity in (1.0, 1e-3):
        weights = LossWeights(sparsity=sparsity, consistency=1.0)
        surrogate = Surrogate("burgers-fo", weights=weights, seed=0).fit(buffer)
        control = surrogate.model_.coefficients.detach().numpy()[-2:]
        for amplitude in (0.0, 1.0, 5.0):
            predicted = surrogate.predict(states, np.full((len(states), 8), amplitude)).mean()
            expected = states.mean() + 0.05 * amplitude
            print(
                f"| {sparsity:g} | {amplitude:g} | {predicted:.4f} | {expected:.4f} | "
                f"{np.abs(control).max():.3g} |"
            )


if __name__ == "__main__":
    main()
