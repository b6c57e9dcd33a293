r"""A Kalman filter on the persistent directions: memory for a memoryless policy.

A policy that maps the current noisy observation to an action cannot average the sensor
noise over time: on Burgers with nu = 1, where the mean mode is seen through sensor noise
of about its own size every step anew, the memoryless agents stay behind the proportional
controller (reports/ablations/observer-ablation.md). With
``[ppo] observer = true`` the actor and the critic see instead the estimate of a linear
observer (:class:`LinearObserver`): the state ``y`` is the projection of the standardised
observation onto the ``k`` persistent directions of the warm-up (as ``[ppo] projection =
k``), its model ``y' = A y + B u + c`` (``u`` in physical units) is estimated from the data
by instrumental variables (:func:`~symctl.surrogate.init.instrumental_fit`: the previous step
instruments the current one, and the action instruments itself only where it was random),
and the estimate is the time-varying Kalman filter of that model:

.. math::

    \hat y^-_t = A \hat y_{t-1} + B u_{t-1} + c, \quad P^-_t = A P_{t-1} A^\top + Q, \quad
    K_t = P^-_t (P^-_t + R)^{-1}, \quad \hat y_t = \hat y^-_t + K_t (y_t - \hat y^-_t),

started at the policy's first step of every episode from the mean and covariance of the
data's first observations. ``R`` is the sensor noise seen through the projection (known:
the task's noise standard deviation), ``Q`` the model's residual covariance with the
noise's share removed (the one-step residual of noisy data has covariance
``Q + R + A R A^T``), its eigenvalues raised to a floor (:func:`fit_observer`).

The observer is a filter of the observations and actions only, so the same object serves
the surrogate env PPO trains on (:class:`ObserverVecEnv`), the real data collection and the
evaluation (:class:`ObservedController`, its filter state in ``predict``'s state). In the
Dyna loop the filter is refitted with the surrogate after every collection: PPO trains, and
the policy collects, with the filter of the data so far, and the policy is evaluated (and
saved) with the filter refitted after its collection, the one the next round trains with.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import scipy.linalg
from gymnasium import spaces
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from symctl.artifacts import atomic_write, check_npz
from symctl.config import PPOConfig
from symctl.data import TransitionBuffer
from symctl.envs import PDETask
from symctl.rl.policy import PolicyController, persistent_projection
from symctl.rl.wrappers import (
    FeedbackVecEnv,
    PhaseController,
    RescaleActions,
    Residual,
    ResidualController,
    phase_scale,
    residual_for,
    to_physical,
)
from symctl.surrogate.init import instrumental_fit

__all__ = [
    "Filter",
    "FilteredController",
    "LinearObserver",
    "ObservedController",
    "ObserverVecEnv",
    "TrainedController",
    "fit_observer",
    "floor_eigenvalues",
    "policy_controller",
]

Array = NDArray[np.float64]
FilterState = tuple[Array, Array]  # the estimates (B, k) and their covariances (B, k, k)


class Filter(Protocol):
    """What a policy's filter offers.

    :class:`LinearObserver`, or the extended Kalman filter on the surrogate's own model
    (:class:`~symctl.rl.latent_filter.LatentEKF`).
    """

    @property
    def n_states(self) -> int:
        """The dimension ``k`` of the estimate."""
        ...

    def start(self, observations: Any) -> FilterState:
        """The filter state after the first observations (B, n_obs) of episodes."""
        ...

    def advance(self, state: FilterState, actions: Any, observations: Any) -> FilterState:
        """The filter state after physical ``actions`` and the next observations."""
        ...

    def prior(self, estimates: Any, actions: Any) -> Array:
        """The filter model's prediction (B, k) of estimates under actions."""
        ...

    def reconstruct(self, estimates: Any) -> Array:
        """The noise-free observations (B, n_obs) that estimates stand for."""
        ...

    def measure(self, observations: Any) -> Array:
        """The estimate's coordinates (B, k) that observations alone give."""
        ...

    def steady_gain(self) -> Array:
        """The gain ``(k, k)`` on :meth:`measure`'s reading the filter converges to."""
        ...

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the filter as an ``.npz`` of plain arrays."""
        ...


@dataclass(frozen=True)
class LinearObserver:
    """Projection, linear model and noise covariances of the filter (module docstring).

    Attributes
    ----------
    directions : ndarray, shape (k, n_obs)
        Orthonormal directions of the standardised observation.
    mean, scale : ndarray, shape (n_obs,)
        The standardisation ``(obs - mean) / scale``.
    a, b, c : ndarray, shapes (k, k), (k, n_actions), (k,)
        The model ``y' = a y + b u + c``.
    r, q : ndarray, shape (k, k)
        Covariances of the measurement noise and of the model's residual.
    y0, p0 : ndarray, shapes (k,) and (k, k)
        Mean and covariance of the state at the start of an episode.
    """

    directions: Array
    mean: Array
    scale: Array
    a: Array
    b: Array
    c: Array
    r: Array
    q: Array
    y0: Array
    p0: Array

    def __post_init__(self) -> None:
        if np.ndim(self.directions) != 2 or np.ndim(self.b) != 2:
            raise ValueError("directions and b must be matrices")
        k, n_obs = np.shape(self.directions)
        n_actions = np.shape(self.b)[-1]
        shapes = {
            "directions": (k, n_obs),
            "mean": (n_obs,),
            "scale": (n_obs,),
            "a": (k, k),
            "b": (k, n_actions),
            "c": (k,),
            "r": (k, k),
            "q": (k, k),
            "y0": (k,),
            "p0": (k, k),
        }
        for name, shape in shapes.items():
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite with shape {shape}, got {value.shape}")
            object.__setattr__(self, name, value)
        if np.any(self.scale <= 0):
            raise ValueError("scale must be positive")
        for name in ("r", "q", "p0"):
            value = getattr(self, name)
            size = max(np.abs(value).max(), 1e-300)
            if not np.allclose(value, value.T, atol=1e-12 * size) or (
                np.linalg.eigvalsh(value).min() < -1e-12 * size
            ):
                raise ValueError(f"{name} must be a symmetric positive semi-definite matrix")

    @property
    def n_states(self) -> int:
        """The filter's dimension ``k``."""
        return len(self.directions)

    def steady_gain(self) -> Array:
        """The Kalman gain ``K`` (k, k) the filter converges to on a long episode.

        ``P (P + R)^-1`` with ``P`` the prior covariance of the filter's Riccati equation.
        """
        p = scipy.linalg.solve_discrete_are(self.a.T, np.eye(self.n_states), self.q, self.r)
        return p @ np.linalg.inv(p + self.r)

    def reconstruct(self, estimates: Any) -> Array:
        """The observations (B, n_obs) that estimates (B, k) stand for.

        The inverse of :meth:`measure` on the projection's span: noise-free, and the other
        directions at the data's mean.
        """
        return self.mean + self.scale * (np.asarray(estimates, np.float64) @ self.directions)

    def measure(self, observations: Any) -> Array:
        """The projections ``y`` (B, k) of finite observations (B, n_obs)."""
        obs = np.asarray(observations, np.float64)
        if obs.ndim != 2 or obs.shape[1] != len(self.mean) or not np.all(np.isfinite(obs)):
            raise ValueError(
                f"the observer needs finite observations of shape (B, {len(self.mean)}), got "
                f"{obs.shape}" + ("" if np.all(np.isfinite(obs)) else " with non-finite values")
            )
        return _project(obs, self.directions, self.mean, self.scale)

    def _correct(self, prior: Array, p_prior: Array, observations: Any) -> FilterState:
        gain = np.linalg.solve(p_prior + self.r, p_prior).transpose(0, 2, 1)  # P (P + R)^-1
        innovation = self.measure(observations) - prior
        estimate = prior + np.einsum("bij,bj->bi", gain, innovation)
        covariance = p_prior - gain @ p_prior
        return estimate, (covariance + covariance.transpose(0, 2, 1)) / 2

    def start(self, observations: Any) -> FilterState:
        """The filter state after the first observations (B, n_obs) of episodes."""
        n = len(observations)
        return self._correct(np.tile(self.y0, (n, 1)), np.tile(self.p0, (n, 1, 1)), observations)

    def advance(self, state: FilterState, actions: Any, observations: Any) -> FilterState:
        """The filter state after ``actions`` (B, n_actions, physical) and the next observations."""
        estimate, covariance = state
        u = np.asarray(actions, np.float64)
        if u.shape != (len(estimate), self.b.shape[1]) or not np.all(np.isfinite(u)):
            raise ValueError(
                f"the observer needs finite actions of shape ({len(estimate)}, "
                f"{self.b.shape[1]}), got {u.shape}"
            )
        prior = estimate @ self.a.T + u @ self.b.T + self.c
        p_prior = self.a @ covariance @ self.a.T + self.q
        return self._correct(prior, p_prior, observations)

    def prior(self, estimates: Any, actions: Any) -> Array:
        """The model's prediction ``a y + b u + c`` (B, k) of estimates under actions."""
        y, u = np.asarray(estimates, np.float64), np.asarray(actions, np.float64)
        return np.asarray(y @ self.a.T + u @ self.b.T + self.c, np.float64)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the observer as an ``.npz`` of float64 arrays (read back without pickle)."""
        arrays = {f.name: getattr(self, f.name) for f in fields(self)}
        atomic_write(Path(path), lambda handle: np.savez(handle, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> LinearObserver:
        """Read an observer written by :meth:`save` (never unpickling anything).

        Raises
        ------
        ValueError
            If the file is not such an observer (missing arrays, wrong shapes, non-finite
            values, a compressed or object member).
        """
        return cls(**read_fields(path, [f.name for f in fields(cls)], "an observer"))


def read_fields(path: str | os.PathLike[str], names: list[str], what: str) -> dict[str, Any]:
    """The arrays ``names`` of a filter's ``.npz`` (never unpickling anything).

    Raises
    ------
    ValueError
        If the file is not a plain uncompressed ``.npz`` (:func:`~symctl.artifacts.check_npz`)
        or lacks one of ``names``; ``what`` names the file's kind in the message.
    """
    try:
        check_npz(path)  # uncompressed members, no objects, no array larger than the file
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise ValueError(f"{path} is not {what}: {err}") from None
    missing = set(names) - set(arrays)
    if missing:
        raise ValueError(f"{path} is not {what}: it lacks {sorted(missing)}")
    return {name: arrays[name] for name in names}


def floor_eigenvalues(matrix: Array, floor: float) -> Array:
    """The symmetric part of ``matrix`` with its eigenvalues raised to at least ``floor``."""
    w, v = np.linalg.eigh((matrix + matrix.T) / 2)
    return (v * np.maximum(w, floor)) @ v.T


def fit_observer(
    buffer: TransitionBuffer,
    k: int,
    noise_std: float,
    process_floor: float = 0.03,
    conserved_mean: bool = False,
) -> LinearObserver:
    """Estimate a :class:`LinearObserver` of dimension ``k`` from a buffer's transitions.

    The directions are the persistent directions of the warm-up (of all data when none is
    marked warm-up). Warm-up data are never dropped from a buffer, so refits keep the
    coordinates a policy was trained on. ``noise_std`` is the sensor noise standard
    deviation. The eigenvalues of ``Q`` are at least ``max(process_floor, 1e-3)`` times the
    mean measurement noise variance: the residual covariance less the noise's share is a small
    difference of large numbers and misses the model's own error, which is not white, and
    with a ``Q`` near zero the filter's gain decays until it no longer follows a state its
    model drifts from (on Burgers FO the agents' extrapolation-window cost then grows
    several-fold; reports/ablations/paper-experiments.md). With ``conserved_mean`` the first
    direction is the observations' mean and the model keeps it exactly, ``y_0' = y_0 + b_0 u + c_0``
    (only ``b_0`` and ``c_0`` estimated, with the same instruments), as
    ``Architecture(conserved_mean=True)`` does in the surrogate.
    """
    if not (np.isfinite(process_floor) and process_floor >= 0):
        raise ValueError(f"process_floor must be a finite number >= 0, got {process_floor!r}")
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std!r}")
    exogenous = buffer.is_warmup if buffer.is_warmup.any() else np.ones(len(buffer), bool)
    directions, mean, scale = persistent_projection(
        buffer.observations[exogenous], buffer.next_observations[exogenous], k, conserved_mean
    )  # those of [ppo] projection = k

    def measure(observations: Array) -> Array:
        return _project(observations, directions, mean, scale)

    pairs = buffer.sequences(2)
    if len(pairs) < 2:
        raise ValueError("need two or more pairs of consecutive transitions to fit the model")
    prev, rows = pairs[:, 0], pairs[:, 1]
    y, u = measure(buffer.observations[rows]), buffer.actions[rows]
    y_next = measure(buffer.next_observations[rows])
    ones = np.ones((len(rows), 1))
    instruments = np.c_[
        measure(buffer.observations[prev]),
        buffer.actions[prev],
        u * exogenous[rows][:, None],  # a policy's action carries the observation's noise
        ones,
    ]
    coef = instrumental_fit(np.c_[y, u, ones], y_next, instruments)
    if conserved_mean:
        coef[:k, 0] = np.eye(k)[0]
        coef[k:, 0] = instrumental_fit(np.c_[u, ones], y_next[:, 0] - y[:, 0], instruments)
    a, b, c = coef[:k].T, coef[k:-1].T, coef[-1]
    r = (directions / scale**2) @ directions.T * noise_std**2
    noise = np.trace(r) / k if noise_std > 0 else 1e-6  # the mean measurement variance
    residual = y_next - (y @ a.T + u @ b.T + c)
    q = floor_eigenvalues(
        np.cov(residual.T).reshape(k, k) - r - a @ r @ a.T, max(process_floor, 1e-3) * noise
    )
    first = measure(buffer.observations[buffer.steps == 0])
    if len(first) < 2:
        raise ValueError("need the first observations of two or more episodes")
    p0 = floor_eigenvalues(np.cov(first.T).reshape(k, k) - r, 1e-3 * noise)
    return LinearObserver(directions, mean, scale, a, b, c, r, q, first.mean(0), p0)


def _project(observations: Any, directions: Array, mean: Array, scale: Array) -> Array:
    return ((np.asarray(observations, np.float64) - mean) / scale) @ directions.T


class ObserverVecEnv(VecEnvWrapper):
    """Present a ``[-1, 1]``-action ``VecEnv``'s observations as the observer's estimates.

    Parameters
    ----------
    venv : RescaleActions
        The env; the observer takes its actions in physical units.
    observer : Filter
    """

    def __init__(self, venv: RescaleActions, observer: Filter) -> None:
        if not isinstance(venv, RescaleActions):
            raise TypeError(f"ObserverVecEnv wraps a RescaleActions env, got {type(venv)}")
        space = spaces.Box(-np.inf, np.inf, (observer.n_states,), dtype=np.float32)
        super().__init__(venv, observation_space=space)
        self.observer, self.low, self.high = observer, venv.low, venv.high
        self.system = venv.venv  # what the rescaling wraps
        self.state: FilterState | None = None
        self.actions = np.zeros((venv.num_envs, len(venv.low)))

    def reset(self) -> VecEnvObs:
        """Reset the env and start every member's filter."""
        self.state = self.observer.start(np.asarray(self.venv.reset()))
        return self.state[0].astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        """Forward the actions, keeping the applied ones in physical units for the filter."""
        self.venv.step_async(actions)
        if isinstance(self.system, FeedbackVecEnv):  # residual actions: the feedback's sum
            self.actions = self.system.applied.copy()
        else:
            self.actions = to_physical(np.asarray(actions, np.float64), self.low, self.high)

    def step_wait(self) -> VecEnvStepReturn:
        """Step and filter; a finished member's terminal estimate goes to its ``info``."""
        assert self.state is not None, "reset the env before stepping it"
        obs, rewards, dones, infos = self.venv.step_wait()
        seen = np.array(obs, dtype=np.float64)
        ended = np.flatnonzero(dones)
        for i in ended:  # the step's own outcome, before the autoreset's first observation
            seen[i] = infos[i]["terminal_observation"]
        estimate, covariance = self.observer.advance(self.state, self.actions, seen)
        for i in ended:
            infos[i]["terminal_observation"] = estimate[i].astype(np.float32)
        if len(ended):
            restart = self.observer.start(np.asarray(obs)[ended])
            estimate[ended], covariance[ended] = restart
        self.state = (estimate, covariance)
        return estimate.astype(np.float32), rewards, dones, infos


