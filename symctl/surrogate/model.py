r"""The AE+SINDy-C model: two autoencoders and a sparse polynomial latent map.

.. math::

    z_x = \varphi_x(x), \quad z_u = \varphi_u(u), \quad
    z_x' = \Theta(z_x, z_u)\, (\Xi \odot M), \quad x' \approx \psi_x(z_x'),

with the polynomial library :math:`\Theta` (:class:`~symctl.surrogate.library.PolynomialLibrary`),
coefficients :math:`\Xi` of shape ``(d, n_latent_state)`` and a fixed 0/1 mask :math:`M` that
sequential thresholding sets (all ones before it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from symctl.errors import UnknownNameError
from symctl.surrogate.autoencoder import Autoencoder
from symctl.surrogate.library import PolynomialLibrary

__all__ = ["ARCHITECTURES", "AESINDyC", "Architecture"]


@dataclass(frozen=True)
class Architecture:
    r"""Sizes and options of an :class:`AESINDyC` model.

    Attributes
    ----------
    n_obs, n_actions : int
        Observation and action dimensions of the real env.
    n_latent_state, n_latent_control : int
        Latent dimensions of the state and control autoencoders.
    hidden_state, hidden_control : int
        Hidden widths of the two autoencoders.
    activation : str
        Activation of both autoencoders (``"sigmoid"`` as the paper's code).
    state_degree, control_degree : int
        Degrees of the polynomial library.
    cross_terms : bool
        Whether the library has state x control terms.
    conserved_mean : bool
        Whether latent state 0 is the observations' mean, conserved at zero action: its
        column of :math:`\Xi` is fixed to itself plus linear control terms (the mask holds
        that structure from the start, and thresholding leaves the column alone). Burgers on
        its periodic domain conserves the mean of its field; only the forcing moves it. The
        data-driven initialisation sets the encoder's first direction to the mean
        (:func:`~symctl.surrogate.init.init_instrumental`), and the model is not centred on
        its data (:attr:`AESINDyC.centred`). The paper's gradient steps would move both, so
        with ``method="gradient"`` it is kept as initialised (``epochs = 0``); the
        output-error fit keeps the column's structure and coefficient 1 and moves the rest.
    energy_preserving : bool
        Whether the quadratic state terms keep the latent energy :math:`|z_x|^2`: the map's
        pure state-quadratic part :math:`q` satisfies :math:`z_x^\top q(z_x) = 0` for every
        :math:`z_x` (:meth:`PolynomialLibrary.energy_constraints
        <symctl.surrogate.library.PolynomialLibrary.energy_constraints>`), as advection
        moves energy between modes without creating any. Needs ``state_degree = 2`` (cubic
        terms would change the energy unchecked). The constraint is held by projecting
        :math:`\Xi` (:meth:`AESINDyC.project_coefficients`) after every step of a fit and
        every thresholding; the autoencoders learn coordinates in which it is right (in
        coordinates orthonormal in the field's energy it is the physics').
    """

    n_obs: int
    n_actions: int
    n_latent_state: int = 2
    n_latent_control: int = 2
    hidden_state: int = 22
    hidden_control: int = 4
    activation: str = "sigmoid"
    state_degree: int = 3
    control_degree: int = 1
    cross_terms: bool = False
    conserved_mean: bool = False
    energy_preserving: bool = False

    def __post_init__(self) -> None:
        if self.energy_preserving and self.state_degree != 2:
            raise ValueError(
                "an energy-preserving library holds quadratic state terms: it needs "
                f"state_degree = 2, got {self.state_degree}"
            )
        sizes = (
            self.n_obs,
            self.n_actions,
            self.n_latent_state,
            self.n_latent_control,
            self.hidden_state,
            self.hidden_control,
        )
        if min(sizes) < 1:
            raise ValueError(f"all sizes of an Architecture must be positive, got {self}")


ARCHITECTURES: dict[str, Architecture] = {
    "burgers-fo": Architecture(256, 8, 2, 2, 22, 4),
    "burgers-po": Architecture(48, 8, 2, 2, 10, 4),
    "ns-lat8": Architecture(882, 1, 6, 2, 84, 4),
    "ns-lat4": Architecture(882, 1, 3, 1, 52, 4),
    "burgers-fo-lat4": Architecture(256, 8, 4, 4, 22, 4),
    "burgers-po-lat4": Architecture(48, 8, 4, 4, 10, 4),
    "burgers-fo-lat8": Architecture(256, 8, 8, 4, 22, 4),
}
"""The paper's widths per setting, and Burgers with a 4 + 4 latent space (for nu = 0.01,
where more than the mean persists: the ``*-nu001-k5-linear-id`` presets) and, fully
observed, an 8 + 4 one."""


class AESINDyC(nn.Module):
    """State and control autoencoders with a SINDy-C latent map between them.

    Parameters
    ----------
    architecture : Architecture or str
        Sizes and options, or a key of :data:`ARCHITECTURES`.
    """

    mask: torch.Tensor

    def __init__(self, architecture: Architecture | str) -> None:
        super().__init__()
        if isinstance(architecture, str):
            if architecture not in ARCHITECTURES:
                raise UnknownNameError("architecture", architecture, ARCHITECTURES)
            architecture = ARCHITECTURES[architecture]
        a = self.architecture = architecture
        self.state_ae = Autoencoder(a.n_obs, a.hidden_state, a.n_latent_state, a.activation)
        self.control_ae = Autoencoder(
            a.n_actions, a.hidden_control, a.n_latent_control, a.activation
        )
        self.library = PolynomialLibrary(
            a.n_latent_state, a.n_latent_control, a.state_degree, a.control_degree, a.cross_terms
        )
        d = self.library.n_terms
        self._projection_key: bytes | None = None  # the mask project_coefficients is built for
        self._projection: tuple[torch.Tensor, torch.Tensor]
        self.xi = nn.Parameter(torch.zeros(d, a.n_latent_state))
        self.register_buffer("mask", torch.ones(d, a.n_latent_state))
        with torch.no_grad():  # start from the identity map on the linear state terms
            self.xi[: a.n_latent_state].copy_(torch.eye(a.n_latent_state))
            if a.conserved_mean:  # z_0' = z_0 + (linear control terms)
                state = self.library.exponents[:, : a.n_latent_state]
                control = self.library.exponents[:, a.n_latent_state :]
                actuated = (state.sum(1) == 0) & (control.sum(1) == 1)
                self.mask[:, 0] = torch.as_tensor(self._own_term() | actuated, dtype=torch.float32)
                self.xi.mul_(self.mask)

    def project_coefficients(self) -> None:
        r"""Project :math:`\Xi` onto the model's linear constraints, in place (if any).

        With ``energy_preserving``: the free (unmasked) state-quadratic entries are
        projected orthogonally onto the solutions of the energy conditions with the masked
        entries zero, so the quadratic part keeps energy to rounding and the mask is kept.
        The projection is computed in float64 and cached per mask. Without constraints, a
        no-op.
        """
        if not self.architecture.energy_preserving:
            return
        free = self.mask.detach().numpy().reshape(-1) > 0
        key = free.tobytes()
        if self._projection_key != key:
            constraints = self.library.energy_constraints()
            entries = np.flatnonzero(constraints.any(axis=0) & free)
            _, singular, vt = np.linalg.svd(constraints[:, entries])
            null = vt[int(np.sum(singular > 1e-10)) :].T  # orthonormal basis of the solutions
            self._projection = (torch.as_tensor(entries), torch.as_tensor(null @ null.T))
            self._projection_key = key
        index, projector = self._projection
        with torch.no_grad():
            flat = self.xi.view(-1)
            flat[index] = (projector @ flat[index].double()).to(flat.dtype)

    def _own_term(self) -> np.ndarray:
        """Which library row is latent state 0 alone (its own term in a conserved update)."""
        e, n = self.library.exponents, self.architecture.n_latent_state
        return (e[:, 0] == 1) & (e[:, :n].sum(1) == 1) & (e[:, n:].sum(1) == 0)

    @property
    def fixed_columns(self) -> tuple[int, ...]:
        r"""Columns of :math:`\Xi` whose structure is imposed, so thresholding leaves them alone.

        The conserved mean's (``conserved_mean``), if any.
        """
        return (0,) if self.architecture.conserved_mean else ()

    @property
    def fixed_entries(self) -> torch.Tensor:
        r"""0/1 entries of :math:`\Xi` whose value is imposed (a fit must not move them).

        The coefficient 1 of a conserved coordinate in its own update (``conserved_mean``).
        """
        fixed = torch.zeros_like(self.mask)
        if self.architecture.conserved_mean:
            fixed[torch.as_tensor(self._own_term()), 0] = 1.0
        return fixed

    @property
    def coefficients(self) -> torch.Tensor:
        r"""The masked coefficients :math:`\Xi \odot M`, shape ``(d, n_latent_state)``."""
        return self.xi * self.mask

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Latent states ``(..., n_latent_state)`` of observations ``(..., n_obs)``."""
        return self.state_ae.encode(x)

    def encode_control(self, u: torch.Tensor) -> torch.Tensor:
        """Latent controls ``(..., n_latent_control)`` of actions ``(..., n_actions)``."""
        return self.control_ae.encode(u)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Observations ``(..., n_obs)`` of latent states."""
        return self.state_ae.decode(z)

    def latent_step(self, z_x: torch.Tensor, z_u: torch.Tensor) -> torch.Tensor:
        r""":math:`\Theta(z_x, z_u)(\Xi \odot M)`: the next latent state."""
        return self.library(z_x, z_u) @ self.coefficients

    def predict(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        r"""The paper's one-step prediction, :math:`\psi_x(\Theta(\varphi_x(x), \varphi_u(u)) \Xi)`.

        Parameters
        ----------
        x : Tensor, shape (..., n_obs)
        u : Tensor, shape (..., n_actions)
        """
        return self.decode(self.latent_step(self.encode(x), self.encode_control(u)))

    def rollout(self, z_x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Roll the latent map over a control sequence without decoding.

        Parameters
        ----------
        z_x : Tensor, shape (B, n_latent_state)
            Initial latent states.
        u : Tensor, shape (B, H, n_actions)
            Actions (physical units) of the ``H`` steps.

        Returns
        -------
        Tensor, shape (B, H, n_latent_state)
            Latent states after each step.
        """
        z_u = self.encode_control(u)
        states = []
        for k in range(u.shape[1]):
            z_x = self.latent_step(z_x, z_u[:, k])
            states.append(z_x)
        return torch.stack(states, dim=1)

    def set_normalisation(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        """Store the input normalisation of both autoencoders from training data.

        A model with a conserved mean is not centred (:meth:`Autoencoder.set_normalisation`):
        the zero field and the zero action are then latent zero, so the zero field is a fixed
        point at zero action exactly, as in the physics.
        """
        centred = self.centred
        self.state_ae.set_normalisation(observations, centred=centred)
        self.control_ae.set_normalisation(actions, centred=centred)

    @property
    def centred(self) -> bool:
        """Whether the normalisation subtracts the data's mean (not with a conserved mean)."""
        return not self.architecture.conserved_mean

    def describe(self) -> dict[str, Any]:
        """JSON-ready architecture and library (the weights are stored separately)."""
        return {"architecture": asdict(self.architecture), "library": self.library.to_dict()}
