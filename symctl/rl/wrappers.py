"""SB3 ``VecEnv`` wrappers of the training loop: action rescaling and interaction counting."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["InteractionCounter", "RescaleActions", "to_physical"]


def to_physical(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map actions in ``[-1, 1]`` to ``[low, high]`` (clipping first, as SB3 does)."""
    return low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (high - low)


class RescaleActions(VecEnvWrapper):
    """Present the actions of a physical-unit ``VecEnv`` as ``[-1, 1]`` (SB3's advice)."""

    def __init__(self, venv: VecEnv) -> None:
        space = venv.action_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"RescaleActions needs a Box action space, got {space}")
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        unit = spaces.Box(-1.0, 1.0, space.shape, dtype=np.float32)
        super().__init__(venv, action_space=unit)

    def step_async(self, actions: np.ndarray) -> None:
        """Forward the actions in physical units."""
        self.venv.step_async(to_physical(actions, self.low, self.high))

    def step_wait(self) -> VecEnvStepReturn:
        """The wrapped env's step."""
        return self.venv.step_wait()

    def reset(self) -> VecEnvObs:
        """The wrapped env's reset."""
        return self.venv.reset()


class InteractionCounter(VecEnvWrapper):
    """Count every env-step taken through this ``VecEnv`` (a step of B members counts B).

    Attributes
    ----------
    count : int
        Env-steps so far.
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        self.count = 0

    def step_wait(self) -> VecEnvStepReturn:
        """The wrapped env's step, counted."""
        self.count += self.num_envs
        return self.venv.step_wait()

    def reset(self) -> VecEnvObs:
        """The wrapped env's reset (not an interaction)."""
        return self.venv.reset()
