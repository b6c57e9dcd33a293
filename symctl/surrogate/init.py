r"""Data-driven initialisations of an AE+SINDy-C model (``Surrogate(init=...)``).

With heavy sensor noise the default random initialisation lands in a basin where the latent
state follows the largest-variance directions of the observations (noise, or the white
initial condition) and the latent model ignores the actuators. This starts the fit instead
from a linear model estimated from the training data. ``init="instrumental"``
(:func:`init_instrumental`) estimates it in a way that sensor noise does not bias;
``init="predictive"`` (:func:`init_predictive`) is the same with plain least squares in
step 3 and 5:

1. the state directions: the top eigenvectors of the symmetrised one-step cross-covariance
   :math:`\tfrac12(C_{01} + C_{01}^\top)` of the normalised observations,
   :math:`C_{01} = \operatorname{cov}(\hat x_t, \hat x_{t+1})`. Sensor noise is independent
   from one step to the next, so it drops out of :math:`C_{01}` in expectation and the
   leading directions are the ones that persist (on Burgers with nu = 1: the spatial mean),
   where plain PCA of 200 noisy 256-dim observations returns noise directions. (On ten
   20-step Burgers episodes the leading two span the mean mode to an overlap of about 0.81;
   pooling the cross-covariances of lags 1 to 10 was tried and gives the same);
2. the state autoencoder is set to (approximately) the orthogonal projection onto them,
   ``z = V x_hat`` and ``x_hat = V^T z``, with the sigmoid units in their linear range;
3. the linear latent model :math:`z_{t+1} \approx A z_t + B \hat u_t` is estimated by
   instrumental variables (two-stage least squares) with the previous step's
   :math:`z_{t-1}, \hat u_{t-1}` and :math:`\hat u_t` as instruments. Plain least squares
   is biased by the noise in its regressor :math:`z_t` (errors in variables): on Burgers it
   makes the conserved mean decay by about half per step, a model in which doing nothing
   looks nearly optimal. The noise of :math:`z_{t-1}` is independent of that of
   :math:`z_t` and :math:`z_{t+1}`, so the instrumental estimate is consistent. On the
   data a policy collected (closed loop) the action :math:`\hat u_t` is a function of the
   noisy observation and cannot instrument itself: there only the previous step does, and
   the random warm-up's actions, which are exogenous, identify :math:`B`. For the same
   reason the state directions come from the warm-up alone (in closed loop the action
   carries the sensor noise of one step into the next, and into :math:`C_{01}`). (Without
   transitions that follow one another the estimate falls back to least squares; training
   transitions of which none is marked warm-up are taken as open-loop data throughout.)
4. the control directions: the left singular vectors of :math:`B` (the action directions
   that move the latent state), completed with principal directions of the actions when the
   latent control has more dimensions than :math:`B` has rank; the control autoencoder is
   set to the projection onto them;
5. :math:`\Xi`: the same instrumental fit on the encoded data in the linear state and
   control terms, zero elsewhere.

With ``Architecture(conserved_mean=True)`` (a system whose mean only the actions move, as
Burgers on its periodic domain) the first state direction is the mean's
(:func:`mean_direction`), the others the persistent directions orthogonal to it, and the
first latent state keeps itself exactly, :math:`z_0' = z_0 + b^\top \hat u`, with only
:math:`b` estimated (same instruments). Estimated freely, its persistence comes out below 1
from noisy data (about 0.79 to 0.85 from 1,000 steps of Burgers' 48 noisy sensors), a model
in which the mean leaks away.

Everything is in the autoencoders' normalised units, so the latent coordinates have the
scale of the data's leading directions (which keeps the threshold on :math:`|\Xi|`
meaningful).
"""

from __future__ import annotations

from typing import cast

import numpy as np
import torch

from symctl.data import TransitionBuffer
from symctl.surrogate.autoencoder import Autoencoder
from symctl.surrogate.model import AESINDyC

__all__ = [
    "INITIALISATIONS",
    "init_instrumental",
    "init_linear",
    "init_predictive",
    "instrumental_fit",
    "mean_direction",
    "persistent_directions",
]

INITIALISATIONS = ("random", "predictive", "instrumental")
"""Values of ``Surrogate(init=...)``."""


