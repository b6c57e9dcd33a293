"""How well each loss recovers a known latent system (a quality benchmark, not a test).

Run: ``.venv/bin/python benchmarks/known_system.py [--markdown FILE]``.

Data: :func:`symctl.data.synthetic.known_system_buffer`, 60 episodes of 20 steps for the fit
and 20 new episodes to score on, 64 observations with noise 0.01. Each row fits a 2 + 2
latent AE+SINDy-C model (hidden width 16) for 100 epochs and scores its one-step and 20-step
rollout errors on the new episodes (normalised: predicting the mean scores 1; ``inf``: a
rollout blew up).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from symctl.data.synthetic import known_system_buffer
from symctl.surrogate import Architecture, LossWeights, Surrogate

SETTINGS = [
    ("paper loss (λ1 = λ2 = 1)", "sigmoid", LossWeights(), 1e-3, 64),
    ("paper loss", "tanh", LossWeights(), 1e-3, 64),
    ("λ2 = 1e-3", "tanh", LossWeights(sparsity=1e-3), 1e-3, 64),
    ("λ2 = 1e-3, consistency", "tanh", LossWeights(sparsity=1e-3, consistency=1.0), 1e-3, 64),
    (
        "λ2 = 1e-3, consistency, 5-step",
        "tanh",
        LossWeights(sparsity=1e-3, consistency=1.0, multistep=1.0, horizon=5),
        3e-3,
        128,
    ),
    (
        "λ2 = 1e-3, consistency, 5-step",
        "sigmoid",
        LossWeights(sparsity=1e-3, consistency=1.0, multistep=1.0, horizon=5),
        3e-3,
        128,
    ),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    train, test = known_system_buffer(60, seed=0), known_system_buffer(20, seed=99)
    lines = [
        "Known 2-D polynomial system behind 64 noisy observations; errors on 20 new episodes.",
        "",
        "| loss | activation | lr | minibatch | one-step error | 20-step error | diverged |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, activation, weights, lr, batch in SETTINGS:
        arch = Architecture(64, 2, 2, 2, hidden_state=16, hidden_control=4, activation=activation)
        s = Surrogate(arch, weights=weights, lr=lr, batch_size=batch, epochs=100, seed=0)
        s.fit(train)
        score = s.score(test, horizon=20)
        lines.append(
            f"| {label} | {activation} | {lr:g} | {batch} | {score['one_step_error']:.4f} | "
            f"{score['rollout_error']:.4f} | {s.result_.diverged} |"
        )
        print(lines[-1], flush=True)
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
