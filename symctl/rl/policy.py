"""PPO as the paper configured it, and a trained policy behind the controller protocol."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from symctl.config import PPOConfig
from symctl.rl.wrappers import to_physical

__all__ = ["PAPER_PARAMETER_COUNTS", "PolicyController", "make_ppo", "parameter_counts"]

PAPER_PARAMETER_COUNTS = {"burgers-po": 13_705, "burgers-fo": 66_953, "ns": 226_306}
"""Trainable parameters of the paper's PPO (RLlib), actor and critic, without the log-std."""


def make_ppo(config: PPOConfig, env: VecEnv, seed: int | None, verbose: int = 0) -> PPO:
    """SB3 PPO with one tanh hidden layer of ``config.hidden`` units for actor and critic.

    ``env`` must present actions in ``[-1, 1]`` (:class:`~symctl.rl.wrappers.RescaleActions`)
    and have ``config.n_envs`` members. A ``seed`` seeds the policy and, as SB3 does, the
    global RNGs and ``env``; None leaves them alone (for rebuilding a saved policy).
    """
    if env.num_envs != config.n_envs:
        raise ValueError(f"PPO is configured for {config.n_envs} envs, the env has {env.num_envs}")
    return PPO(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        clip_range=config.clip_range,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs={
            "net_arch": {"pi": [config.hidden], "vf": [config.hidden]},
            "activation_fn": torch.nn.Tanh,
            "log_std_init": config.log_std_init,
        },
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
        action, state = self.model.predict(
            np.asarray(observation, dtype=np.float32), state, episode_start, deterministic
        )
        return to_physical(np.asarray(action, dtype=np.float64), self.low, self.high), state