@torch.no_grad()
def init_linear(ae: Autoencoder, directions: np.ndarray, gain: float = 0.5) -> None:
    """Set ``ae`` to about the projection onto orthonormal rows ``directions`` (k, n_in).

    ``encode(x) ~ V (x - mu) / sigma`` and ``decode(z) ~ mu + sigma V^T z``: ``k`` hidden units
    of each network carry the ``k`` coordinates at slope ``gain`` (the sigmoid's linear range
    for coordinates of order 1); the other hidden units keep a tenth of their random weights
    and start disconnected from the output. With identity units the two maps are the
    projection exactly (every other weight zero).
    """
    v = torch.as_tensor(np.asarray(directions), dtype=torch.float32)
    k = v.shape[0]
    if v.shape[1] != ae.n_in or k > min(ae.n_latent, ae.n_hidden):
        raise ValueError(
            f"need at most {min(ae.n_latent, ae.n_hidden)} directions of width {ae.n_in}"
        )
    if ae.activation not in ("sigmoid", "identity"):
        raise ValueError(
            f"the linear initialisation is for sigmoid or identity units, not {ae.activation!r}"
        )
    e1, e2, d1, d2 = (
        cast(torch.nn.Linear, layer)
        for layer in (ae.encoder[0], ae.encoder[2], ae.decoder[0], ae.decoder[2])
    )
    for layer in (e1, e2, d1, d2):
        layer.weight.mul_(0.1)
        layer.bias.mul_(0.1)
    if ae.activation == "identity":  # the projection itself, exactly
        for layer in (e1, e2, d1, d2):
            layer.weight.zero_()
            layer.bias.zero_()
        e1.weight[:k] = v
        e2.weight[:k, :k] = torch.eye(k)
        d1.weight[:k, :k] = torch.eye(k)
        d2.weight[:, :k] = v.T
        return
    # sigmoid(g s) ~ 1/2 + g s / 4, so (4 / g) (h - 1/2) recovers s
    e1.weight[:k], e1.bias[:k] = gain * v, 0.0
    e2.weight[:k] = 0.0
    e2.weight[:k, :k] = torch.eye(k) * (4 / gain)
    e2.bias[:k] = -2 / gain
    d1.weight[:k] = 0.0
    d1.weight[:k, :k] = torch.eye(k) * gain
    d1.bias[:k] = 0.0
    d2.weight.zero_()
    d2.weight[:, :k] = v.T * (4 / gain)
    d2.bias.copy_(-(2 / gain) * v.sum(dim=0))


def persistent_directions(
    x: np.ndarray, x_next: np.ndarray, k: int, conserved: np.ndarray | None = None
) -> np.ndarray:
    """The ``k`` leading eigenvectors (rows) of the symmetrised cross-covariance of x and x'.

    With a ``conserved`` direction (n,), the first row is that direction (normalised) and
    the other ``k - 1`` are the leading eigenvectors within its orthogonal complement.
    """
    c = (x - x.mean(0)).T @ (x_next - x_next.mean(0)) / len(x)
    c = (c + c.T) / 2
    if conserved is None:
        w, v = np.linalg.eigh(c)
        return v[:, np.argsort(-w)[:k]].T
    first = np.asarray(conserved, dtype=np.float64)
    first = first / np.linalg.norm(first)
    # an orthonormal basis of the complement: the QR of [first, I] less its first column
    basis = np.linalg.qr(np.c_[first, np.eye(len(first))])[0][:, 1:]
    w, v = np.linalg.eigh(basis.T @ c @ basis)
    return np.r_[first[None], (basis @ v[:, np.argsort(-w)[: k - 1]]).T]


def mean_direction(scale: np.ndarray) -> np.ndarray:
    r"""The direction of the raw mean in coordinates standardised by ``scale``: ``scale / |scale|``.

    With :math:`\hat x = (x - \mu) / \sigma`, the mean of ``x`` is :math:`\bar\mu +
    \sigma \cdot \hat x / n`, and the orthogonal projection onto :math:`\sigma` keeps it
    exactly while every direction orthogonal to :math:`\sigma` carries none of it.
    """
    scale = np.asarray(scale, dtype=np.float64)
    return scale / np.linalg.norm(scale)


def instrumental_fit(
    regressors: np.ndarray, targets: np.ndarray, instruments: np.ndarray
) -> np.ndarray:
    """Two-stage least squares: ``targets ~ regressors @ coef`` with ``instruments``.

    The regressors are first replaced by their least-squares projection onto the
    instruments (variables correlated with the regressors, not with their noise); the
    coefficients ``(n_regressors, n_targets)`` are then the least squares on the
    projection. With the regressors as their own instruments this is ordinary least squares.
    """
    projected = instruments @ np.linalg.lstsq(instruments, regressors, rcond=None)[0]
    return np.linalg.lstsq(projected, targets, rcond=None)[0]


def _principal(x: np.ndarray, k: int) -> np.ndarray:
    return np.linalg.svd(x - x.mean(0), full_matrices=False)[2][:k]


def _control_directions(b: np.ndarray, u: np.ndarray, k: int) -> np.ndarray:
    """``k`` action directions (rows) of the control matrix ``b`` (n_u, n_x).

    The left singular vectors of ``b``, then, where ``b`` has lower rank than ``k``, the
    principal directions of the actions ``u`` outside them.
    """
    left, s, _ = np.linalg.svd(b, full_matrices=False)
    vu = left[:, : min(k, int((s > 1e-12 * max(s.max(), 1e-300)).sum()))].T
    if len(vu) < k:
        rest = u - u @ vu.T @ vu
        vu = np.r_[vu, _principal(rest, k - len(vu))]
    return vu


