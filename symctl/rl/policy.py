"""PPO as the paper configured it, and a trained policy behind the controller protocol.

With ``PPOConfig(projection=k)`` the actor and the critic do not see the raw observation but
its projection onto ``k`` persistent directions of real data (:class:`PersistentProjection`,
filled by :func:`set_projection` from :func:`persistent_projection`): a fixed, linear
denoising of the sensors. On Burgers, where 256 sensors with noise 0.5 observe a spatial
mean of about 0.04, PPO on the raw observation has to learn to average the noise away from
a weak reward signal, and its weights on the noise directions wander; on the two persistent
directions it learns a usable feedback within a few updates.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv

from symctl.config import PPOConfig
from symctl.rl.wrappers import to_physical
from symctl.surrogate.init import mean_direction, persistent_directions

__all__ = [
    "PAPER_PARAMETER_COUNTS",
    "PersistentProjection",
    "PolicyController",
    "make_ppo",
    "parameter_counts",
    "persistent_projection",
    "set_projection",
]

PAPER_PARAMETER_COUNTS = {"burgers-po": 13_705, "burgers-fo": 66_953, "ns": 226_306}
"""Trainable parameters of the paper's PPO (RLlib), actor and critic, without the log-std."""


class PersistentProjection(BaseFeaturesExtractor):
    """Policy features: the normalised observation projected onto ``k`` fixed directions.

    ``features = ((obs - mean) / scale) @ directions.T``. The directions, mean and scale are
    buffers, not parameters: PPO does not train them, the policy's ``state_dict`` saves
    them, and they start as zeros (no features) until :func:`set_projection` fills them.
    The last ``n_passed`` entries of the observation (the phase of ``[ppo] phase``) are not
    projected but passed on after the ``k`` features: ``features_dim = k + n_passed``.
    """

    directions: torch.Tensor
    mean: torch.Tensor
    scale: torch.Tensor

    def __init__(self, observation_space: spaces.Box, n_directions: int, n_passed: int = 0) -> None:
        super().__init__(observation_space, features_dim=n_directions + n_passed)
        self.n_projected = int(np.prod(observation_space.shape)) - n_passed
        if n_passed < 0 or self.n_projected < 1:
            raise ValueError(
                f"cannot pass on {n_passed} of the {self.n_projected + n_passed} observations"
            )
        self.register_buffer("directions", torch.zeros(n_directions, self.n_projected))
        self.register_buffer("mean", torch.zeros(self.n_projected))
        self.register_buffer("scale", torch.ones(self.n_projected))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """The features ``(B, k + n_passed)`` of a batch of observations."""
        flat = observations.flatten(1)
        projected = ((flat[:, : self.n_projected] - self.mean) / self.scale) @ self.directions.T
        return torch.cat([projected, flat[:, self.n_projected :]], dim=1)


