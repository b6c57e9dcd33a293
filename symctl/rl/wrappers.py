"""SB3 ``VecEnv`` wrappers of the training loop: rescaling, residuals, interaction counting.

A *residual* policy (``[ppo] feedback_gain = k > 0``, residual policy learning) does not
command the actuators itself: its action ``r`` is added to a fixed feedback ``f`` of the
observation, ``u = clip(f(y) + r)``, here the proportional controller of gain ``k``. A
policy whose action is zero is that controller; what PPO learns is a correction of it.
:class:`Residual` is the map, :class:`FeedbackVecEnv` applies it inside an env (PPO's) and
:class:`ResidualController` around a controller (the real data collection, the evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from symctl.controllers import ProportionalController
from symctl.envs import PDETask

__all__ = [
    "FeedbackVecEnv",
    "InteractionCounter",
    "RescaleActions",
    "Residual",
    "ResidualController",
    "ScaleRewards",
    "residual_for",
    "to_physical",
]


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


class ScaleRewards(VecEnvWrapper):
    """Multiply a ``VecEnv``'s rewards by a positive constant (``[ppo] reward_scale``).

    What PPO trains on; a positive scale leaves the optimal policy as it is and brings the
    critic's targets to another scale (Burgers: from thousands to order one).
    """

    def __init__(self, venv: VecEnv, scale: float) -> None:
        if not scale > 0:
            raise ValueError(f"the reward scale must be positive, got {scale!r}")
        super().__init__(venv)
        self.scale = float(scale)

    def reset(self) -> VecEnvObs:
        """The wrapped env's reset."""
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        """The wrapped env's step, its rewards scaled."""
        obs, rewards, dones, infos = self.venv.step_wait()
        return obs, rewards * self.scale, dones, infos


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


@dataclass(frozen=True, eq=False)
class Residual:
    """``u = clip(feedback(y) + r, low, high)``: a residual action ``r`` on a fixed feedback.

    Attributes
    ----------
    feedback : StatelessController
        The fixed feedback of the observation (its ``act`` on a batch ``(B, n_obs)``).
    low, high : ndarray, shape (n_actions,)
        Physical action bounds (the env's; the residual has the same).
    """

    feedback: Any
    low: NDArray[np.float64]
    high: NDArray[np.float64]

    def __call__(self, observations: Any, residuals: Any) -> NDArray[np.float64]:
        """The applied actions ``(B, n_actions)`` for observations and residuals."""
        obs = np.atleast_2d(np.asarray(observations, np.float64))
        total = self.feedback.act(obs) + np.asarray(residuals, np.float64).reshape(len(obs), -1)
        return np.clip(total, self.low, self.high)


def residual_for(task: PDETask, gain: float) -> Residual | None:
    """The residual map of ``[ppo] feedback_gain = gain`` on a Burgers task (None for 0)."""
    if not gain:
        return None
    feedback = ProportionalController.for_task(task, gain)
    low, high = (np.asarray(bound, np.float64) for bound in (task.action_low, task.action_high))
    return Residual(feedback, low, high)


class FeedbackVecEnv(VecEnvWrapper):
    """A physical-action ``VecEnv`` whose actions are residuals on a fixed feedback.

    The feedback acts on the observation the env returned last (after an episode's end:
    the next episode's first one, the observation the action answers).

    Attributes
    ----------
    applied : ndarray, shape (num_envs, n_actions)
        The actions last sent to the wrapped env (what its system received).
    """

    def __init__(self, venv: VecEnv, residual: Residual) -> None:
        super().__init__(venv)
        self.residual = residual
        self.observations: np.ndarray | None = None
        self.applied = np.zeros((venv.num_envs, len(residual.low)))

    def reset(self) -> VecEnvObs:
        """The wrapped env's reset (its observations kept for the feedback)."""
        self.observations = np.asarray(self.venv.reset())
        return self.observations

    def step_async(self, actions: np.ndarray) -> None:
        """Send the feedback plus the residuals ``actions`` (physical units)."""
        assert self.observations is not None, "reset the env before stepping it"
        self.applied = self.residual(self.observations, actions)
        self.venv.step_async(self.applied)

    def step_wait(self) -> VecEnvStepReturn:
        """The wrapped env's step (its observations kept for the feedback)."""
        obs, rewards, dones, infos = self.venv.step_wait()
        self.observations = np.asarray(obs)
        return obs, rewards, dones, infos


class ResidualController:
    """A controller of residuals (``policy``) with the feedback they correct added.

    Parameters
    ----------
    policy : controller
        SB3's ``predict`` on observations ``(B, n_obs)``, answering residuals in physical
        units.
    residual : Residual
    """

    def __init__(self, policy: Any, residual: Residual) -> None:
        self.policy, self.residual = policy, residual

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float64], Any]:
        """The applied actions; the state is the policy's."""
        obs = np.atleast_2d(np.asarray(observation, np.float64))
        action, state = self.policy.predict(obs, state, episode_start, deterministic)
        applied = self.residual(obs, action)
        return (applied[0] if np.ndim(observation) == 1 else applied), state
