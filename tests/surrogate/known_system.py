"""The surrogate settings that fit the known system of :mod:`symctl.data.synthetic`."""

from __future__ import annotations

from symctl.data.synthetic import known_system_buffer
from symctl.surrogate import Architecture, LossWeights, Surrogate

__all__ = ["ARCH", "WEIGHTS", "known_system_buffer", "make_surrogate"]

ARCH = Architecture(64, 2, 2, 2, hidden_state=16, hidden_control=4, activation="tanh")
WEIGHTS = LossWeights(sparsity=1e-3, consistency=1.0, multistep=1.0, horizon=5)


def make_surrogate(**kwargs) -> Surrogate:
    settings = {"weights": WEIGHTS, "lr": 3e-3, "batch_size": 128, "epochs": 100, "seed": 0}
    return Surrogate(ARCH, **(settings | kwargs))
