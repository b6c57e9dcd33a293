"""SB3 ``VecEnv`` wrappers of the training loop: rescaling, residuals, the phase, counting.

A *residual* policy (``[ppo] feedback_gain = k > 0``, residual policy learning) does not
command the actuators itself: its action ``r`` is added to a fixed feedback ``f`` of the
observation, ``u = clip(f(y) + r)``, here the proportional controller of gain ``k``. A
policy whose action is zero is that controller; what PPO learns is a correction of it.
:class:`Residual` is the map, :class:`FeedbackVecEnv` applies it inside an env (PPO's) and
:class:`ResidualController` around a controller (the real data collection, the evaluation).

On a task whose reward changes with the step index (Navier--Stokes: the reference flow
:math:`U^{ref}_t`), ``[ppo] phase = true`` appends the phase ``t / T`` of the episode to
what the policy sees, ``T`` the task's :attr:`~symctl.envs.PDETask.phase_steps`:
:class:`PhaseVecEnv` inside PPO's env, reading the step index the env reports (the
surrogate env counts its own), and :class:`PhaseController` around a controller, counting
its steps from ``episode_start`` (the real data collection, the evaluation, a saved run).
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
    "PhaseController",
    "PhaseVecEnv",
    "RescaleActions",
    "Residual",
    "ResidualController",
    "phase_scale",
    "residual_for",
    "to_physical",
    "with_phase",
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


def phase_scale(task: PDETask) -> int:
    """The scale ``T`` of the phase ``t / T`` on a task (its ``phase_steps``).

    Raises
    ------
    ValueError
        If the task is time-invariant (``phase_steps`` is None): it has no phase to show.
    """
    if task.phase_steps is None:
        raise ValueError(
            f"[ppo] phase = true shows the policy the phase of a time-varying task; "
            f"{type(task).__name__} is time-invariant (its phase_steps is None)"
        )
    return int(task.phase_steps)


def with_phase(observations: Any, t: Any, steps: int) -> NDArray[np.float64]:
    """Observations ``(B, n)`` with the phase of step indices ``t`` ``(B,)`` appended.

    Returns an array ``(B, n + 1)`` whose last column is ``t / steps``.
    """
    obs = np.asarray(observations, np.float64)
    return np.c_[obs, np.asarray(t, np.float64).reshape(len(obs)) / steps]


class PhaseVecEnv(VecEnvWrapper):
    """Append the phase ``t / steps`` of each member's episode to a ``VecEnv``'s observations.

    ``t`` is the step index the base env reports (``info["t"]`` after a step, 0 after a
    reset): an observation reached after ``t`` steps carries ``t / steps``. A finished
    member's terminal observation carries its last step's phase, and the observation that
    replaces it, the next episode's first, carries 0.

    Parameters
    ----------
    venv : VecEnv
        Flat ``Box`` observations; its base env reports ``info["t"]``
        (:class:`~symctl.envs.vec.PDEVecEnv`, of the real task or of the surrogate).
    steps : int
        The phase's scale ``T`` (the task's :attr:`~symctl.envs.PDETask.phase_steps`).
    """

    def __init__(self, venv: VecEnv, steps: int) -> None:
        shown = venv.observation_space
        if not isinstance(shown, spaces.Box) or len(shown.shape) != 1:
            raise TypeError(f"PhaseVecEnv needs flat Box observations, got {shown}")
        if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        self.steps, self.dtype = int(steps), shown.dtype
        space = spaces.Box(-np.inf, np.inf, (shown.shape[0] + 1,), dtype=shown.dtype)
        super().__init__(venv, observation_space=space)

    def reset(self) -> VecEnvObs:
        """Reset; every first observation with phase 0."""
        obs = np.asarray(self.venv.reset())
        return with_phase(obs, np.zeros(len(obs)), self.steps).astype(self.dtype)

    def step_wait(self) -> VecEnvStepReturn:
        """Step; each observation with the phase of its step."""
        obs, rewards, dones, infos = self.venv.step_wait()
        t = np.array([info["t"] for info in infos], dtype=np.float64)
        for i in np.flatnonzero(dones):
            terminal = np.asarray(infos[i]["terminal_observation"])[None]
            infos[i]["terminal_observation"] = with_phase(terminal, t[i], self.steps)[0].astype(
                self.dtype
            )
        t[np.asarray(dones, dtype=bool)] = 0.0  # reset within the step: a first observation
        return with_phase(obs, t, self.steps).astype(self.dtype), rewards, dones, infos


class PhaseController:
    """A controller of observations with the phase appended, counting its own steps.

    ``predict``'s state is the step index of each member's episode, ``(B,)`` int64, and the
    wrapped controller's state: a member's count restarts at 0 where ``episode_start`` is set
    (and for all when the state is None), and advances by one per call.

    Parameters
    ----------
    policy : controller
        SB3's ``predict`` on observations ``(B, n + 1)`` whose last entry is the phase.
    steps : int
        The phase's scale ``T`` (the task's :attr:`~symctl.envs.PDETask.phase_steps`).
    """

    def __init__(self, policy: Any, steps: int) -> None:
        if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        self.policy, self.steps = policy, int(steps)

    def predict(
        self,
        observation: Any,
        state: tuple[NDArray[np.int64], Any] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float64], tuple[NDArray[np.int64], Any]]:
        """The wrapped controller's action on the observation and its phase."""
        obs = np.atleast_2d(np.asarray(observation, np.float64))
        t, inner = (np.zeros(len(obs), np.int64), None) if state is None else state
        if len(t) != len(obs):
            raise ValueError(f"the state counts {len(t)} members, the observation has {len(obs)}")
        if episode_start is not None:
            t = np.where(np.asarray(episode_start, dtype=bool).reshape(len(obs)), 0, t)
        shown = with_phase(obs, t, self.steps)
        action, inner = self.policy.predict(shown, inner, episode_start, deterministic)
        action = np.asarray(action, np.float64)
        return (action[0] if np.ndim(observation) == 1 else action), (t + 1, inner)
