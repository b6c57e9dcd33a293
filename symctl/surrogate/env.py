"""The surrogate env: the real task's MDP with the latent model in place of the PDE solver.

:class:`SurrogateTask` is a :class:`~symctl.envs.PDETask` whose state is the latent state
:math:`z_x` and whose solver is the latent map, so the env layer's envs run it unchanged:
:func:`surrogate_vec_env` gives the SB3 ``VecEnv`` that PPO trains on (many members, one
batched torch call per step) and :func:`surrogate_env` a Gymnasium env. Against the real task
it keeps

- the observation and action spaces (SB3's ``set_env`` checks them), the action bounds, the
  episode length and the step counter;
- the reward: the real task's pure reward function on the decoded observation
  (:meth:`~symctl.envs.PDETask.observation_reward`, weighted for partial observation and
  indexed by the step counter for Navier--Stokes);
- the semantics: a latent state that is non-finite or leaves the latent bound, or that
  decodes to an observation that is non-finite or leaves the observation bound, ends the
  episode with ``info["diverged"]`` and the env layer's divergence penalty (never a NaN
  observation or reward). The latent bound is ``bound_factor`` times the largest ``|z|`` of
  the encoded initial observations (the latent region the data covers), the observation
  bound ``bound_factor`` times the largest ``|o|`` of the initial observations; the reward of
  a diverged state, which enters the penalty, is taken at its decoded observation clipped to
  the observation bound. So a model that blows up (a large Xi, a decoder that overflows)
  never hands PPO a reward or an observation beyond the data's scale, which SB3's float32
  buffers could not hold. The envs count these episodes (``n_diverged``), so a training loop
  can record how often the model blew up.

By default the decoded observation is what the policy sees: the model's prediction of the
*mean* observation, without the real sensors' noise. With ``observation_noise_std`` (the
Dyna loop passes the real task's own ``observation_noise_std`` when the config's
``[surrogate] observation_noise`` is on) the env adds Gaussian noise of that size to every
observation, as the real env does, so a policy trained on the surrogate learns how much to
trust one noisy observation: without it, PPO on the noise-free surrogate learns gains that
on the real, noisy sensors amplify the noise (Burgers: sensor noise 0.5 against a spatial
mean of about 0.04). The reward stays on the decoded prediction (the real reward is on the
true state, not on what the sensors report).

Episodes start from the encoded observations of a pool of real initial observations. The
task encodes the pool and sets the bound with the model as it is when the task is built:
after a refit moves the encoder, build a new one (the Dyna loop does, after every refit).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from symctl.envs._base import BatchedPDE, PDEEnv, PDETask, _as_float_array
from symctl.envs.vec import PDEVecEnv
from symctl.errors import InitialStateError
from symctl.surrogate.model import AESINDyC

__all__ = [
    "SurrogateSolver",
    "SurrogateTask",
    "initial_observations",
    "surrogate_env",
    "surrogate_vec_env",
]

Array = NDArray[np.float64]


class SurrogateSolver:
    """The latent map ``z' = Theta(z, phi_u(u)) Xi`` as a batched solver (numpy in and out)."""

    def __init__(self, model: AESINDyC) -> None:
        self.model = model

    def step(self, state: Array, action: Array) -> Array:
        """Next latent states ``(B, n_latent)`` of latent states and physical actions."""
        with torch.no_grad():
            z = torch.from_numpy(state.astype(np.float32))
            u = torch.from_numpy(action.astype(np.float32))
            return (
                self.model.latent_step(z, self.model.encode_control(u)).numpy().astype(np.float64)
            )