def _set_linear_xi(model: AESINDyC, coef: torch.Tensor) -> None:
    """Xi with ``coef`` (n_x + n_u, n_x) in the linear terms and zero elsewhere (masked)."""
    # the rows of the linear terms z_j and u_j: input j (state variables first) to power one
    linear = {int(np.argmax(e)): i for i, e in enumerate(model.library.exponents) if e.sum() == 1}
    model.xi.zero_()
    for j in range(len(coef)):
        model.xi[linear[j]] = coef[j]
    model.xi.mul_(model.mask)


@torch.no_grad()
def init_predictive(
    model: AESINDyC, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor
) -> None:
    """Initialise ``model`` (its normalisation set) from training transitions, least squares.

    Steps 1, 2, 4 and 5 of the module docstring with plain least squares in place of the
    instrumental estimate: the ``predictive`` initialisation, kept as it was measured.
    """
    arch = model.architecture
    kx, ku = arch.n_latent_state, arch.n_latent_control
    sx, su = model.state_ae, model.control_ae
    x = ((obs - sx.mean) / sx.scale).double().numpy()
    xn = ((next_obs - sx.mean) / sx.scale).double().numpy()
    u = ((actions - su.mean) / su.scale).double().numpy()
    vx = persistent_directions(x, xn, kx)
    init_linear(sx, vx)
    z, zn = x @ vx.T, xn @ vx.T
    features = np.c_[z, u, np.ones(len(z))]
    b = np.linalg.lstsq(features, zn, rcond=None)[0][kx : kx + u.shape[1]]  # (n_u, kx)
    init_linear(su, _control_directions(b, u, ku))
    zx, zu, zxn = model.encode(obs), model.encode_control(actions), model.encode(next_obs)
    coef = torch.linalg.lstsq(torch.cat([zx, zu], 1).double(), zxn.double()).solution.float()
    _set_linear_xi(model, coef)


@torch.no_grad()
def init_instrumental(model: AESINDyC, buffer: TransitionBuffer, train: np.ndarray) -> None:
    """Initialise ``model`` (normalisation set) from transitions ``train``, by 2SLS (step 3)."""
    arch = model.architecture
    kx, ku = arch.n_latent_state, arch.n_latent_control
    sx, su = model.state_ae, model.control_ae
    mean, scale = sx.mean.double().numpy(), sx.scale.double().numpy()
    u_mean, u_scale = su.mean.double().numpy(), su.scale.double().numpy()
    train = np.asarray(train, dtype=np.int64)
    # the random warm-up's actions are exogenous; a policy's depend on the noisy observation
    # (training transitions of which none is marked warm-up are taken as open-loop data)
    exogenous = buffer.is_warmup if buffer.is_warmup[train].any() else np.ones(len(buffer), bool)
    basis = train[exogenous[train]] if exogenous[train].sum() >= 2 else train
    x, x_next = buffer.observations[basis], buffer.next_observations[basis]
    conserved = mean_direction(scale) if arch.conserved_mean else None
    vx = persistent_directions((x - mean) / scale, (x_next - mean) / scale, kx, conserved)
    init_linear(sx, vx)
    # pairs of consecutive transitions (t - 1, t): t - 1 instruments t (without any pairs,
    # every transition is its own instrument, which is least squares)
    runs = buffer.sequences(2, train)
    prev, rows = (runs[:, 0], runs[:, 1]) if len(runs) else (train, train)
    obs, actions, next_obs = (
        buffer.observations[rows],
        buffer.actions[rows],
        buffer.next_observations[rows],
    )
    open_loop = exogenous[rows][:, None]  # u_t instruments itself only where it is exogenous

    def state(o: np.ndarray) -> np.ndarray:
        return ((o - mean) / scale) @ vx.T

    def control(a: np.ndarray) -> np.ndarray:
        return (a - u_mean) / u_scale

    z, u, zn = state(obs), control(actions), state(next_obs)
    ones = np.ones((len(rows), 1))
    previous = np.c_[state(buffer.observations[prev]), control(buffer.actions[prev])]
    instruments = np.c_[previous, u * open_loop, ones]
    b = instrumental_fit(np.c_[z, u, ones], zn, instruments)[kx : kx + u.shape[1]]  # (n_u, kx)
    init_linear(su, _control_directions(b, control(buffer.actions[train]), ku))

    def encoded(o: np.ndarray, a: np.ndarray) -> np.ndarray:
        zx = model.encode(torch.as_tensor(o, dtype=torch.float32))
        zu = model.encode_control(torch.as_tensor(a, dtype=torch.float32))
        return torch.cat([zx, zu], 1).double().numpy()

    now, before = encoded(obs, actions), encoded(buffer.observations[prev], buffer.actions[prev])
    zxn = model.encode(torch.as_tensor(next_obs, dtype=torch.float32)).double().numpy()
    instruments = np.c_[before, now[:, kx:] * open_loop]
    coef = instrumental_fit(now, zxn, instruments)
    if arch.conserved_mean:  # z_0' = z_0 + (what the actions add), the same instruments
        coef[:, 0] = 0.0
        coef[0, 0] = 1.0
        coef[kx:, 0] = instrumental_fit(now[:, kx:], zxn[:, :1] - now[:, :1], instruments)[:, 0]
    _set_linear_xi(model, torch.as_tensor(coef, dtype=torch.float32))
