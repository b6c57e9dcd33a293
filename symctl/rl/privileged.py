r"""A critic that sees the surrogate's own state (``[ppo] privileged_critic``).

PPO's critic only has to be good where PPO trains, and a Dyna agent trains on the surrogate,
whose state is known exactly: its latent state :math:`z`. On Burgers the actor sees the
Kalman filter's estimate :math:`\hat y` of noisy sensors, and a critic on :math:`\hat y`
explains none of the returns' variance (SB3's ``train/explained_variance`` stays at 0 in
every Burgers run), so the advantages are the returns less a constant. With the privileged
critic PPO's observation in the surrogate env is :math:`(\hat y, z)`; the actor reads the
first part and the critic both (an asymmetric actor--critic, Pinto et al. 2017). The actor
is unchanged: on the real env, where nobody knows :math:`z`, the policy runs on
:math:`\hat y` and zeros stand in for the state it never reads
(:class:`~symctl.rl.policy.PolicyController`). Measured on Burgers PO, the explained
variance stays at 0 with it too (reports/ablations/paper-experiments.md, "Beyond the paper: residual
policies, PPO's critic, and what the surrogate gets wrong").
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["PrivilegedCriticPolicy", "PrivilegedStateVecEnv"]


class PrivilegedStateVecEnv(VecEnvWrapper):
    """Append the wrapped env's true state (``info["state"]``, flattened) to its observations.

    Parameters
    ----------
    venv : VecEnv
        The env PPO trains on; its base env reports the state in ``info["state"]`` and in
        ``reset_infos`` (a :class:`~symctl.envs.vec.PDEVecEnv`, here of the surrogate).
    n_state : int
        Size of the state.
    """

    def __init__(self, venv: VecEnv, n_state: int) -> None:
        shown = venv.observation_space
        if not isinstance(shown, spaces.Box) or len(shown.shape) != 1:
            raise TypeError(f"PrivilegedStateVecEnv needs flat Box observations, got {shown}")
        self.n_shown, self.n_state = int(shown.shape[0]), int(n_state)
        space = spaces.Box(-np.inf, np.inf, (self.n_shown + self.n_state,), dtype=np.float32)
        super().__init__(venv, observation_space=space)

    def _states(self, infos: list[dict[str, Any]]) -> np.ndarray:
        states = np.array([np.ravel(info["state"]) for info in infos], dtype=np.float64)
        if states.shape != (self.num_envs, self.n_state):
            raise ValueError(
                f"the env's states have shape {states.shape[1:]}, not ({self.n_state},)"
            )
        return states

    def _joined(self, obs: Any, states: np.ndarray) -> np.ndarray:
        return np.c_[np.asarray(obs, np.float64), states].astype(np.float32)

    def reset(self) -> VecEnvObs:
        """Reset; the first observations with the first states."""
        obs = self.venv.reset()
        return self._joined(obs, self._states(self.venv.unwrapped.reset_infos))

    def step_wait(self) -> VecEnvStepReturn:
        """Step; a finished member's terminal observation with its terminal state."""
        obs, rewards, dones, infos = self.venv.step_wait()
        states = self._states(infos)  # after the step: a finished member's terminal state
        for i in np.flatnonzero(dones):
            terminal = infos[i]["terminal_observation"]
            infos[i]["terminal_observation"] = self._joined(terminal[None], states[i : i + 1])[0]
        if np.any(dones):  # the next episodes' first states
            restarted = self._states(self.venv.unwrapped.reset_infos)
            states[dones] = restarted[dones]
        return self._joined(obs, states), rewards, dones, infos


class _SplitNetworks(torch.nn.Module):
    """Actor on the first ``n_actor`` features, critic on all of them (one tanh layer each)."""

    def __init__(self, n_features: int, n_actor: int, hidden: int) -> None:
        super().__init__()
        self.n_actor = n_actor
        self.latent_dim_pi = self.latent_dim_vf = hidden
        self.policy_net = torch.nn.Sequential(torch.nn.Linear(n_actor, hidden), torch.nn.Tanh())
        self.value_net = torch.nn.Sequential(torch.nn.Linear(n_features, hidden), torch.nn.Tanh())

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actor's and the critic's latent features."""
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        """The actor's latent features: of the observation part only."""
        return self.policy_net(features[:, : self.n_actor])

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        """The critic's latent features: of the observation and the state."""
        return self.value_net(features)


class PrivilegedCriticPolicy(ActorCriticPolicy):
    """SB3's actor--critic with the actor restricted to the first ``n_actor`` observations.

    Parameters
    ----------
    n_actor : int
        Observations the actor reads (the rest, the privileged state, only the critic does).
    hidden : int
        Units of the one tanh hidden layer of actor and critic.
    *args, **kwargs
        Those of ``ActorCriticPolicy`` (``net_arch`` is not used).
    """

    def __init__(self, *args: Any, n_actor: int, hidden: int, **kwargs: Any) -> None:
        self.n_actor, self.hidden = int(n_actor), int(hidden)
        super().__init__(*args, **kwargs)

    @property
    def n_privileged(self) -> int:
        """Observations only the critic reads."""
        return int(self.features_dim) - self.n_actor

    def _build_mlp_extractor(self) -> None:
        if not 1 <= self.n_actor < self.features_dim:
            raise ValueError(
                f"n_actor must lie in [1, {self.features_dim - 1}] (of {self.features_dim} "
                f"observations), got {self.n_actor}"
            )
        # SB3 calls the extractor's forward, forward_actor and forward_critic and reads its
        # latent_dim_pi and latent_dim_vf (its documented way to custom networks)
        self.mlp_extractor = _SplitNetworks(  # type: ignore[assignment]
            self.features_dim, self.n_actor, self.hidden
        )