def _filter_step(
    observer: Filter,
    obs: Array,
    state: tuple[FilterState, Array, Any] | None,
    episode_start: NDArray[np.bool_] | None,
) -> FilterState:
    """The filter state after ``obs``: started, or advanced by the previous action."""
    if state is None:
        return observer.start(obs)
    previous, actions, _ = state
    estimate, covariance = observer.advance(previous, actions, obs)
    if episode_start is not None and np.any(episode_start):
        starts = np.flatnonzero(episode_start)
        estimate[starts], covariance[starts] = observer.start(obs[starts])
    return estimate, covariance


class ObservedController:
    """A controller answering on the observer's estimate (the filter state in ``predict``).

    Parameters
    ----------
    policy : controller
        Acts on estimates ``(B, k)`` and answers in physical units
        (:class:`~symctl.rl.policy.PolicyController` of a policy trained on them).
    observer : Filter
    residual : Residual, optional
        The policy's actions are residuals on this feedback of the observation; the filter
        then advances with their sum, the applied action.
    """

    def __init__(self, policy: Any, observer: Filter, residual: Residual | None = None) -> None:
        self.policy, self.observer, self.residual = policy, observer, residual

    def _shown(self, estimate: Array) -> Array:
        """What the wrapped controller is given: the estimate itself."""
        return estimate

    def predict(
        self,
        observation: Array,
        state: tuple[FilterState, Array, Any] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, tuple[FilterState, Array, Any]]:
        """The wrapped controller's action on the filtered estimate.

        The state is the filter's, the last action and the wrapped controller's own state.
        """
        obs = np.atleast_2d(np.asarray(observation, dtype=np.float64))
        filtered = _filter_step(self.observer, obs, state, episode_start)
        inner = None if state is None else state[2]
        shown = self._shown(filtered[0])
        action, inner = self.policy.predict(shown, inner, episode_start, deterministic)
        action = np.asarray(action, dtype=np.float64).reshape(len(obs), -1)
        if self.residual is not None:
            action = self.residual(obs, action)
        return action, (filtered, action, inner)


