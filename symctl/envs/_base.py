"""The env layer: a task protocol over a batched solver, and the Gymnasium envs built on it.

A PDE becomes a symctl env by implementing :class:`PDETask` (see ``docs/custom-pde.md`` for a
worked example with the heat equation). Three envs are built from one task:

- :class:`PDEEnv`, a ``gymnasium.Env`` (one system);
- :class:`VectorPDEEnv`, a ``gymnasium.vector.VectorEnv`` stepping all ``B`` systems in one
  solver call (Gymnasium 1.x next-step autoreset);
- :class:`symctl.envs.vec.PDEVecEnv`, a stable-baselines3 ``VecEnv`` (same-step reset).

All three share :class:`BatchedPDE`, which owns the MDP semantics:

- ``step(a_t)`` returns the observation of the state reached after the action and the reward
  of that transition. With ``controlgym_compat=True`` it returns ControlGym's pre-step
  observation and a reward on the pre-step state instead.
- The time limit is ``truncated``; a divergence (a non-finite state or ``max |x|`` above the
  task's ``divergence_bound``) is ``terminated`` with ``info["diverged"] = True``. The state
  then stays at the last finite state (``info["state"]`` reports it) and the observation
  observes it. The reward of that step is the *divergence penalty*: every remaining step of
  the episode, this one included, charged at the worst of the episode's rewards so far, the
  reward of the last finite state and that of the diverged state (where finite). So a blow-up
  never scores better than carrying on at the worst cost seen, and ending an episode early
  by diverging never pays.
- Randomness (initial states, sensor noise) of member ``i`` comes from its own generator; a
  batch seeded with ``s`` seeds member ``i`` with ``s + i``, so member ``i`` replays the
  single env seeded with ``s + i``.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from numpy.typing import NDArray

from symctl.errors import ActionError, InitialStateError, suggest

__all__ = ["BatchedPDE", "BatchedSolver", "PDEEnv", "PDETask", "VectorPDEEnv"]

Array = NDArray[np.float64]
RESET_OPTIONS = ("initial_state", "reset_mask")


class BatchedSolver(Protocol):
    """What a solver provides: one control step of a batch of independent systems.

    ``step`` maps states ``(B, *state_shape)`` and actions ``(B, n_actions)`` to the next
    states, without modifying its inputs, and never raises on a blow-up (non-finite values
    are detected by the env layer).
    """

    def step(self, state: Array, action: Array) -> Array:
        """The states one control step later."""
        ...


class PDETask(abc.ABC):
    """A control problem on a batched solver: sensors, reward, initial states and limits.

    Subclasses set the attributes below in ``__init__`` and implement the four methods.

    Attributes
    ----------
    solver : BatchedSolver
        The batched solver, shapes ``(B, *state_shape)`` and ``(B, n_actions)``.
    state_shape : tuple of int
        Shape of one full state.
    n_obs : int
        Number of observed values.
    action_low, action_high : ndarray, shape (n_actions,)
        Physical bounds of the actions (actions are clipped to them).
    episode_steps : int
        Steps of an episode before truncation.
    observation_noise_std : float
        Standard deviation of the Gaussian sensor noise added to every observation.
    divergence_bound : float
        A state with ``max |x|`` above this bound counts as diverged.
    phase_steps : int or None
        For a task whose reward changes with the step index (a time-varying reference), the
        steps it changes over: the *phase* of step ``t`` is ``t / phase_steps``, in ``[0, 1]``
        for every episode the task allows. None (the default): a time-invariant task.
    """

    solver: BatchedSolver
    state_shape: tuple[int, ...]
    n_obs: int
    action_low: Array
    action_high: Array
    episode_steps: int
    observation_noise_std: float = 0.0
    divergence_bound: float = np.inf
    phase_steps: int | None = None

    @property
    def n_actions(self) -> int:
        """Number of actions."""
        return int(np.size(self.action_low))

    @abc.abstractmethod
    def observe(self, state: Array) -> Array:
        """Noise-free observations ``(B, n_obs)`` of states ``(B, *state_shape)``."""

    @abc.abstractmethod
    def reward(self, state: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """Rewards ``(B,)`` of states ``(B, *state_shape)`` reached at step indices ``t``."""

    def observation_reward(self, obs: Array, action: Array, t: NDArray[np.int64]) -> Array:
        """Estimate of :meth:`reward` from observations ``(B, n_obs)`` alone.

        What a model that predicts observations (a surrogate env, an MPC) uses as its reward:
        the same pure reward function, applied to the observation. Tasks that support
        surrogate models implement it.
        """
        raise NotImplementedError(f"{type(self).__name__} defines no observation reward")

    @abc.abstractmethod
    def sample_initial_state(self, rng: np.random.Generator) -> Array:
        """One initial state of shape ``state_shape`` drawn from ``rng``."""

    def diverged(self, state: Array) -> NDArray[np.bool_]:
        """Which states ``(B, *state_shape)`` are non-finite or beyond ``divergence_bound``."""
        flat = state.reshape(len(state), -1)
        with np.errstate(invalid="ignore"):
            return ~np.isfinite(flat).all(axis=1) | (
                np.abs(flat).max(axis=1) > self.divergence_bound
            )

    def initial_state(self, value: Any) -> Array:
        """Validate a user-given initial state; subclasses may accept more forms.

        Raises
        ------
        InitialStateError
            If ``value`` is not numeric, not of shape ``state_shape``, not finite, or already
            diverged (beyond ``divergence_bound``).
        """
        state = _as_float_array(value, InitialStateError, "initial_state", self.state_shape)
        if state.shape != self.state_shape:
            raise InitialStateError(
                f"initial_state must have shape {self.state_shape}, got {state.shape}"
            )
        if not np.all(np.isfinite(state)):
            raise InitialStateError("initial_state must be finite")
        if self.diverged(state[None])[0]:
            raise InitialStateError(
                f"initial_state is beyond the divergence bound {self.divergence_bound:g} "
                f"(max |x| = {np.abs(state).max():.3g}): it would count as diverged"
            )
        return state.copy()


class BatchedPDE:
    """``B`` independent copies of one task, stepped in one solver call (no Gymnasium API).

    Parameters
    ----------
    task : PDETask
        The control problem.
    num_envs : int
        Batch size ``B``.
    controlgym_compat : bool
        Return the pre-step observation and reward the pre-step state (ControlGym).
    """

    def __init__(self, task: PDETask, num_envs: int, controlgym_compat: bool = False) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.task, self.num_envs, self.controlgym_compat = task, num_envs, controlgym_compat
        self.states = np.zeros((num_envs, *task.state_shape))
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(num_envs)]
        self.worst = np.full(num_envs, np.inf)  # the worst reward of each member's episode
        self._is_reset = np.zeros(num_envs, dtype=bool)
        self.n_diverged = 0  # episodes ended by a divergence since construction

    def seed(self, seeds: Sequence[int | None]) -> None:
        """Give member ``i`` the generator of ``seeds[i]`` (Gymnasium's ``np_random``).

        A ``None`` entry keeps the member's current generator.
        """
        for i, s in enumerate(seeds):
            if s is not None:
                self.rngs[i] = seeding.np_random(s)[0]

    def _noisy(self, obs: Array, rows: NDArray[np.int64]) -> Array:
        std = self.task.observation_noise_std
        if std > 0:
            for j, i in enumerate(rows):
                obs[j] += std * self.rngs[i].standard_normal(obs.shape[1])
        return obs

    def reset(self, rows: NDArray[np.int64] | None = None, initial_state: Any = None) -> Array:
        """Reset members ``rows`` (all by default) and return their observations.

        ``initial_state`` is one initial state for every reset member, or one per member of
        the batch (a sequence of length ``num_envs``, of which the rows reset are used).
        """
        rows = np.arange(self.num_envs) if rows is None else np.asarray(rows, dtype=np.int64)
        per_member = initial_state is not None and self._per_member(initial_state)
        for i in rows:
            if initial_state is None:
                self.states[i] = self.task.sample_initial_state(self.rngs[i])
            else:
                value = initial_state[i] if per_member else initial_state
                self.states[i] = self.task.initial_state(value)
        self.t[rows] = 0
        self.worst[rows] = np.inf
        self._is_reset[rows] = True
        return self._noisy(self.task.observe(self.states[rows]), rows)

    def _per_member(self, value: Any) -> bool:
        """Whether ``value`` holds one initial state per member rather than one state."""
        try:
            self.task.initial_state(value)
            return False
        except InitialStateError:
            if self.num_envs > 1 and _length(value) == self.num_envs:
                return True
            raise

    def check_action(self, action: Any, n_rows: int) -> Array:
        """Validate actions of shape ``(n_rows, n_actions)`` and clip them to the bounds."""
        a = as_action(action, (n_rows, self.task.n_actions))
        return np.clip(a, self.task.action_low, self.task.action_high)

    def step(self, action: Any, rows: NDArray[np.int64] | None = None) -> dict[str, Any]:
        """Step members ``rows`` (all by default) with actions ``(len(rows), n_actions)``.

        Returns
        -------
        dict
            ``obs`` (len(rows), n_obs), ``reward``, ``terminated``, ``truncated``,
            ``diverged`` and ``step_penalty`` (len(rows),): the per-step divergence penalty of
            the members that diverged (NaN for the others).
        """
        rows = np.arange(self.num_envs) if rows is None else np.asarray(rows, dtype=np.int64)
        if not np.all(self._is_reset[rows]):
            raise RuntimeError("call reset() before step()")
        a = self.check_action(action, len(rows))
        task, before, t = self.task, self.states[rows], self.t[rows]
        after = task.solver.step(before, a)
        diverged = task.diverged(after)
        with np.errstate(over="ignore", invalid="ignore"):
            reward = reward_after = task.reward(after, a, t + 1)
        step_penalty = np.full(len(rows), np.nan)
        if self.controlgym_compat or diverged.any():
            reward_before = task.reward(before, a, t)
            if self.controlgym_compat:
                reward = reward_before
            finite_after = np.where(np.isfinite(reward_after), reward_after, np.inf)
            worst = np.minimum(np.minimum(self.worst[rows], reward_before), finite_after)
            step_penalty = np.where(diverged, worst, np.nan)
            reward = np.where(diverged, worst * (task.episode_steps - t), reward)
            after[diverged] = before[diverged]
        self.worst[rows] = np.minimum(self.worst[rows], np.where(diverged, step_penalty, reward))
        self.states[rows] = after
        self.t[rows] = t + 1
        self.n_diverged += int(diverged.sum())
        obs = self._noisy(task.observe(before if self.controlgym_compat else after), rows)
        truncated = (self.t[rows] >= task.episode_steps) & ~diverged
        self._is_reset[rows[diverged | truncated]] = False
        return {
            "obs": obs,
            "reward": reward,
            "terminated": diverged.copy(),
            "truncated": truncated,
            "diverged": diverged,
            "step_penalty": step_penalty,
        }


def _as_float_array(
    value: Any, error: type[ValueError], name: str, shape: tuple[int, ...]
) -> Array:
    """``value`` as a float64 array, or ``error`` if it is not real and numeric."""
    try:
        complex_ = np.iscomplexobj(value)
        array = None if complex_ else np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as err:
        raise error(f"{name} must be numeric with shape {shape}: {err}") from None
    if array is None:
        raise error(f"{name} must be real with shape {shape}, got complex values")
    return array


def _length(value: Any) -> int | None:
    """``len(value)`` of a sequence or an array, None for anything else (a scalar, say)."""
    try:
        return len(value)
    except TypeError:
        return None


def as_action(action: Any, shape: tuple[int, ...]) -> Array:
    """``action`` as a finite float array of the given shape, or an :class:`ActionError`."""
    a = _as_float_array(action, ActionError, "action", shape)
    if a.shape != shape:
        raise ActionError(f"action must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[:5].tolist()
        raise ActionError(f"action must be finite (shape {shape}); non-finite entries at {bad}")
    return a


def _check_options(options: dict[str, Any] | None, allowed: Sequence[str]) -> dict[str, Any]:
    options = dict(options or {})
    for key in options:
        if key not in allowed:
            raise ValueError(f"unknown reset option {key!r}{suggest(key, allowed)}")
    return options


def _spaces(task: PDETask) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    observation = gym.spaces.Box(-np.inf, np.inf, (task.n_obs,), np.float64)
    action = gym.spaces.Box(
        np.asarray(task.action_low, np.float64),
        np.asarray(task.action_high, np.float64),
        dtype=np.float64,
    )
    return observation, action


class PDEEnv(gym.Env[NDArray[Any], NDArray[Any]]):
    """A Gymnasium env of one system of a :class:`PDETask`.

    ``info`` holds ``state`` (the full true state after the step), ``t`` (the step index) and,
    after a step, ``diverged``. ``reset(options={"initial_state": x0})`` starts from ``x0``.
    :attr:`n_diverged` counts the episodes that ended in a divergence.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (Gymnasium declares it so)

    def __init__(self, task: PDETask, controlgym_compat: bool = False) -> None:
        self.task = task
        self._batch = BatchedPDE(task, 1, controlgym_compat)
        self.observation_space, self.action_space = _spaces(task)

    @property
    def controlgym_compat(self) -> bool:
        """Whether the env follows ControlGym's pre-step semantics."""
        return self._batch.controlgym_compat

    @property
    def state(self) -> Array:
        """The current full state, shape ``task.state_shape``."""
        return self._batch.states[0].copy()

    @property
    def n_diverged(self) -> int:
        """Episodes ended by a divergence since the env was built."""
        return self._batch.n_diverged

    def _info(self) -> dict[str, Any]:
        return {"state": self._batch.states[0].copy(), "t": int(self._batch.t[0])}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Start an episode; ``options={"initial_state": x0}`` fixes the initial state."""
        super().reset(seed=seed)
        opts = _check_options(options, ("initial_state",))
        self._batch.rngs[0] = self.np_random
        obs = self._batch.reset(initial_state=opts.get("initial_state"))
        return obs[0], self._info()

    def step(self, action: Array) -> tuple[Array, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (physical units, shape ``(n_actions,)``) for one control step."""
        a = as_action(action, (self.task.n_actions,))
        out = self._batch.step(a[None])
        info = self._info() | {"diverged": bool(out["diverged"][0])}
        return (
            out["obs"][0],
            float(out["reward"][0]),
            bool(out["terminated"][0]),
            bool(out["truncated"][0]),
            info,
        )


class VectorPDEEnv(gym.vector.VectorEnv):
    """A Gymnasium vector env: ``num_envs`` systems stepped in one solver call.

    Follows Gymnasium 1.x next-step autoreset: a member that terminated or truncated is reset
    by the following ``step`` call, which ignores its action and returns its first observation
    with reward 0. ``reset(seed=s)`` seeds member ``i`` with ``s + i``;
    ``reset(options={"reset_mask": mask})`` resets only the masked members;
    ``options={"initial_state": x}`` takes one state or one per member.
    ``infos`` hold ``state`` (B, *state_shape), ``t`` (B,) and ``diverged`` (B,).
    """

    metadata: dict[str, Any] = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(self, task: PDETask, num_envs: int, controlgym_compat: bool = False) -> None:
        self.task, self.num_envs = task, num_envs
        self._batch = BatchedPDE(task, num_envs, controlgym_compat)
        self.single_observation_space, self.single_action_space = _spaces(task)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self._obs = np.zeros((num_envs, task.n_obs))

    @property
    def n_diverged(self) -> int:
        """Episodes ended by a divergence since the env was built (all members)."""
        return self._batch.n_diverged

    def _infos(self, **extra: Any) -> dict[str, Any]:
        """Batched infos with Gymnasium's ``_key`` masks (every member reports every key)."""
        infos = {"state": self._batch.states.copy(), "t": self._batch.t.copy(), **extra}
        return infos | {f"_{key}": np.ones(self.num_envs, dtype=bool) for key in list(infos)}

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Array, dict[str, Any]]:
        """Reset all members (or those of ``options["reset_mask"]``)."""
        opts = _check_options(options, RESET_OPTIONS)
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
        mask = np.asarray(opts.get("reset_mask", np.ones(self.num_envs, bool)), dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask must have shape ({self.num_envs},), got {mask.shape}")
        rows = np.flatnonzero(mask)
        self._batch.seed([seeds[i] if mask[i] else None for i in range(self.num_envs)])
        self._obs[rows] = self._batch.reset(rows, opts.get("initial_state"))
        self._autoreset[rows] = False
        return self._obs.copy(), self._infos()

    def step(self, actions: Array) -> tuple[Array, Array, Array, Array, dict[str, Any]]:
        """Step every member; members done at the previous step are reset instead."""
        a = as_action(actions, (self.num_envs, self.task.n_actions))
        reward = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        diverged = np.zeros(self.num_envs, dtype=bool)
        stepped = np.flatnonzero(~self._autoreset)
        restarted = np.flatnonzero(self._autoreset)
        if restarted.size:
            self._obs[restarted] = self._batch.reset(restarted)
        if stepped.size:
            out = self._batch.step(a[stepped], stepped)
            self._obs[stepped] = out["obs"]
            reward[stepped], diverged[stepped] = out["reward"], out["diverged"]
            terminated[stepped], truncated[stepped] = out["terminated"], out["truncated"]
        self._autoreset = terminated | truncated
        infos = self._infos(diverged=diverged)
        return self._obs.copy(), reward, terminated, truncated, infos