def persistent_projection(
    observations: Any, next_observations: Any, k: int, conserved_mean: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Directions ``(k, n_obs)``, mean and scale of a projection estimated from transitions.

    The observations are standardised with their mean and standard deviation, and the
    directions are the ``k`` leading persistent directions of the standardised transitions
    (:func:`~symctl.surrogate.init.persistent_directions`, in which sensor noise cancels).
    With ``conserved_mean`` the first direction is the observations' mean
    (:func:`~symctl.surrogate.init.mean_direction`) and the others are orthogonal to it.
    """
    x = np.asarray(observations, dtype=np.float64)
    x_next = np.asarray(next_observations, dtype=np.float64)
    if x.ndim != 2 or x.shape != x_next.shape or len(x) < 2 or not 1 <= k <= x.shape[1]:
        raise ValueError(
            f"need two arrays (N >= 2, n_obs) of the same shape and 1 <= k <= n_obs, got "
            f"{x.shape}, {x_next.shape} and k = {k}"
        )
    # the floor of Autoencoder.set_normalisation, in float64 numpy (whose sums the projected
    # presets' measured runs used; torch's differ in the last bits, and PPO amplifies them)
    mean, std = x.mean(0), x.std(0)
    scale = np.maximum(std, 1e-3 * std.mean() if std.mean() > 0 else 1.0)
    conserved = mean_direction(scale) if conserved_mean else None
    directions = persistent_directions((x - mean) / scale, (x_next - mean) / scale, k, conserved)
    return directions, mean, scale


@torch.no_grad()
def set_projection(model: PPO, directions: Any, mean: Any, scale: Any) -> None:
    """Fill the :class:`PersistentProjection` of a PPO model built with ``projection = k``."""
    extractor = model.policy.features_extractor
    if not isinstance(extractor, PersistentProjection):
        raise TypeError("the policy has no PersistentProjection (PPOConfig.projection = 0)")
    for name, value in (("directions", directions), ("mean", mean), ("scale", scale)):
        buffer = getattr(extractor, name)
        tensor = torch.as_tensor(np.asarray(value), dtype=buffer.dtype)
        if tensor.shape != buffer.shape:
            raise ValueError(f"{name} must have shape {tuple(buffer.shape)}, got {tensor.shape}")
        buffer.copy_(tensor)


def make_ppo(config: PPOConfig, env: VecEnv, seed: int | None, verbose: int = 0) -> PPO:
    """SB3 PPO with one tanh hidden layer of ``config.hidden`` units for actor and critic.

    ``env`` must present actions in ``[-1, 1]`` (:class:`~symctl.rl.wrappers.RescaleActions`)
    and have ``config.n_envs`` members. A ``seed`` seeds the policy and, as SB3 does, the
    global RNGs and ``env``; None leaves them alone (for rebuilding a saved policy). With
    ``config.projection = k`` actor and critic share a :class:`PersistentProjection` of ``k``
    features, to be filled with :func:`set_projection` before training (with
    ``config.observer`` the env's observations are already the ``k`` filtered estimates:
    :class:`~symctl.rl.observer.ObserverVecEnv`). With ``config.phase`` the env's
    observations end with the phase (:class:`~symctl.rl.wrappers.PhaseVecEnv`), which the
    projection passes on unprojected.
    """
    if env.num_envs != config.n_envs:
        raise ValueError(f"PPO is configured for {config.n_envs} envs, the env has {env.num_envs}")
    policy_kwargs: dict[str, Any] = {
        "net_arch": {"pi": [config.hidden], "vf": [config.hidden]},
        "activation_fn": torch.nn.Tanh,
        "log_std_init": config.log_std_init,
    }
    policy = "MlpPolicy"
    if config.projection and not config.observer:
        policy_kwargs["features_extractor_class"] = PersistentProjection
        policy_kwargs["features_extractor_kwargs"] = {
            "n_directions": config.projection,
            "n_passed": int(config.phase),
        }
    return PPO(
        policy,
        env,
        learning_rate=config.learning_rate,
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        clip_range=config.clip_range,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs=policy_kwargs,
        seed=seed,
        device="cpu",
        verbose=verbose,
    )


def parameter_counts(model: PPO) -> dict[str, int]:
    """Trainable parameters of a PPO policy: all, and without the state-independent log-std."""
    total = sum(p.numel() for p in model.policy.parameters() if p.requires_grad)
    log_std = model.policy.log_std.numel() if hasattr(model.policy, "log_std") else 0
    return {"sb3": total, "without_log_std": total - log_std}


class PolicyController:
    """A PPO policy trained on ``[-1, 1]`` actions, answering ``predict`` in physical units.

    Parameters
    ----------
    model : PPO
        The trained model.
    low, high : array_like, shape (n_actions,)
        Physical action bounds of the env the policy acts on.
    """

    def __init__(self, model: PPO, low: Any, high: Any) -> None:
        self.model = model
        self.low = np.asarray(low, dtype=np.float64)
        self.high = np.asarray(high, dtype=np.float64)

    def predict(
        self,
        observation: NDArray[np.float64],
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float64], Any]:
        """The policy's actions (its mean when ``deterministic``), in physical units."""
        obs = np.asarray(observation, dtype=np.float32)
        action, state = self.model.predict(obs, state, episode_start, deterministic)
        return to_physical(np.asarray(action, dtype=np.float64), self.low, self.high), state