class FilteredController(ObservedController):
    """A controller of the observation, given the observer's reconstruction of it instead.

    The model-based controllers of a run whose policy acts through an observer (the latent
    NMPC, the linear MPC, LQR) see the noise-free observation the filter's estimate stands
    for (:meth:`LinearObserver.reconstruct`) rather than the noisy one.

    Parameters
    ----------
    policy : controller
        Anything with SB3's ``predict`` on observations ``(B, n_obs)``, in physical units.
    observer : Filter
    """

    @property
    def n_failures(self) -> int:
        """The wrapped controller's solver failures (0 if it counts none)."""
        return int(getattr(self.policy, "n_failures", 0))

    def _shown(self, estimate: Array) -> Array:
        """The observation the estimate stands for."""
        return self.observer.reconstruct(estimate)


#: What :func:`policy_controller` answers.
TrainedController = PolicyController | PhaseController | ObservedController | ResidualController


def policy_controller(
    model: Any, task: PDETask, ppo: PPOConfig, observer: Filter | None = None
) -> TrainedController:
    """What a trained policy acts as on ``task``.

    In physical units, reading the phase it counts beside what it sees (``[ppo] phase``),
    behind its observer when the run has one, and with the feedback its residuals correct
    (``[ppo] feedback_gain``).
    """
    policy: Any = PolicyController(model, task.action_low, task.action_high)
    if ppo.phase:
        policy = PhaseController(policy, phase_scale(task))
    residual = residual_for(task, ppo.feedback_gain)
    if observer is not None:
        return ObservedController(policy, observer, residual)
    return policy if residual is None else ResidualController(policy, residual)
