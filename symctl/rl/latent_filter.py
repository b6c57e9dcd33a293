r"""An extended Kalman filter on the surrogate's own latent model.

:class:`~symctl.rl.observer.LinearObserver` filters with a second model, a linear one of its
own projection fitted beside the surrogate. :class:`LatentEKF` filters with the surrogate
itself: its state is the surrogate's latent state :math:`z`, its model the latent map
:math:`z' = f(z, u) = \Theta(z, \varphi_u(u))\,\Xi` (nonlinear where the library is), its
measurement the decoder :math:`y = H z + h` of a model with linear (identity) state
autoencoders, in the observations' physical units, with the sensors' noise
:math:`R = \operatorname{diag}(\sigma_s^2)`:

.. math::

    P^+ = (P^{-1} + H^\top R^{-1} H)^{-1}, \quad
    \hat z^+ = \hat z^- + P^+ H^\top R^{-1} (y - H \hat z^- - h), \quad
    \hat z^-_{t+1} = f(\hat z^+_t, u_t), \quad P^-_{t+1} = F P^+ F^\top + Q,

:math:`F = \partial f / \partial z` at :math:`\hat z^+_t` (exact, from the library's
exponents). The correction is taken in the latent space (``k`` by ``k``), so hundreds of
sensors cost no more than a few. The process noise is a multiple of the noise a single
observation leaves in the latent state, :math:`Q = c\,(H^\top R^{-1} H)^{-1}` (in
coordinates orthonormal in the sensors, :math:`c\,\sigma_s^2 I`); ``c`` = 0.01 was the
factor picked for the bell cases' latent filters on tuning initial conditions
(reports/latent-headroom.md). The prior is the encoded first observations' mean and
covariance, the noise's share removed.

It has :class:`~symctl.rl.observer.LinearObserver`'s interface (``start``, ``advance``,
``reconstruct``, ``n_states``, ``save``/``load``), so it serves the surrogate env PPO
trains on, the data collection and the evaluation the same way.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import torch
from numpy.typing import NDArray

from symctl.artifacts import atomic_write
from symctl.data import TransitionBuffer
from symctl.errors import DivergenceError
from symctl.rl.observer import floor_eigenvalues, read_fields

__all__ = ["PROCESS_NOISE", "LatentEKF", "latent_ekf"]

Array = NDArray[np.float64]
FilterState = tuple[Array, Array]  # the estimates (B, k) and their covariances (B, k, k)

PROCESS_NOISE = 0.01
"""The default ``c`` of :math:`Q = c\\,(H^\\top R^{-1} H)^{-1}` (module docstring)."""


@dataclass(frozen=True)
class LatentEKF:
    r"""The arrays of the filter (module docstring); build one with :func:`latent_ekf`.

    Attributes
    ----------
    exponents : ndarray of int64, shape (d, k + m)
        The library's exponent table (state variables first, then the latent controls).
    coefficients : ndarray, shape (d, k)
        The masked :math:`\Xi`.
    control_map, control_offset : ndarray, shapes (m, n_actions), (m,)
        The latent control :math:`z_u = C u + c` of a physical action.
    decoder, decoder_offset : ndarray, shapes (n_obs, k), (n_obs,)
        :math:`H` and :math:`h`, in the observations' units.
    noise_var : ndarray, shape (n_obs,)
        The sensors' noise variances (all positive).
    q : ndarray, shape (k, k)
        The process noise covariance.
    z0, p0 : ndarray, shapes (k,), (k, k)
        Mean and covariance of the latent state at the start of an episode.
    """

    exponents: NDArray[np.int64]
    coefficients: Array
    control_map: Array
    control_offset: Array
    decoder: Array
    decoder_offset: Array
    noise_var: Array
    q: Array
    z0: Array
    p0: Array

    def __post_init__(self) -> None:
        d, width = np.shape(self.exponents)
        k = np.shape(self.coefficients)[-1]
        n_obs, m = len(self.noise_var), width - k
        n_actions = np.shape(self.control_map)[-1]
        shapes = {
            "exponents": (d, k + m),
            "coefficients": (d, k),
            "control_map": (m, n_actions),
            "control_offset": (m,),
            "decoder": (n_obs, k),
            "decoder_offset": (n_obs,),
            "noise_var": (n_obs,),
            "q": (k, k),
            "z0": (k,),
            "p0": (k, k),
        }
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name))
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(
                    f"{name} must be a finite array of shape {shape}, got {value.shape}"
                )
        if np.asarray(self.exponents).dtype.kind not in "iu" or np.min(self.exponents) < 0:
            raise ValueError("exponents must be a table of non-negative integers")
        if np.min(self.noise_var) <= 0:
            raise ValueError("noise_var must be positive: the filter weighs the sensors by it")
        for name in ("q", "p0"):
            value = np.asarray(getattr(self, name))
            if not np.allclose(value, value.T) or np.linalg.eigvalsh(value).min() < -1e-12:
                raise ValueError(f"{name} must be a symmetric positive semi-definite matrix")

    @cached_property
    def _weighted(self) -> Array:
        r""":math:`H^\top R^{-1}`, ``(k, n_obs)``."""
        return (self.decoder / self.noise_var[:, None]).T

    @cached_property
    def _normal(self) -> Array:
        r""":math:`H^\top R^{-1} H`, ``(k, k)``."""
        return self._weighted @ self.decoder

    @property
    def n_states(self) -> int:
        """The filter's dimension ``k``: the surrogate's latent state."""
        return int(np.shape(self.coefficients)[1])

    def _terms(self, z: Array, u: Array) -> tuple[Array, Array]:
        """The library's terms (B, d) and their derivatives in ``z`` (B, d, k)."""
        k = self.n_states
        both = np.concatenate([z, u @ self.control_map.T + self.control_offset], axis=1)
        powers = both[:, None, :] ** self.exponents  # (B, d, k + m)
        theta = powers.prod(axis=2)
        derivative = np.empty((*theta.shape, k))
        for j in range(k):
            lowered = self.exponents.copy()
            lowered[:, j] = np.maximum(lowered[:, j] - 1, 0)
            rest = (both[:, None, :] ** lowered).prod(axis=2)
            derivative[..., j] = self.exponents[:, j] * rest
        return theta, derivative

    def step(self, z: Any, u: Any) -> tuple[Array, Array]:
        """The latent map's next states (B, k) and its Jacobians (B, k, k) at ``z``, ``u``."""
        theta, derivative = self._terms(np.asarray(z, np.float64), np.asarray(u, np.float64))
        jacobian = np.einsum("bdj,da->baj", derivative, self.coefficients)
        return theta @ self.coefficients, jacobian

    def prior(self, estimates: Any, actions: Any) -> Array:
        """The latent map's prediction (B, k) of estimates under actions."""
        return self.step(estimates, actions)[0]

    def reconstruct(self, estimates: Any) -> Array:
        """The noise-free observations (B, n_obs) that estimates (B, k) stand for: the decoder."""
        return np.asarray(estimates, np.float64) @ self.decoder.T + self.decoder_offset

    def measure(self, observations: Any) -> Array:
        """The latent states (B, k) that one observation each gives alone.

        Weighted least squares through the decoder.
        """
        residual = self._observations(observations) - self.decoder_offset
        readings = np.linalg.solve(self._normal, self._weighted @ residual.T).T
        return np.asarray(readings, np.float64)

    def _observations(self, observations: Any) -> Array:
        obs = np.asarray(observations, np.float64)
        n_obs = len(self.noise_var)
        if obs.ndim != 2 or obs.shape[1] != n_obs or not np.all(np.isfinite(obs)):
            raise ValueError(
                f"the filter needs finite observations of shape (B, {n_obs}), got {obs.shape}"
                + ("" if np.all(np.isfinite(obs)) else " with non-finite values")
            )
        return obs

    def _correct(self, prior: Array, p_prior: Array, observations: Any) -> FilterState:
        obs = self._observations(observations)
        eye = np.eye(self.n_states)
        posterior = np.linalg.solve(eye + p_prior @ self._normal, p_prior)  # (P^-1 + N)^-1
        posterior = (posterior + posterior.transpose(0, 2, 1)) / 2
        innovation = (obs - self.reconstruct(prior)) @ self._weighted.T  # H' R^-1 (y - h(z))
        estimate = prior + np.einsum("bij,bj->bi", posterior, innovation)
        if not (np.all(np.isfinite(estimate)) and np.all(np.isfinite(posterior))):
            raise DivergenceError("the latent filter's estimate is not finite")
        return estimate, posterior

    def start(self, observations: Any) -> FilterState:
        """The filter state after the first observations (B, n_obs) of episodes."""
        n = len(observations)
        return self._correct(np.tile(self.z0, (n, 1)), np.tile(self.p0, (n, 1, 1)), observations)

    def advance(self, state: FilterState, actions: Any, observations: Any) -> FilterState:
        """The filter state after ``actions`` (B, n_actions, physical) and the next observations.

        Raises
        ------
        DivergenceError
            If the model's prediction leaves the floating-point range.
        """
        estimate, covariance = state
        u = np.asarray(actions, np.float64)
        if u.shape != (len(estimate), self.control_map.shape[1]) or not np.all(np.isfinite(u)):
            raise ValueError(
                f"the filter needs finite actions of shape ({len(estimate)}, "
                f"{self.control_map.shape[1]}), got {u.shape}"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            prior, jacobian = self.step(estimate, u)
            p_prior = jacobian @ covariance @ jacobian.transpose(0, 2, 1) + self.q
        if not (np.all(np.isfinite(prior)) and np.all(np.isfinite(p_prior))):
            raise DivergenceError("the latent filter's prediction is not finite")
        return self._correct(prior, (p_prior + p_prior.transpose(0, 2, 1)) / 2, observations)

    def steady_gain(self) -> Array:
        """The steady gain ``(k, k)`` on :meth:`measure`'s latent reading.

        That of the filter of the latent map's linearisation at zero state and action.
        """
        _, jacobian = self.step(
            np.zeros((1, self.n_states)), np.zeros((1, self.control_map.shape[1]))
        )
        r = np.linalg.inv(self._normal)  # the noise of one reading in the latent space
        p = scipy.linalg.solve_discrete_are(jacobian[0].T, np.eye(self.n_states), self.q, r)
        return p @ np.linalg.inv(p + r)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the filter as an ``.npz`` of plain arrays (read back without pickle)."""
        arrays: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        arrays["kind"] = np.asarray("latent-ekf")
        atomic_write(Path(path), lambda handle: np.savez(handle, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LatentEKF:
        """Read a filter written by :meth:`save` (never unpickling anything).

        Raises
        ------
        ValueError
            If the file is not such a filter.
        """
        names = [f.name for f in fields(cls)]
        arrays = read_fields(path, ["kind", *names], "a latent filter")
        if str(arrays.pop("kind")) != "latent-ekf":
            raise ValueError(f"{path} is not a latent filter (its kind is not 'latent-ekf')")
        return cls(**arrays)


def _affine(function: Any, n_in: int) -> tuple[Array, Array]:
    """The matrix and offset of an affine torch map of ``n_in`` inputs, in float64."""
    with torch.no_grad():
        points = torch.cat([torch.zeros(1, n_in), torch.eye(n_in)]).double()
        values = function(points).double().numpy()
    offset = values[0]
    return (values[1:] - offset).T, offset


def latent_ekf(
    model: Any,
    buffer: TransitionBuffer,
    noise_std: float,
    process_noise: float = PROCESS_NOISE,
) -> LatentEKF:
    r"""The :class:`LatentEKF` of a fitted :class:`~symctl.surrogate.AESINDyC`.

    Parameters
    ----------
    model : AESINDyC
        With identity (linear) state and control autoencoders.
    buffer : TransitionBuffer
        Its data: the first observations of its episodes give the prior.
    noise_std : float
        The sensors' noise standard deviation (> 0).
    process_noise : float
        ``c`` of :math:`Q = c\,(H^\top R^{-1} H)^{-1}` (>= 0).

    Raises
    ------
    ValueError
        For a nonlinear autoencoder, noise-free sensors, a negative ``process_noise`` or a
        buffer without two episode starts.
    """
    for ae in (model.state_ae, model.control_ae):
        if ae.activation != "identity":
            raise ValueError(
                "the latent filter decodes with a linear map: it needs identity "
                f"autoencoders, got {ae.activation!r}"
            )
    if not (np.isfinite(noise_std) and noise_std > 0):
        raise ValueError(f"the filter weighs noisy sensors: noise_std must be > 0, got {noise_std}")
    if not (np.isfinite(process_noise) and process_noise >= 0):
        raise ValueError(f"process_noise must be a finite number >= 0, got {process_noise!r}")
    a = model.architecture
    model = copy.deepcopy(model).double()  # the affine maps exactly; the model is left as it is
    decoder, decoder_offset = _affine(model.decode, a.n_latent_state)
    control_map, control_offset = _affine(model.encode_control, a.n_actions)
    encoder, encoder_offset = _affine(model.encode, a.n_obs)
    coefficients = model.coefficients.detach().numpy().copy()
    noise_var = np.full(a.n_obs, float(noise_std) ** 2)
    normal = decoder.T @ (decoder / noise_var[:, None])
    reading = np.linalg.inv(normal)  # the latent noise of one observation's reading
    q = process_noise * (reading + reading.T) / 2
    first = buffer.observations[buffer.steps == 0]
    if len(first) < 2:
        raise ValueError("need the first observations of two or more episodes for the prior")
    codes = first @ encoder.T + encoder_offset
    noise_share = encoder @ (encoder.T * noise_var[:, None])
    floor = 1e-3 * float(np.trace(reading)) / len(q)
    p0 = floor_eigenvalues(np.cov(codes.T).reshape(len(q), len(q)) - noise_share, floor)
    return LatentEKF(
        exponents=np.asarray(model.library.exponents, np.int64).copy(),
        coefficients=coefficients,
        control_map=control_map,
        control_offset=control_offset,
        decoder=decoder,
        decoder_offset=decoder_offset,
        noise_var=noise_var,
        q=q,
        z0=codes.mean(0),
        p0=p0,
    )
