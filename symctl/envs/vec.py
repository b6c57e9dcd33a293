"""A stable-baselines3 ``VecEnv`` over a batched PDE task (one solver call per step).

SB3's conventions: a member that is done is reset within the same ``step``; its last
observation is in ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``
tells a time limit from a termination. ``seed(s)`` seeds member ``i`` with ``s + i`` at the
next ``reset``, as in SB3's ``DummyVecEnv``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from symctl.envs._base import BatchedPDE, PDETask, _check_options, _spaces, as_action

__all__ = ["PDEVecEnv"]


class PDEVecEnv(VecEnv):
    """``num_envs`` systems of ``task`` as an SB3 vectorised env.

    Parameters
    ----------
    task : PDETask
        The control problem.
    num_envs : int
        Batch size.
    controlgym_compat : bool
        ControlGym's pre-step observation and reward.
    """

    def __init__(self, task: PDETask, num_envs: int, controlgym_compat: bool = False) -> None:
        self.task = task
        observation_space, action_space = _spaces(task)
        super().__init__(num_envs, observation_space, action_space)
        self._batch = BatchedPDE(task, num_envs, controlgym_compat)
        self._actions: np.ndarray | None = None

    @property
    def n_diverged(self) -> int:
        """Episodes ended by a divergence since the env was built (all members).

        Wrappers (``VecEnvWrapper``) forward the attribute, so a training loop can read it
        through them and record it.
        """
        return self._batch.n_diverged

    def reset(self) -> np.ndarray:
        """Reset every member (with the seeds and options set by ``seed``/``set_options``)."""
        self._batch.seed(self._seeds)
        obs = np.empty((self.num_envs, self.task.n_obs))
        for i in range(self.num_envs):  # options may differ between members
            options = _check_options(self._options[i], ("initial_state",))
            obs[i] = self._batch.reset(np.array([i]), options.get("initial_state"))[0]
        self._reset_infos(range(self.num_envs))
        self._reset_seeds()
        self._reset_options()
        return obs

    def _reset_infos(self, rows: Any) -> None:
        for i in rows:
            self.reset_infos[i] = {"state": self._batch.states[i].copy(), "t": 0}

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions of the next ``step_wait``."""
        self._actions = as_action(actions, (self.num_envs, self.task.n_actions))

    def step_wait(self) -> VecEnvStepReturn:
        """Step all members in one solver call and reset those that are done."""
        out = self._batch.step(self._actions)
        obs, done = out["obs"], out["terminated"] | out["truncated"]
        states, steps = self._batch.states.copy(), self._batch.t.tolist()
        infos: list[dict[str, Any]] = [
            {"state": states[i], "t": steps[i], "diverged": bool(out["diverged"][i])}
            for i in range(self.num_envs)
        ]
        finished = np.flatnonzero(done)
        for i in finished:
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(out["truncated"][i] and not out["terminated"][i])
        if finished.size:  # one reset call for every member that is done
            obs[finished] = self._batch.reset(finished)
            self._reset_infos(finished)
        return obs, out["reward"], done, infos

    def close(self) -> None:
        """Nothing to release."""

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attributes of the task (the same object for every member); no render mode."""
        value = None if attr_name == "render_mode" else getattr(self.task, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Members share one task, so attributes cannot be set per member."""
        raise AttributeError(f"cannot set {attr_name!r}: members of a PDEVecEnv share one task")

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the task once per requested member."""
        method = getattr(self.task, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """Members are never wrapped by Gymnasium wrappers."""
        return [False for _ in self._indices(indices)]