class SurrogateTask(PDETask):
    """A real task with its solver replaced by a fitted AE+SINDy-C model.

    Parameters
    ----------
    model : AESINDyC
        The fitted model; its observation and action widths must match ``task``.
    task : PDETask
        The real task (its spaces, bounds, episode length and observation reward are used).
    initial_observations : array_like, shape (N, n_obs)
        Pool of real initial observations; episodes start from their encodings.
    bound_factor : float
        Latent states beyond ``bound_factor * max |z_pool|`` and decoded observations beyond
        ``bound_factor * max |o_pool|`` (:attr:`observation_bound`) count as diverged.
    observation_noise_std : float
        Standard deviation of the Gaussian sensor noise added to every observation the env
        returns (0: the decoded prediction itself).
    episode_steps : int, optional
        Length of an episode (default: the real task's).
    """

    def __init__(
        self,
        model: AESINDyC,
        task: PDETask,
        initial_observations: Any,
        bound_factor: float = 10.0,
        observation_noise_std: float = 0.0,
        episode_steps: int | None = None,
    ) -> None:
        arch = model.architecture
        if (arch.n_obs, arch.n_actions) != (task.n_obs, task.n_actions):
            raise ValueError(
                f"the model maps {arch.n_obs} observations and {arch.n_actions} actions; the "
                f"task has {task.n_obs} and {task.n_actions}"
            )
        pool = np.asarray(initial_observations, dtype=np.float64)
        if pool.ndim != 2 or pool.shape[1] != task.n_obs or len(pool) == 0:
            raise ValueError(
                f"initial_observations must have shape (N >= 1, {task.n_obs}), got {pool.shape}"
            )
        if not np.all(np.isfinite(pool)):
            raise ValueError("initial_observations must be finite")
        if not (np.isfinite(bound_factor) and bound_factor > 0):
            raise ValueError(f"bound_factor must be a positive finite number, got {bound_factor}")
        if not (np.isfinite(observation_noise_std) and observation_noise_std >= 0):
            raise ValueError(
                f"observation_noise_std must be a finite number >= 0, got {observation_noise_std}"
            )
        self.model, self.real_task = model, task
        self.solver = SurrogateSolver(model)
        with torch.no_grad():
            self.initial_latents = (
                model.encode(torch.from_numpy(pool.astype(np.float32))).double().numpy()
            )
        if not np.all(np.isfinite(self.initial_latents)):
            raise InitialStateError(
                "the model encodes the initial observations to non-finite latent states; "
                "its encoder is broken (refit it)"
            )
        self.state_shape = (arch.n_latent_state,)
        self.n_obs = task.n_obs
        self.action_low, self.action_high = task.action_low, task.action_high
        if episode_steps is not None and (isinstance(episode_steps, bool) or episode_steps < 1):
            raise ValueError(f"episode_steps must be a positive integer, got {episode_steps!r}")
        self.episode_steps = task.episode_steps if episode_steps is None else int(episode_steps)
        self.observation_noise_std = float(observation_noise_std)
        self.divergence_bound = float(bound_factor * max(np.abs(self.initial_latents).max(), 1e-6))
        self.observation_bound = float(bound_factor * max(np.abs(pool).max(), 1e-6))
        if np.any(self.diverged(self.initial_latents)):
            raise InitialStateError(
                "the model decodes the encoded initial observations to non-finite values or "
                f"beyond the observation bound {self.observation_bound:.3g}; its decoder is "
                "broken (refit it)"
            )

    def diverged(self, state: Array) -> NDArray[np.bool_]:
        """Which latent states ``(B, n_latent)`` have diverged.

        Non-finite states, states beyond the latent bound and states that decode to
        observations beyond :attr:`observation_bound` (or non-finite ones) count.
        """
        out = super().diverged(state)
        if not out.all():
            with np.errstate(invalid="ignore", over="ignore"):
                decoded = self.observe(np.where(out[:, None], 0.0, state))
                out |= ~(np.abs(decoded) <= self.observation_bound).all(axis=1)  # NaN: True
        return out

    def observe(self, state: Array) -> Array:
        """Decoded observations ``(B, n_obs)`` of latent states ``(B, n_latent)``."""
        with torch.no_grad():
            return self.model.decode(torch.from_numpy(state.astype(np.float32))).double().numpy()

    def reward(self, state: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """The real task's observation reward on the decoded prediction.

        The decoded observation is clipped to :attr:`observation_bound`, which changes
        nothing for states that have not diverged and keeps the reward of a diverged one
        (part of the divergence penalty) on the data's scale.
        """
        with np.errstate(invalid="ignore", over="ignore"):
            obs = np.clip(self.observe(state), -self.observation_bound, self.observation_bound)
        return self.real_task.observation_reward(obs, action, t)

    def observation_reward(self, obs: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """The real task's observation reward."""
        return self.real_task.observation_reward(obs, action, t)

    def initial_state(self, value: Any) -> Array:
        """The latent state of a given real observation ``(n_obs,)``: episodes start from data.

        (So ``reset(options={"initial_state": obs})`` takes an observation, as the real env's
        first observation, not a latent vector; the env then shows its reconstruction.)
        """
        obs = _as_float_array(value, InitialStateError, "initial_state", (self.n_obs,))
        if obs.shape != (self.n_obs,) or not np.all(np.isfinite(obs)):
            raise InitialStateError(
                f"initial_state must be a finite observation of shape ({self.n_obs},), "
                f"got {obs.shape}"
            )
        with torch.no_grad():
            z = self.model.encode(torch.from_numpy(obs[None].astype(np.float32))).double().numpy()
        if self.diverged(z)[0]:
            raise InitialStateError(
                "initial_state encodes to a latent state beyond the surrogate's bound "
                f"{self.divergence_bound:.3g}, or decodes beyond its observation bound "
                f"{self.observation_bound:.3g}: it is outside the data"
            )
        return z[0]

    def sample_initial_state(self, rng: np.random.Generator) -> Array:
        """The encoding of a random observation of the pool."""
        return self.initial_latents[rng.integers(len(self.initial_latents))].copy()


def initial_observations(
    task: PDETask, n: int, seed: int | None = None, noisy: bool = True
) -> Array:
    """``n`` observations of initial states drawn from the real task's distribution.

    Each is the first observation of an episode, noisy as the real env returns it, or with
    ``noisy=False`` the noise-free observation of the same initial state (for a surrogate
    env that adds the sensor noise itself, whose episodes should start from the states, not
    from states displaced by one draw of the noise); the pool a :class:`SurrogateTask`
    starts its episodes from.
    """
    batch = BatchedPDE(task, n)
    batch.seed([None if seed is None else seed + i for i in range(n)])
    first = batch.reset()
    return first if noisy else task.observe(batch.states)


def surrogate_vec_env(
    model: AESINDyC, task: PDETask, initial_observations: Any, num_envs: int, **kwargs: Any
) -> PDEVecEnv:
    """An SB3 ``VecEnv`` of ``num_envs`` members on the surrogate (see :class:`SurrogateTask`)."""
    return PDEVecEnv(SurrogateTask(model, task, initial_observations, **kwargs), num_envs)


def surrogate_env(
    model: AESINDyC, task: PDETask, initial_observations: Any, **kwargs: Any
) -> PDEEnv:
    """A Gymnasium env of one member on the surrogate."""
    return PDEEnv(SurrogateTask(model, task, initial_observations, **kwargs))
