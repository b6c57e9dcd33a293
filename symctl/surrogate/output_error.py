r"""Output-error fit of an AE+SINDy-C model, the initial latent state of every window estimated.

The paper's loss compares a one-step prediction from the encoded *noisy* observation
:math:`x_t` with :math:`x_{t+1}`. With sensor noise in the regressor this is an
errors-in-variables problem: the least-squares latent map is biased towards zero (on Burgers
the conserved mean decays, on the known system the eigenvalues shrink). Rolling the model
out from an encoded noisy observation does not cure it: the best predictor from a noisy
start shrinks too.

This fit removes the noise from the regressors instead. The training data are cut into
windows of ``horizon`` transitions; every window ``s`` gets a free initial latent state
:math:`\zeta_s` that is optimised with the model, and the latent trajectory is the model's
own rollout from it under the recorded actions,

.. math::

    z_{s,0} = \zeta_s, \qquad z_{s,k+1} = \Theta(z_{s,k}, \varphi_u(u_{s,k}))\,(\Xi \odot M),

so noise enters only the outputs, where it averages out (an output-error, or
simulation-error, method with the initial states as parameters; consistent as the data
grow). The loss

.. math::

    \mathcal L = \frac{1}{n_x} \overline{\lVert \hat x_{s,k} - D(z_{s,k})\rVert^2}
    + \lambda_e \overline{\lVert E(\hat x_{s,k}) - \operatorname{sg}(z_{s,k})\rVert^2}
    + \lambda_1 \textstyle\sum |\Xi \odot M|

(means over windows and their ``horizon + 1`` steps, :math:`\hat x` the observations in the
state autoencoder's normalised units, :math:`E` and :math:`D` its normalised encoder and
decoder, sg the stop-gradient) fits the decoder and the latent map to the observations and,
separately, the encoder to the fitted latent trajectories: the encoder is the estimator the
deployed model starts from (a regression of the denoised latent state on one noisy
observation), and it does not pull the dynamics towards the noisy encodings. Gradients are
full-batch (the windows of a Dyna buffer are a few hundred), with Adam and a clipped norm.

The fit starts from the model it is given: a data-driven initialisation
(``Surrogate(init="instrumental")``, whose linear model sensor noise does not bias) puts it
in the right basin; the initial states start at the encodings of the windows' first
observations. The mask of :math:`\Xi` is kept (masked terms stay zero, a conserved
coordinate keeps its structure and its coefficient 1), and a model that is not centred
(:attr:`AESINDyC.centred <symctl.surrogate.model.AESINDyC.centred>`, a conserved mean) keeps
its autoencoders' biases, so with units whose activation is zero at zero (identity, tanh;
``Surrogate`` refuses sigmoid and softmax here) the zero field stays latent zero and a fixed
point at zero action.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch
from numpy.typing import ArrayLike

from symctl.data import TransitionBuffer
from symctl.errors import DataError, DivergenceError
from symctl.surrogate.model import AESINDyC

__all__ = ["OutputErrorFit", "OutputErrorResult", "fit_output_error"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputErrorFit:
    r"""Settings of :func:`fit_output_error`.

    Attributes
    ----------
    horizon : int
        Transitions per window.
    stride : int
        Steps between the starts of consecutive windows of one episode (``horizon``: windows
        that do not overlap).
    iterations : int
        Full-batch Adam steps.
    lr : float
        Adam's learning rate.
    encoder_weight : float
        :math:`\lambda_e`, on the encoder's regression of the fitted latent states.
    sparsity : float
        :math:`\lambda_1`, on :math:`\sum |\Xi \odot M|`.
    grad_clip : float
        Largest gradient norm of a step.
    state_steps : int
        Gauss-Newton steps on the windows' initial states alone, the model held, before the
        joint steps: a warm refit's windows then start from the states the model itself
        explains rather than from the encoder's estimate (a regression on one noisy
        observation, so shrunk), towards which the joint steps would otherwise pull the
        model (its actuators weaken: docs/surrogate.md).
    hold_mean : bool
        For a model with a conserved mean and linear state autoencoders: after every step,
        project the encoder and decoder so that the conserved coordinate is exactly the
        observations' mean, decodes to a uniform field, and is the only coordinate a
        uniform field moves or that decodes to a change of the mean (``_MeanChannel``).
        Right where the observations' mean is the conserved quantity itself (sensors at
        every grid point); with fewer sensors their mean is not conserved, and holding it
        made the partially observed Burgers models worse (docs/surrogate.md).
    """

    horizon: int = 20
    stride: int = 10
    iterations: int = 1500
    lr: float = 3e-3
    encoder_weight: float = 1.0
    sparsity: float = 0.0
    grad_clip: float = 10.0
    state_steps: int = 0
    hold_mean: bool = False

    def __post_init__(self) -> None:
        if self.state_steps < 0:
            raise ValueError(f"state_steps must be >= 0, got {self.state_steps}")
        if min(self.horizon, self.stride, self.iterations) < 1 or self.lr <= 0:
            raise ValueError(
                f"need horizon, stride, iterations >= 1 and lr > 0, got {self.horizon}, "
                f"{self.stride}, {self.iterations}, {self.lr}"
            )
        if min(self.encoder_weight, self.sparsity) < 0 or self.grad_clip <= 0:
            raise ValueError("the loss weights must be >= 0 and grad_clip > 0")


@dataclass(frozen=True)
class OutputErrorResult:
    """What one :func:`fit_output_error` measured.

    Attributes
    ----------
    windows : int
        Windows fitted.
    output_error : float
        Final mean squared output error per observation feature (normalised units; the
        sensor noise's share of it is the floor).
    encoder_error : float
        Final mean squared distance of the encodings from the fitted latent states.
    initial_states : ndarray, shape (windows, n_latent_state)
        The fitted initial latent state of every window.
    wall_time_s : float
    history : list of float
        The loss every 100 iterations.
    diverged_iteration : int or None
        The iteration at which the loss left the floating-point range (a rollout of the
        current model blew up on a window); the fit stopped there and kept the iterate
        before it.
    """

    windows: int
    output_error: float
    encoder_error: float
    initial_states: np.ndarray
    wall_time_s: float
    history: list[float] = field(default_factory=list)
    diverged_iteration: int | None = None


def _windows(
    buffer: TransitionBuffer, indices: ArrayLike | None, horizon: int, stride: int
) -> np.ndarray:
    """Runs of ``horizon`` transitions, starting every ``stride`` steps of an episode."""
    runs = buffer.sequences(horizon, indices)
    if len(runs) == 0:
        raise DataError(
            f"no run of {horizon} consecutive transitions in the data: collect whole episodes "
            "or shorten the horizon"
        )
    steps = buffer.steps[runs[:, 0]]
    if not np.any(steps % stride == 0):
        logger.warning("no window starts at a multiple of %d steps; fitting the first", stride)
        return runs[:1]
    return runs[steps % stride == 0]


Trajectory = Callable[[torch.Tensor], torch.Tensor]  # initial states -> (S, H + 1, k)


def _jacobian(f: Trajectory, z: torch.Tensor) -> torch.Tensor:
    """The Jacobian of every window's ``m`` outputs in its own state, ``(S, m, k)``.

    ``f`` maps the windows' states ``(S, k)`` to ``(S, m)``, window by window; one
    forward-mode derivative per latent direction.
    """
    basis = torch.eye(z.shape[1], dtype=z.dtype)
    return torch.stack(
        [torch.func.jvp(f, (z,), (basis[i].expand_as(z),))[1] for i in range(len(basis))], -1
    )


class _Outputs:
    """The output and encoder terms of the loss: the latent trajectories decoded and compared.

    ``target`` holds the windows' observations in normalised units, ``(S, H + 1, n_obs)``.
    """

    def __init__(self, model: AESINDyC, target: torch.Tensor) -> None:
        self.ae, self.target, self.n_obs = model.state_ae, target, target.shape[-1]

    def terms(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The mean squared output error per feature and the encoder's mean squared error."""
        output = ((self.ae.decoder(states) - self.target) ** 2).sum(-1).mean() / self.n_obs
        encoder = ((self.ae.encoder(self.target) - states.detach()) ** 2).sum(-1).mean()
        return output, encoder

    def normal_equations(
        self, trajectory: Trajectory, z: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        r"""Every window's Gauss-Newton normal equations in its initial state.

        :math:`J^\top J` and :math:`J^\top r` of the window's output residual :math:`r`,
        ``(S, k, k)`` and ``(S, k)``.
        """

        def residual(z0: torch.Tensor) -> torch.Tensor:
            return (self.ae.decoder(trajectory(z0)) - self.target).flatten(1)

        jac = _jacobian(residual, z)  # (S, (H + 1) n_obs, k)
        return jac.transpose(1, 2) @ jac, (jac.transpose(1, 2) @ residual(z)[..., None])[..., 0]


class _LinearOutputs(_Outputs):
    r"""The same terms for a linear (identity) state autoencoder, without decoding.

    With the effective decoder :math:`D z + d` (the product of its two layers) and an
    observation :math:`x`, :math:`\lVert D z + d - x\rVert^2 = z^\top G z - 2 z^\top c +
    \lVert x - d\rVert^2`, :math:`G = D^\top D`, :math:`c = D^\top (x - d)`; the encoder is
    :math:`E x + e`. One product of every distinct observation with :math:`[D, E^\top]` per
    iteration, ``n_obs`` by twice the latent size, replaces decoding every state into the
    observation space and encoding through the hidden layer (on the cavity's 882 sensors,
    84 hidden units and 6 latent states a refit is several times faster:
    docs/performance.md). The same function of the same parameters, gradients included,
    summed in float64: the form cancels (the squared error is about a hundredth of the
    observations' energy), and in a float32 model's precision it lost three digits of the
    gradient. Overlapping windows share observations (windows of 20 every 10 steps hold most
    of them twice), so the product is taken once per distinct observation and gathered. The
    Gauss-Newton state steps work in the latent space too:
    with :math:`\Phi_h = \partial z_h / \partial \zeta`,
    :math:`J^\top J = \sum_h \Phi_h^\top G \Phi_h` and
    :math:`J^\top r = \sum_h \Phi_h^\top (G z_h - c_h)`.
    """

    def __init__(self, model: AESINDyC, target: torch.Tensor) -> None:
        super().__init__(model, target)
        flat = target.reshape(-1, self.n_obs).double()
        self.total, self.energy = flat.sum(0), (flat**2).sum()
        self.distinct, self.index = torch.unique(flat, dim=0, return_inverse=True)

    def _maps(self) -> tuple[torch.Tensor, ...]:
        """The effective encoder ``(k, n_obs)``, its bias, decoder ``(n_obs, k)``, its bias."""
        maps = []
        for layers in (self.ae.encoder, self.ae.decoder):
            first, last = cast(torch.nn.Linear, layers[0]), cast(torch.nn.Linear, layers[2])
            weight, bias = last.weight @ first.weight, last.weight @ first.bias + last.bias
            maps += [weight.double(), bias.double()]
        return tuple(maps)

    def terms(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        enc, e, dec, d = self._maps()
        k, z = dec.shape[1], states.reshape(-1, dec.shape[1]).double()
        both = (self.distinct @ torch.cat([dec, enc.T], 1))[self.index]  # (N, 2 k): x D and E x
        c = both[:, :k] - d @ dec
        rest = self.energy - 2 * d @ self.total + len(z) * d @ d  # sum of |x - d|^2
        squares = ((z @ (dec.T @ dec)) * z).sum() - 2 * (z * c).sum() + rest
        encoder = ((both[:, k:] + e - z.detach()) ** 2).sum(-1).mean()
        return (squares / len(z) / self.n_obs).to(states.dtype), encoder.to(states.dtype)

    def normal_equations(
        self, trajectory: Trajectory, z: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        _, _, dec, d = self._maps()
        gram, states = dec.T @ dec, trajectory(z).double()
        c = ((self.distinct @ dec)[self.index] - d @ dec).reshape(states.shape)
        phi = _jacobian(lambda z0: trajectory(z0).flatten(1), z).double()
        phi = phi.reshape(*states.shape, -1)
        normal = torch.einsum("shai,ab,shbj->sij", phi, gram, phi)
        gradient = torch.einsum("shai,sha->si", phi, states @ gram - c)
        return normal.to(z.dtype), gradient.to(z.dtype)


def _fit_states(
    outputs: _Outputs, trajectory: Trajectory, zeta: torch.nn.Parameter, steps: int
) -> None:
    """Gauss-Newton steps on every window's initial state ``zeta``, the model held.

    Each window's residual, its decoded rollout less its observations, is linearised in its
    initial state (:meth:`_Outputs.normal_equations`); the damped normal equations then give
    every window's step at once. Exact in one step for a linear latent map and decoder. A
    step whose rollout is not finite is not taken.
    """
    k = zeta.shape[1]
    with torch.no_grad():
        z = zeta.detach().clone()
        for _ in range(steps):
            normal, gradient = outputs.normal_equations(trajectory, z)
            damping = 1e-9 * normal.diagonal(dim1=1, dim2=2).mean(1).clamp_min(1e-12)
            normal = normal + damping[:, None, None] * torch.eye(k, dtype=z.dtype)
            trial = z - torch.linalg.solve(normal, gradient[..., None])[..., 0]
            if not torch.all(torch.isfinite(trajectory(trial))):
                break
            z = trial
        zeta.copy_(z)


class _MeanChannel:
    r"""Holds a conserved mean's latent coordinate exactly in a linear state autoencoder.

    In the autoencoder's normalised units :math:`\hat x = (x - \mu) / \sigma`, the
    effective encoder :math:`E = W_2 W_1` and decoder :math:`D = V_2 V_1` (identity units)
    are projected, after every step, onto

    .. math::

        E_0 = e_0, \quad E_{1:}\, \sigma^{-1} = 0, \quad
        D_{:,0} \propto \sigma^{-1}\ (\text{elementwise}), \quad E_0 D_{:,0} = 1, \quad
        \sigma^\top D_{:,1:} = 0:

    the first coordinate is the raw mean (``e_0`` is the encoder's first row as the fit
    finds it: the instrumental initialisation's
    :func:`~symctl.surrogate.init.mean_direction`, or a held fit's), a uniform field moves no other
    coordinate, the first decodes to a uniform field and the others to fields of zero
    mean. Without it the joint fit turned the "conserved" coordinate into a learned
    direction whose decoded shape varied by 27-71 % across the sensors (docs/surrogate.md).
    The projected maps are written back in the canonical factorisation (``W_1``'s first
    rows and ``V_2``'s first columns carry them, ``W_2`` and ``V_1`` are the identity on
    the first units, the other hidden units are zero), with the effective biases kept:
    a projection through the factors themselves drifts along their scale symmetry until a
    factor is singular.
    """

    def __init__(self, model: AESINDyC) -> None:
        ae = model.state_ae
        self.w1, self.w2, self.v1, self.v2 = (
            cast(torch.nn.Linear, layer)
            for layer in (ae.encoder[0], ae.encoder[2], ae.decoder[0], ae.decoder[2])
        )
        self.k = self.w2.weight.shape[0]
        if self.w1.weight.shape[0] < self.k:
            raise ValueError(
                f"a conserved mean needs a hidden width >= the latent size {self.k}, got "
                f"{self.w1.weight.shape[0]}"
            )
        sigma = ae.scale.detach().to(model.xi.dtype)
        self.inverse, self.sigma = 1.0 / sigma, sigma  # 1 / sigma: a uniform field, normalised
        with torch.no_grad():
            self.e0 = (self.w2.weight @ self.w1.weight)[0].clone()
            self.d0 = self.inverse / (self.e0 @ self.inverse)  # E_0 D_:,0 = 1

    @torch.no_grad()
    def project(self) -> None:
        """Project the effective encoder and decoder onto the constraints, in place."""
        w1, w2, v1, v2 = self.w1, self.w2, self.v1, self.v2
        k, c, s = self.k, self.inverse, self.sigma
        encoder = w2.weight @ w1.weight
        encoder[0] = self.e0
        encoder[1:] -= torch.outer(encoder[1:] @ c, c) / (c @ c)
        decoder = v2.weight @ v1.weight
        decoder[:, 0] = self.d0
        decoder[:, 1:] -= torch.outer(s, s @ decoder[:, 1:]) / (s @ s)
        bias_e = w2.weight @ w1.bias + w2.bias  # the effective biases, kept
        bias_d = v2.weight @ v1.bias + v2.bias
        for layer in (w1, w2, v1, v2):
            layer.weight.zero_()
            layer.bias.zero_()
        w1.weight[:k] = encoder
        w2.weight[:, :k] = torch.eye(k, dtype=encoder.dtype)
        v1.weight[:k] = torch.eye(k, dtype=decoder.dtype)
        v2.weight[:, :k] = decoder
        w2.bias.copy_(bias_e)
        v2.bias.copy_(bias_d)


def fit_output_error(
    model: AESINDyC,
    buffer: TransitionBuffer,
    indices: ArrayLike | None = None,
    settings: OutputErrorFit | None = None,
) -> OutputErrorResult:
    """Fit ``model`` in place to the windows of ``buffer`` by output error (module docstring).

    Parameters
    ----------
    model : AESINDyC
        The model to fit, its normalisation set and (best) initialised from the data.
    buffer : TransitionBuffer
        Real transitions, in whole episodes.
    indices : array_like of int, optional
        The transitions to use (default: all); windows lie wholly inside them.
    settings : OutputErrorFit, optional

    Returns
    -------
    OutputErrorResult

    Raises
    ------
    DataError
        If the data hold no run of ``horizon`` consecutive transitions.
    DivergenceError
        If the loss of the model it starts from is not finite (the model is left as it was).
        Later, a loss that leaves the floating-point range stops the fit at the iterate
        before it (``OutputErrorResult.diverged_iteration``).
    """
    s = settings or OutputErrorFit()
    tic = time.perf_counter()
    runs = _windows(buffer, indices, s.horizon, s.stride)
    obs = np.concatenate([buffer.observations[runs[:, :1]], buffer.next_observations[runs]], 1)
    sx = model.state_ae
    dtype = model.xi.dtype
    target = (torch.as_tensor(obs, dtype=dtype) - sx.mean) / sx.scale  # (S, H + 1, n_obs)
    actions = torch.as_tensor(buffer.actions[runs], dtype=dtype)
    start = {k: v.clone() for k, v in model.state_dict().items()}
    channel = None
    if s.hold_mean:
        if not model.architecture.conserved_mean or sx.activation != "identity":
            raise ValueError(
                "hold_mean needs a model with a conserved mean and linear (identity) state "
                "autoencoders"
            )
        channel = _MeanChannel(model)
        channel.project()
    with torch.no_grad():
        zeta = torch.nn.Parameter(sx.encoder(target[:, 0]).clone())
    kept = [p for n, p in model.named_parameters() if not model.centred and n.endswith("bias")]
    fitted = [p for p in model.parameters() if all(p is not q for q in kept)]
    params = [*fitted, zeta]
    free = 1.0 - model.fixed_entries  # a conserved coordinate keeps its coefficient 1
    hook = model.xi.register_hook(lambda grad: grad * free)
    optimiser = torch.optim.Adam(params, lr=s.lr, fused=True)  # one kernel per step
    history: list[float] = []
    outputs = (_LinearOutputs if sx.activation == "identity" else _Outputs)(model, target)

    def trajectory(z0: torch.Tensor) -> torch.Tensor:
        return torch.cat([z0[:, None], model.rollout(z0, actions)], 1)

    def terms() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        output, encoder = outputs.terms(trajectory(zeta))
        loss = output + s.encoder_weight * encoder + s.sparsity * model.coefficients.abs().sum()
        return loss, output, encoder

    for p in kept:  # not fitted: no gradients either
        p.requires_grad_(False)
    try:
        model.train()
        if s.state_steps:
            _fit_states(outputs, trajectory, zeta, s.state_steps)
        diverged: int | None = None
        previous = start, zeta.detach().clone()
        for iteration in range(s.iterations):
            loss, _, _ = terms()
            if not torch.isfinite(loss):
                model.load_state_dict(previous[0])
                if iteration == 0:
                    raise DivergenceError(
                        "the output-error loss of the model the fit starts from is not finite (a "
                        "rollout over the windows leaves the floating-point range); the model was "
                        "left as it was: start from a stable model or shorten the horizon"
                    )
                with torch.no_grad():
                    zeta.copy_(previous[1])
                diverged = iteration
                break
            if iteration:
                previous = (
                    {k: v.clone() for k, v in model.state_dict().items()},
                    zeta.detach().clone(),
                )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, s.grad_clip)
            optimiser.step()
            model.project_coefficients()  # an energy-preserving library's constraint
            if channel is not None:
                channel.project()
            if iteration % 100 == 0:
                history.append(float(loss.detach()))
    finally:
        hook.remove()
        for p in kept:
            p.requires_grad_(True)
    model.eval()
    with torch.no_grad():
        _, output, encoder = terms()
    return OutputErrorResult(
        windows=len(runs),
        output_error=float(output),
        encoder_error=float(encoder),
        initial_states=zeta.detach().numpy().astype(np.float64),
        wall_time_s=time.perf_counter() - tic,
        history=history,
        diverged_iteration=diverged,
    )
