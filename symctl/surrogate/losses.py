r"""The AE+SINDy-C loss (paper eq. 7) with the terms that make the latent model usable alone.

.. math::

    \mathcal L = \underbrace{\lVert x_{t+1} - \psi_x(\Theta(\varphi_x(x_t), \varphi_u(u_t))\,\Xi)
    \rVert^2}_{\text{prediction}}
    + \lambda_1 \bigl(\underbrace{\lVert x_t - \psi_x(\varphi_x(x_t))\rVert^2}_{\text{state rec.}}
    + \underbrace{\lVert u_t - \psi_u(\varphi_u(u_t))\rVert^2}_{\text{control rec.}}\bigr)
    + \lambda_2 \underbrace{\textstyle\sum_{ij} |\Xi_{ij}|}_{\text{sparsity}}
    + \lambda_3 \underbrace{\lVert \varphi_x(x_{t+1}) - z_x' \rVert^2}_{\text{consistency}}
    + \lambda_4 \underbrace{\tfrac1H \textstyle\sum_k \lVert x_{t+k} - \psi_x(z_{t+k})\rVert^2}_{
    \text{multi-step}},

squared norms over the features, averaged over the batch. Gradients flow through
:math:`\Theta` into both encoders (the paper's code evaluated :math:`\Theta` on detached
arrays), and the sparsity term is the element-wise L1 norm (its code used the induced matrix
1-norm, the largest column sum).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from symctl.surrogate.model import AESINDyC

__all__ = ["LossTerms", "LossWeights", "loss_terms"]


@dataclass(frozen=True)
class LossWeights:
    r"""Weights of the loss terms; the defaults are the paper's loss.

    Attributes
    ----------
    reconstruction : float
        :math:`\lambda_1`, on both reconstructions (1 in the paper).
    sparsity : float
        :math:`\lambda_2`, on :math:`\sum |\Xi|` (1 in the paper).
    consistency : float
        :math:`\lambda_3`, latent consistency :math:`|\varphi_x(x_{t+1}) - z_x'|^2`.
    multistep : float
        :math:`\lambda_4`, the decoded multi-step rollout error over ``horizon`` steps.
    horizon : int
        Steps of the multi-step term.
    """

    reconstruction: float = 1.0
    sparsity: float = 1.0
    consistency: float = 0.0
    multistep: float = 0.0
    horizon: int = 5

    def __post_init__(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"loss weight {f.name} must be >= 0, got {getattr(self, f.name)}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")


@dataclass(frozen=True)
class LossTerms:
    """The terms of one loss evaluation (0-d tensors) and their weighted total."""

    total: torch.Tensor
    prediction: torch.Tensor
    state_reconstruction: torch.Tensor
    control_reconstruction: torch.Tensor
    sparsity: torch.Tensor
    consistency: torch.Tensor
    multistep: torch.Tensor

    def item(self) -> dict[str, float]:
        """The terms as Python floats."""
        return {f.name: float(getattr(self, f.name).detach()) for f in fields(self)}


def _sq(a: torch.Tensor) -> torch.Tensor:
    """Squared norm over the last axis, averaged over the rest."""
    return (a * a).sum(dim=-1).mean()


def loss_terms(
    model: AESINDyC,
    obs: torch.Tensor,
    actions: torch.Tensor,
    next_obs: torch.Tensor,
    weights: LossWeights,
    sequences: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> LossTerms:
    """Evaluate every loss term on a batch.

    Parameters
    ----------
    model : AESINDyC
    obs, actions, next_obs : Tensor, shapes (B, n_obs), (B, n_actions), (B, n_obs)
        A batch of transitions.
    weights : LossWeights
    sequences : (Tensor (S, H + 1, n_obs), Tensor (S, H, n_actions)), optional
        Observation and action sequences for the multi-step term (needed when its weight is
        positive).

    Returns
    -------
    LossTerms
    """
    n = len(obs)
    consistent = weights.consistency > 0
    # one encoder and one decoder call for both uses (fewer, larger matrix products)
    codes = model.encode(torch.cat([obs, next_obs]) if consistent else obs)
    z_x = codes[:n]
    z_u = model.encode_control(actions)
    z_next = model.latent_step(z_x, z_u)
    decoded = model.decode(torch.cat([z_next, z_x]))
    prediction = _sq(next_obs - decoded[:n])
    state_rec = _sq(obs - decoded[n:])
    control_rec = _sq(actions - model.control_ae.decode(z_u))
    sparsity = model.coefficients.abs().sum()
    zero = torch.zeros((), dtype=obs.dtype)
    consistency = _sq(codes[n:] - z_next) if consistent else zero
    multistep = zero
    if weights.multistep > 0:
        if sequences is None:
            raise ValueError("the multi-step term needs observation and action sequences")
        seq_obs, seq_act = sequences
        z = model.rollout(model.encode(seq_obs[:, 0]), seq_act)
        multistep = _sq(seq_obs[:, 1:] - model.decode(z))
    total = (
        prediction
        + weights.reconstruction * (state_rec + control_rec)
        + weights.sparsity * sparsity
        + weights.consistency * consistency
        + weights.multistep * multistep
    )
    return LossTerms(total, prediction, state_rec, control_rec, sparsity, consistency, multistep)
