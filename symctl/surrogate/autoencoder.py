"""One-hidden-layer autoencoders with a stored input normalisation.

The paper's widths (docs/design.md): Burgers FO state 256 -> 22 -> 2, PO 48 -> 10 -> 2, control
8 -> 4 -> 2; NS 882 -> 84 -> 6 with control 1 -> 4 -> 2, or 882 -> 52 -> 3 with 1 -> 4 -> 1.
The paper's text says "Softmax", its code uses a sigmoid; the activation is a parameter.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from symctl.errors import UnknownNameError

__all__ = ["ACTIVATIONS", "ZERO_AT_ZERO", "Autoencoder"]

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "sigmoid": nn.Sigmoid,
    "softmax": lambda: nn.Softmax(dim=-1),
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "identity": nn.Identity,
}
#: The activations with act(0) = 0: behind zero biases they keep a zero input at zero.
ZERO_AT_ZERO = ("identity", "tanh", "relu", "elu")


class Autoencoder(nn.Module):
    r"""Encoder :math:`\varphi` and decoder :math:`\psi`, each one hidden layer wide.

    Inputs are standardised with a stored mean and scale (:meth:`set_normalisation`), so
    :math:`\varphi(x) = E((x - \mu) / \sigma)` and :math:`\psi(z) = \mu + \sigma D(z)`.
    Without centring (``centred=False``) :math:`\mu = 0` and :math:`\sigma` is the spread
    about zero: the zero input then stays the zero of the normalised units, which keeps an
    equilibrium of the physics at zero (Burgers' zero field at zero action) where it is.

    Parameters
    ----------
    n_in : int
        Input (observation or action) dimension.
    n_hidden : int
        Width of the hidden layer of the encoder and of the decoder.
    n_latent : int
        Latent dimension.
    activation : str
        A key of :data:`ACTIVATIONS`.
    """

    mean: torch.Tensor
    scale: torch.Tensor

    def __init__(
        self, n_in: int, n_hidden: int, n_latent: int, activation: str = "sigmoid"
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise UnknownNameError("activation", activation, ACTIVATIONS)
        if min(n_in, n_hidden, n_latent) < 1:
            raise ValueError(f"layer sizes must be positive, got {n_in}, {n_hidden}, {n_latent}")
        self.n_in, self.n_hidden, self.n_latent = n_in, n_hidden, n_latent
        self.activation = activation
        act = ACTIVATIONS[activation]
        self.encoder = nn.Sequential(
            nn.Linear(n_in, n_hidden), act(), nn.Linear(n_hidden, n_latent)
        )
        self.decoder = nn.Sequential(
            nn.Linear(n_latent, n_hidden), act(), nn.Linear(n_hidden, n_in)
        )
        self.register_buffer("mean", torch.zeros(n_in))
        self.register_buffer("scale", torch.ones(n_in))

    def set_normalisation(
        self, data: torch.Tensor, relative_floor: float = 1e-3, centred: bool = True
    ) -> None:
        """Store the mean and standard deviation of ``data`` (N, n_in) as the normalisation.

        Spreads below ``relative_floor`` times the mean spread (a feature that is constant in
        the data) are raised to that floor, so later variation of such a feature is not
        amplified without bound. With ``centred=False`` the mean is zero and the spread is
        the root mean square about zero.
        """
        if centred:
            mean, std = data.mean(dim=0), data.std(dim=0, unbiased=False)
        else:
            mean, std = torch.zeros_like(data[0]), data.square().mean(dim=0).sqrt()
        floor = relative_floor * float(std.mean()) if float(std.mean()) > 0 else 1.0
        self.mean.copy_(mean)
        self.scale.copy_(std.clamp_min(floor))

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Latent codes ``(..., n_latent)`` of inputs ``(..., n_in)``."""
        return self.encoder((x - self.mean) / self.scale)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Reconstructions ``(..., n_in)`` of latent codes ``(..., n_latent)``."""
        return self.mean + self.scale * self.decoder(z)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The reconstruction ``decode(encode(x))``."""
        return self.decode(self.encode(x))
