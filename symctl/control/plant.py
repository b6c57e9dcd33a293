r"""The latent plant: what every model-based controller of symctl optimises over.

A :class:`LatentPlant` bundles the sparse latent model with the maps between the real and the
latent world, all as CasADi functions, and the env's quadratic cost:

- ``encode_state``  :math:`\varphi_x`: observation ``(n_obs,)`` to latent state ``z_x``;
- ``decode_state``  :math:`\psi_x`: latent state back to an observation;
- ``encode_control`` :math:`\varphi_u`: real actuator command ``(n_u,)`` to latent control;
- the latent map :math:`F(z_x, z_u)` of the :class:`~symctl.symbolic.LatentModel`, and
  :meth:`LatentPlant.step`, the map on real commands :math:`G(z, u) = F(z, \varphi_u(u))`;
- the env's stage cost on observations, ``q |y - y_ref(t)|^2 + r |u - u_ref|^2``, where
  ``y_ref(t)`` is the reference the reward compares the observation reached at step ``t``
  with (zero for Burgers, the reference flow for Navier--Stokes).

:func:`linearise` gives the affine model ``z+ = A z + B u + c`` about a point, with the real
actuators as inputs (``B`` goes through the control encoder's Jacobian) and the latent state
weight ``Q_z = q J_psi^T J_psi`` (docs/design.md), which is what the linear MPC and LQR use.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symctl.envs.rewards import observation_weight
from symctl.symbolic.latent_model import LatentModel
from symctl.symbolic.to_casadi import autoencoder_functions, latent_map

__all__ = ["LatentPlant", "Linearisation", "linearise", "task_cost"]

Array = NDArray[np.float64]


class _Evaluator:
    """A dense one-input, one-output ``casadi.Function`` called through its ``FunctionBuffer``.

    The buffer reads its input from and writes its output to arrays of this object, so a call
    skips CasADi's conversion of Python arguments: a few microseconds instead of about 30
    for the encoder of a control step (``benchmarks/mpc_latency.py``).
    """

    def __init__(self, function: Any) -> None:
        self.function = function
        self.size_in, self.size_out = int(function.nnz_in(0)), int(function.nnz_out(0))
        dense = (self.size_in, self.size_out) == (function.numel_in(0), function.numel_out(0))
        if function.n_in() != 1 or function.n_out() != 1 or not dense:
            raise ValueError(f"{function.name()}: expected one dense input and one dense output")
        self._arg, self._res = np.zeros(self.size_in), np.zeros(self.size_out)
        self._buffer, self._eval = function.buffer()
        self._buffer.set_arg(0, self._arg.data)
        self._buffer.set_res(0, self._res.data)

    def __call__(self, x: ArrayLike) -> Array:
        value = np.asarray(x, np.float64)
        if value.size != self.size_in:
            raise ValueError(
                f"{self.function.name()} takes {self.size_in} values; got an array of shape "
                f"{value.shape}"
            )
        self._arg[:] = value.ravel()
        self._eval()
        return self._res.copy()

    def __reduce__(self) -> tuple[type[_Evaluator], tuple[Any]]:
        return _Evaluator, (self.function,)  # the buffer holds pointers: rebuilt on load


def _identity(name: str, n: int) -> Any:
    import casadi

    x = casadi.SX.sym("x", n)
    return casadi.Function(name, [x], [x])


@dataclass(frozen=True, eq=False)
class LatentPlant:
    r"""A latent model with its encoders, decoder, actuator bounds and cost.

    Attributes
    ----------
    latent : LatentModel
    encode_state, decode_state, encode_control : casadi.Function
        :math:`\varphi_x`, :math:`\psi_x` and :math:`\varphi_u` (one input, one output).
    action_low, action_high : ndarray, shape (n_u,)
        Box bounds on the real actuator commands.
    q_weight, r_weight : float
        Weights of the stage cost on observations and commands.
    obs_ref : ndarray, shape (T, n_obs)
        ``obs_ref[t]`` is the reference of the observation reached at step ``t``; steps
        past the end use the last row.
    u_ref : ndarray, shape (n_u,)
        Reference command of the cost (also the command of the linearisation point).
    latent_ref : ndarray, shape (T, n_state), optional
        The latent references the controllers track, one per row of ``obs_ref``. Default:
        the encoded observation references, ``phi_x(y_ref(t))``. An encoder fitted to noisy
        observations maps the noise-free target elsewhere than the noisy observations of
        it, so a controller can do better with the latent point that stands for the target
        in the model (:meth:`with_latent_reference`).
    """

    latent: LatentModel
    encode_state: Any
    decode_state: Any
    encode_control: Any
    action_low: Array
    action_high: Array
    q_weight: float
    r_weight: float
    obs_ref: Array
    u_ref: Array
    latent_ref: Array | None = None

    def __post_init__(self) -> None:
        low = np.asarray(self.action_low, np.float64).ravel()
        high = np.asarray(self.action_high, np.float64).ravel()
        ref = np.atleast_2d(np.asarray(self.obs_ref, np.float64))
        u_ref = np.broadcast_to(np.asarray(self.u_ref, np.float64), low.shape).copy()
        if low.shape != high.shape or np.any(low > high):
            raise ValueError(f"action bounds must be ordered arrays of one shape: {low}, {high}")
        if self.encode_state.size1_in(0) != ref.shape[1]:
            raise ValueError(
                f"obs_ref has width {ref.shape[1]}; the state encoder takes "
                f"{self.encode_state.size1_in(0)}"
            )
        if self.encode_control.size1_in(0) != len(low):
            raise ValueError(
                f"{len(low)} action bounds; the control encoder takes "
                f"{self.encode_control.size1_in(0)}"
            )
        for name, value in (("action_low", low), ("action_high", high)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "obs_ref", ref)
        object.__setattr__(self, "u_ref", u_ref)
        if self.latent_ref is not None:
            latent = np.atleast_2d(np.asarray(self.latent_ref, np.float64))
            if latent.shape != (len(ref), self.latent.n_state):
                raise ValueError(
                    f"latent_ref must have shape ({len(ref)}, {self.latent.n_state}), one row "
                    f"per obs_ref row; got {latent.shape}"
                )
            object.__setattr__(self, "latent_ref", latent)

    # -- sizes -----------------------------------------------------------------------------

    @property
    def n_obs(self) -> int:
        """Width of an observation."""
        return int(self.encode_state.size1_in(0))

    @property
    def n_actions(self) -> int:
        """Number of real actuators."""
        return len(self.action_low)

    @property
    def n_state(self) -> int:
        """Latent state dimension."""
        return self.latent.n_state

    # -- constructors ----------------------------------------------------------------------

    @classmethod
    def from_surrogate(
        cls,
        model: Any,
        task: Any,
        latent: LatentModel | None = None,
        noise_samples: int = 512,
        seed: int = 0,
    ) -> LatentPlant:
        """The plant of a fitted :class:`~symctl.surrogate.AESINDyC` on a real task.

        Parameters
        ----------
        model : AESINDyC
            Its autoencoders become the CasADi encoders and decoder.
        task : BurgersTask or NavierStokesTask
            Gives the actuator bounds and the cost (on observations: the state weight is
            scaled by :func:`~symctl.envs.rewards.observation_weight`).
        latent : LatentModel, optional
            The latent model (default: the model's own coefficients).
        noise_samples, seed : int
            With sensor noise, the latent reference is the mean encoding of
            ``noise_samples`` noisy observations of each target, ``E[phi_x(y_ref +
            noise)]``: the point where the data the model was fitted on put the target.
            The encoder is nonlinear and was fitted to noisy observations, so
            ``phi_x(y_ref)`` itself lies elsewhere (on ``burgers-fo-k5-predictive``,
            tracking it cost the NMPC -35 per step against -11 with the mean encoding).
        """
        latent = latent if latent is not None else LatentModel.from_model(model)
        encode_x, decode_x = autoencoder_functions(model.state_ae, "state")
        encode_u, _ = autoencoder_functions(model.control_ae, "control")
        q, obs_ref, u_ref = task_cost(task)
        noise = float(getattr(task, "observation_noise_std", 0.0))
        latent_ref = None
        if noise > 0 and noise_samples > 0:
            rng = np.random.default_rng(seed)
            many = encode_x.map(noise_samples)
            latent_ref = np.stack(
                [
                    many(y[:, None] + noise * rng.standard_normal((len(y), noise_samples)))
                    .full()
                    .mean(axis=1)
                    for y in obs_ref
                ]
            )
        return cls(
            latent,
            encode_x,
            decode_x,
            encode_u,
            task.action_low,
            task.action_high,
            q,
            task.r_weight,
            obs_ref,
            u_ref,
            latent_ref,
        )

    @classmethod
    def identity(
        cls,
        latent: LatentModel,
        action_low: ArrayLike,
        action_high: ArrayLike,
        q_weight: float = 1.0,
        r_weight: float = 0.01,
        obs_ref: ArrayLike | None = None,
        u_ref: ArrayLike = 0.0,
    ) -> LatentPlant:
        """A plant whose observations are the latent states and commands the latent controls.

        For toy models and tests: the encoders and the decoder are identities.
        """
        ref = np.zeros((1, latent.n_state)) if obs_ref is None else obs_ref
        return cls(
            latent,
            _identity("state_encode", latent.n_state),
            _identity("state_decode", latent.n_state),
            _identity("control_encode", latent.n_control),
            np.asarray(action_low, np.float64),
            np.asarray(action_high, np.float64),
            float(q_weight),
            float(r_weight),
            np.asarray(ref, np.float64),
            np.asarray(u_ref, np.float64),
        )

    # -- maps ------------------------------------------------------------------------------

    def reference(self, t: int) -> Array:
        """The observation reference of step ``t`` (the last one past the end)."""
        return self.obs_ref[min(max(int(t), 0), len(self.obs_ref) - 1)]

    def encode(self, observation: ArrayLike) -> Array:
        """Latent state ``(n_state,)`` of one observation ``(n_obs,)``."""
        return self._encoder(observation)

    def decode(self, z: ArrayLike) -> Array:
        """Observation ``(n_obs,)`` of one latent state ``(n_state,)``."""
        return self._decoder(z)

    @cached_property
    def _encoder(self) -> _Evaluator:
        return _Evaluator(self.encode_state)

    @cached_property
    def _decoder(self) -> _Evaluator:
        return _Evaluator(self.decode_state)

    def latent_references(self) -> Array:
        """The latent reference of every row of ``obs_ref``, shape ``(T, n_state)``."""
        if self.latent_ref is not None:
            return self.latent_ref.copy()
        return np.stack([self.encode(y) for y in self.obs_ref])

    def latent_reference(self, t: int) -> Array:
        """The latent reference of step ``t`` (default ``phi_x(y_ref(t))``)."""
        if self.latent_ref is None:
            return self.encode(self.reference(t))
        return self.latent_ref[min(max(int(t), 0), len(self.latent_ref) - 1)].copy()

    def with_latent_reference(self, z: ArrayLike) -> LatentPlant:
        """The same plant tracking the latent point(s) ``z``: ``(n_state,)`` or ``(T, n_state)``."""
        rows = np.asarray(z, np.float64)
        rows = np.broadcast_to(rows, (len(self.obs_ref), self.n_state)) if rows.ndim == 1 else rows
        return dataclasses.replace(self, latent_ref=np.array(rows))

    def with_decoder_inverse(self) -> LatentPlant:
        r"""The same plant, its state encoder the left inverse of its affine decoder.

        The encoder becomes :math:`y \mapsto H^+ (y - h)` for the decoder
        :math:`\psi_x(z) = H z + h`, so that :math:`\varphi_x(\psi_x(z)) = z`; the latent
        reference becomes the inverse image of the observation reference. A filter on the
        model's own latent state (:class:`~symctl.rl.latent_filter.LatentEKF`) hands its
        controllers the observation its estimate stands for, :math:`H \hat z + h`: through
        this encoder they act on the estimate itself, not on the trained encoder's regression
        of it, which shrinks the non-mean coordinates by about half on the Burgers presets
        (reports/ablations/surrogate-filter.md).

        Raises
        ------
        ValueError
            If the decoder is not affine, or :math:`H` has not full column rank.
        """
        import casadi

        origin = np.zeros(self.n_state)
        offset, jacobian = self.decode(origin), self.decoder_jacobian(origin)
        probe = np.random.default_rng(0).standard_normal((3, self.n_state))
        affine = np.stack([self.decode(z) for z in probe]) - probe @ jacobian.T - offset
        scale = np.abs(jacobian).max() * np.abs(probe).max() + np.abs(offset).max()
        if np.abs(affine).max() > 1e-9 * scale:
            raise ValueError("the plant's decoder is not affine: it has no linear left inverse")
        if np.linalg.matrix_rank(jacobian) < self.n_state:
            raise ValueError(f"the decoder's Jacobian has rank below {self.n_state}")
        y = casadi.SX.sym("y", self.n_obs)
        inverse = casadi.DM(np.linalg.pinv(jacobian))
        encoder = casadi.Function("state_encode", [y], [casadi.mtimes(inverse, y - offset)])
        return dataclasses.replace(self, encode_state=encoder, latent_ref=None)

    def latent_map(self) -> Any:
        """``casadi.Function`` ``F(z_x, z_u)``."""
        return latent_map(self.latent)

    def step(self) -> Any:
        """``casadi.Function`` ``G(z, u) -> z+`` on real commands, ``F(z, phi_u(u))``."""
        import casadi

        z = casadi.SX.sym("z", self.n_state)
        u = casadi.SX.sym("u", self.n_actions)
        nxt = self.latent_map()(z, self.encode_control(u))
        return casadi.Function("G", [z, u], [nxt], ["z", "u"], ["z_next"])

    @cached_property
    def _decoder_jacobian(self) -> Any:
        # built once, on MX: the decoder is called, not inlined (an SX Jacobian of a decoder
        # with hundreds of outputs takes about half a second to build)
        import casadi

        zs = casadi.MX.sym("z", self.n_state)
        return casadi.Function("J_psi", [zs], [casadi.jacobian(self.decode_state(zs), zs)])

    def decoder_jacobian(self, z: ArrayLike) -> Array:
        """``J_psi(z) = d psi_x / dz``, shape ``(n_obs, n_state)``."""
        return np.asarray(self._decoder_jacobian(np.asarray(z, np.float64)), np.float64)

    def state_weight(self, z: ArrayLike) -> Array:
        """``Q_z = q J_psi(z)^T J_psi(z)``, the observation cost pulled back to latent space.

        ``z`` of shape ``(n_state,)`` gives one matrix, ``(T, n_state)`` one per row.
        """
        points = np.asarray(z, np.float64)
        if points.ndim == 2:
            return np.stack([self.state_weight(row) for row in points])
        j = self.decoder_jacobian(points)
        return self.q_weight * (j.T @ j)


def _is_ns(task: Any) -> bool:
    return hasattr(task, "velocity_ref")


def task_cost(task: Any) -> tuple[float, Array, Array]:
    """The env's stage cost on observations: state weight, ``obs_ref`` and ``u_ref``.

    Navier--Stokes observes the whole velocity field: the reward's own weight and reference
    flow. Burgers' point sensors take the weight that estimates the full-state cost
    (:func:`~symctl.envs.rewards.observation_weight`), target zero.
    """
    if _is_ns(task):
        obs_ref = task.velocity_ref.reshape(len(task.velocity_ref), -1)
        return float(task.q_weight), obs_ref, np.full(len(task.action_low), task.action_ref)
    q = observation_weight(task.q_weight, task.state_shape[0], task.n_obs)
    return q, np.zeros((1, task.n_obs)), np.zeros(len(task.action_low))


@dataclass(frozen=True)
class Linearisation:
    """The affine latent model ``z+ = z_eq + A (z - z_eq) + B (u - u_eq) + c`` about a point.

    Attributes
    ----------
    z_eq : ndarray, shape (n_state,)
    u_eq : ndarray, shape (n_u,)
        The point (real commands).
    A : ndarray, shape (n_state, n_state)
        ``dF/dz_x`` at the point.
    B : ndarray, shape (n_state, n_u)
        ``dF/dz_u @ dphi_u/du``: the real actuators as inputs.
    c : ndarray, shape (n_state,)
        ``G(z_eq, u_eq) - z_eq``, zero at an equilibrium.
    Q : ndarray, shape (n_state, n_state)
        Latent state weight ``Q_z`` at the point.
    R : ndarray, shape (n_u, n_u)
        The env's command weight times the identity.
    residual : float
        ``|c|``, how far the point is from an equilibrium.
    """

    z_eq: Array
    u_eq: Array
    A: Array
    B: Array
    c: Array
    Q: Array
    R: Array
    residual: float


def linearise(plant: LatentPlant, z: ArrayLike, u: ArrayLike | None = None) -> Linearisation:
    """Linearise the plant at latent state ``z`` and real command ``u`` (default ``u_ref``)."""
    import casadi

    z_eq = np.asarray(z, np.float64).ravel()
    u_eq = plant.u_ref if u is None else np.asarray(u, np.float64).ravel()
    zs = casadi.SX.sym("z", plant.n_state)
    us = casadi.SX.sym("u", plant.n_actions)
    nxt = plant.step()(zs, us)
    jac = casadi.Function("AB", [zs, us], [nxt, casadi.jacobian(nxt, zs), casadi.jacobian(nxt, us)])
    f, a, b = (np.asarray(v) for v in jac(z_eq, u_eq))
    c = f.ravel() - z_eq
    return Linearisation(
        z_eq=z_eq,
        u_eq=u_eq,
        A=a,
        B=b,
        c=c,
        Q=plant.state_weight(z_eq),
        R=plant.r_weight * np.eye(plant.n_actions),
        residual=float(np.linalg.norm(c)),
    )
