r"""An optimal-control oracle on the true PDE: open loops optimised per initial condition.

For a deterministic system whose initial state is known, the best open loop from that state
is as good as any feedback law, so optimising the actions of every held-out initial
condition on the real solver gives a *benchmark reference*: the best figure the optimiser
found, not a proven bound (the problems are non-convex and the iterations finite).

- :class:`ActionSequence` replays fixed per-member actions behind SB3's ``predict``, so the
  optimised actions run through :func:`~symctl.evaluation.evaluate` like any controller.
- :func:`held_out_states`: the true states the controlled window of a case starts from,
  for the first members of its ``test`` set, as :func:`~symctl.evaluation.evaluate` draws
  them (after the bell cases' zero-action warm-up).
- :func:`burgers_oracle`: lexicographic windows (the ``train`` window over actions 0-19,
  then, with those fixed, the ``extrapolation`` window over actions 20-99), L-BFGS-B with
  exact gradients from :meth:`~symctl.envs.burgers.BurgersSolver.step_torch`, warm-started
  from the privileged LQR's closed loop or from zero, whichever is better per member.
- :func:`navier_stokes_oracle`: a piecewise linear lid schedule, L-BFGS-B with
  finite-difference gradients from one batched solve of all perturbations, warm-started
  from the better of ``3 - 5 t`` and the constant lid 2.5 per member.

Every window cost is the mean over its steps of :math:`-r_k`, the cost of the state reached
after action :math:`k`, and the objective is its mean over the members (the problems are
independent; one L-BFGS-B run treats them jointly so that the solver runs batched).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from symctl.controllers.base import Array, as_batch
from symctl.controllers.physics import PhysicsLQR
from symctl.errors import ActionError, ObservationError

if TYPE_CHECKING:
    from torch import Tensor

__all__ = [
    "ActionSequence",
    "OracleResult",
    "ReplayError",
    "StageResult",
    "burgers_oracle",
    "burgers_step_costs",
    "held_out_states",
    "lid_basis",
    "navier_stokes_oracle",
]


class ReplayError(IndexError):
    """An :class:`ActionSequence` was asked for a step beyond the actions it holds."""


class ActionSequence:
    """Replays fixed open-loop actions: member ``i`` of the batch gets row ``i``.

    The ``predict`` state is the members' step counters (``None`` or ``episode_start[i]``
    restarts member ``i`` at step 0); the observation is only checked for its batch size.

    Parameters
    ----------
    actions : array_like, shape (members, steps, n_actions)
        The actions of every member at every controlled step.

    Raises
    ------
    ActionError
        If ``actions`` is not a finite three-dimensional array.
    """

    def __init__(self, actions: Any) -> None:
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 3 or 0 in a.shape:
            raise ActionError(f"actions must have shape (members, steps, n_actions), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ActionError("actions must be finite")
        self.actions = a

    @property
    def members(self) -> int:
        """Number of members (the batch size ``predict`` expects)."""
        return int(self.actions.shape[0])

    def predict(
        self,
        observation: Array,
        state: NDArray[np.int64] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, NDArray[np.int64]]:
        """The actions of the members' current steps, and the advanced step counters.

        Raises
        ------
        ObservationError
            If the batch does not hold one observation per member.
        ReplayError
            If a member asks for a step beyond the stored ones.
        """
        obs, _ = as_batch(observation, finite=False)
        if len(obs) != self.members:
            raise ObservationError(
                f"this sequence replays {self.members} members, got a batch of {len(obs)}; "
                "evaluate it on as many initial conditions as it was optimised for"
            )
        steps = np.zeros(self.members, np.int64) if state is None else np.array(state, np.int64)
        if steps.shape != (self.members,):
            raise ValueError(f"state must hold {self.members} step counters, got {steps.shape}")
        if episode_start is not None:
            steps[np.asarray(episode_start, dtype=bool).reshape(self.members)] = 0
        if steps.max() >= self.actions.shape[1]:
            raise ReplayError(
                f"step {int(steps.max())} asked of a sequence of {self.actions.shape[1]} steps"
            )
        return self.actions[np.arange(self.members), steps], steps + 1


def held_out_states(case: str, members: int | None = None) -> Array:
    """The states the controlled window of ``case`` starts from, for its ``test`` members.

    Drawn exactly as ``evaluate(..., seeds="test", members=members)`` draws them: member
    ``i`` resets from its held-out generator; the bell cases then run their zero-action
    warm-up steps (deterministic, no noise enters the state).

    Parameters
    ----------
    case : str
        A key of :data:`~symctl.evaluation.CASES`.
    members : int, optional
        The first ``members`` of the set (default: all).

    Returns
    -------
    ndarray, shape (members, *state_shape)

    Raises
    ------
    RuntimeError
        If a warm-up diverges (the oracle's replay would then not match).
    """
    from symctl.envs._base import BatchedPDE
    from symctl.evaluation import CASES, evaluation_task, held_out_generators

    task = evaluation_task(case)
    generators = held_out_generators(case, members)
    batch = BatchedPDE(task, len(generators))
    batch.rngs = generators
    batch.reset()
    for _ in range(CASES[case].warmup_steps):
        if batch.step(np.zeros((len(generators), task.n_actions)))["diverged"].any():
            raise RuntimeError(f"the warm-up of case {case!r} diverged")
    return batch.states.copy()


@dataclass(frozen=True)
class StageResult:
    """One window's optimisation.

    Attributes
    ----------
    window : str
        Its name; it scores controlled steps ``start`` to ``stop - 1``.
    objective : tuple of float
        The objective (mean window cost over the members) at the start and after every
        iteration.
    starts : dict
        Warm start name -> its objective.
    start_used : tuple of str
        The start each member took (the better of its ``starts``).
    iterations, evaluations : int
        L-BFGS-B iterations and objective evaluations (with gradient).
    wall_time_s : float
        Wall time of the stage, warm starts included (all members at once).
    message : str
        L-BFGS-B's stopping message.
    """

    window: str
    start: int
    stop: int
    objective: tuple[float, ...]
    starts: dict[str, float]
    start_used: tuple[str, ...]
    iterations: int
    evaluations: int
    wall_time_s: float
    message: str

    def relative_improvement(self, last: int = 10) -> float:
        """``(J_{n - last} - J_n) / |J_n|`` over the last ``last`` iterations."""
        history = self.objective
        before = history[max(0, len(history) - 1 - last)]
        return float((before - history[-1]) / abs(history[-1]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        out = {k: v for k, v in self.__dict__.items()}
        out["objective"] = list(self.objective)
        out["start_used"] = list(self.start_used)
        out["relative_improvement_last_10"] = self.relative_improvement(10)
        return out


@dataclass(frozen=True)
class OracleResult:
    """The optimised open loops of a set of initial conditions.

    Attributes
    ----------
    actions : ndarray, shape (members, steps, n_actions)
        The actions of every controlled step (replay them with :class:`ActionSequence`).
    rewards : ndarray, shape (members, steps)
        The rewards the optimiser computed for them.
    stages : tuple of StageResult
        One per window, in the order optimised.
    """

    actions: Array
    rewards: Array
    stages: tuple[StageResult, ...] = field(default=())

    def window_means(self, start: int, stop: int) -> Array:
        """Per-member mean reward over controlled steps ``start`` to ``stop - 1``."""
        return np.asarray(self.rewards[:, start:stop].mean(axis=1))

    @property
    def wall_time_s(self) -> float:
        """Wall time of all stages."""
        return float(sum(s.wall_time_s for s in self.stages))


def _lbfgsb(
    objective: Callable[[Array], tuple[Array, Array]],
    cost: Callable[[Array], Array],
    starts: dict[str, Array],
    bounds: tuple[float, float],
    max_iterations: int,
    window: tuple[str, int, int],
    time_limit_s: float = np.inf,
) -> tuple[Array, StageResult]:
    """Minimise the mean of per-member costs from the better start of each member.

    ``objective`` maps actions ``(members, ...)`` to per-member costs ``(members,)`` and
    their gradients (same shape as the actions); ``cost`` gives the costs alone. The run
    stops after ``max_iterations`` or at the first iteration that ends after
    ``time_limit_s`` (counted from the start of the stage).
    """
    tic = time.perf_counter()
    names = list(starts)
    costs = {name: cost(x) for name, x in starts.items()}
    best = np.argmin(np.stack([costs[n] for n in names]), axis=0)
    x0 = np.stack([starts[names[b]][i] for i, b in enumerate(best)])
    shape, members = x0.shape, len(x0)
    history = [float(np.mean([costs[names[b]][i] for i, b in enumerate(best)]))]

    # L-BFGS-B's tolerances are absolute below 1: optimise J / J_start, report J
    scale = history[0] if np.isfinite(history[0]) and history[0] > 0 else 1.0

    def fun(flat: Array) -> tuple[float, Array]:
        cost, grad = objective(flat.reshape(shape))
        return float(cost.mean()) / scale, grad.ravel() / (members * scale)

    def callback(intermediate_result: scipy.optimize.OptimizeResult) -> None:
        history.append(float(intermediate_result.fun) * scale)
        if time.perf_counter() - tic > time_limit_s:
            raise StopIteration

    result = scipy.optimize.minimize(
        fun,
        x0.ravel(),
        jac=True,
        method="L-BFGS-B",
        bounds=[bounds] * x0.size,
        callback=callback,
        options={"maxiter": max_iterations, "maxcor": 20, "ftol": 1e-13, "gtol": 1e-12},
    )
    stage = StageResult(
        window=window[0],
        start=window[1],
        stop=window[2],
        objective=tuple(history),
        starts={name: float(c.mean()) for name, c in costs.items()},
        start_used=tuple(names[b] for b in best),
        iterations=int(result.nit),
        evaluations=int(result.nfev),
        wall_time_s=time.perf_counter() - tic,
        message=str(result.message).replace("`callback` raised `StopIteration`", "time limit"),
    )
    return result.x.reshape(shape), stage


def burgers_step_costs(task: Any, x0: Tensor, actions: Tensor, checkpoint: bool = True) -> Tensor:
    r"""Costs :math:`-r_k = q \lVert x_{k+1}\rVert^2 + r \lVert u_k\rVert^2` of a torch rollout.

    Differentiable in ``x0`` and ``actions`` (through
    :meth:`~symctl.envs.burgers.BurgersSolver.step_torch`); the same numbers as the task's
    reward on the states the real solver reaches.

    Parameters
    ----------
    task : BurgersTask
        Its solver and cost weights.
    x0 : Tensor, shape (members, n_grid), float64
        The states the rollout starts from.
    actions : Tensor, shape (members, steps, n_actions), float64
        The actions, applied unclipped.
    checkpoint : bool
        Recompute each control step in the backward pass (memory: the states between
        steps only).

    Returns
    -------
    Tensor, shape (members, steps)
    """
    import torch
    from torch.utils.checkpoint import checkpoint as ckpt

    solver, q, r = task.solver, task.q_weight, task.r_weight
    x, costs = x0, []
    for k in range(actions.shape[1]):
        u = actions[:, k]
        if checkpoint:
            x = ckpt(solver.step_torch, x, u, use_reentrant=False)
        else:
            x = solver.step_torch(x, u)
        costs.append(q * (x * x).sum(dim=1) + r * (u * u).sum(dim=1))
    return torch.stack(costs, dim=1)


def _lqr_actions(task: Any, lqr: PhysicsLQR, x0: Array, steps: int) -> Array:
    """The privileged LQR's closed-loop actions ``(members, steps, n_actions)`` from ``x0``."""
    x, actions = x0, []
    for _ in range(steps):
        u = lqr.act(x)
        actions.append(u)
        x = task.solver.step(x, u)
    return np.stack(actions, axis=1)


def burgers_oracle(
    task: Any,
    initial_states: Any,
    windows: dict[str, tuple[int, int]],
    max_iterations: int | dict[str, int] = 100,
    checkpoint: bool = True,
    time_limit_s: float | dict[str, float] = np.inf,
) -> OracleResult:
    r"""Open-loop optimal control of every initial state of a Burgers task, window by window.

    The windows are optimised in order, each over its own actions with the earlier ones
    fixed (lexicographically): window :math:`[s, e)` minimises

    .. math:: J = \frac{1}{e - s} \sum_{k=s}^{e-1} q \lVert x_{k+1}\rVert^2
              + r \lVert u_k\rVert^2, \qquad |u_{k,i}| \le u_{max},

    from the state reached at step :math:`s`. Each window starts, per member, from the
    better of zero and the closed loop of :class:`PhysicsLQR` from that state.

    Parameters
    ----------
    task : BurgersTask
        The task (its solver, cost weights and action bounds; sensors are not used).
    initial_states : array_like, shape (members, n_grid)
        The states the controlled steps start from (:func:`held_out_states`).
    windows : dict
        Window name -> ``(start, stop)`` over the controlled steps; contiguous from 0,
        in order (the last ``stop`` is the number of steps).
    max_iterations : int or dict
        L-BFGS-B iterations per window (one number, or one per window name).
    checkpoint : bool
        Recompute each control step in the backward pass instead of storing its substeps
        (about 5 MB per substep for 100 members; without it 100 steps need ~28 GB).
    time_limit_s : float or dict
        Wall-time budget of each window's L-BFGS-B run (one number, or one per window);
        the run stops at the first iteration that ends beyond it.

    Notes
    -----
    The solver's operations are small: torch runs them fastest on one thread
    (``torch.set_num_threads(1)``); more threads mostly wait on each other.

    Returns
    -------
    OracleResult
    """
    import torch

    x0 = np.asarray(initial_states, dtype=np.float64)
    spans = list(windows.items())
    if [s for _, (s, _) in spans] != [0] + [e for _, (_, e) in spans[:-1]]:
        raise ValueError(f"windows must be contiguous from step 0, got {windows}")
    n_steps, n_actions = spans[-1][1][1], task.n_actions
    lqr = PhysicsLQR(_full_state(task))
    bounds = (float(task.action_low[0]), float(task.action_high[0]))
    actions = np.zeros((len(x0), n_steps, n_actions))
    rewards = np.zeros((len(x0), n_steps))
    stages, state = [], x0
    for name, (start, stop) in spans:
        x_start = torch.from_numpy(state)

        def objective(a: Array, x_start: Any = x_start) -> tuple[Array, Array]:
            u = torch.from_numpy(np.ascontiguousarray(a)).requires_grad_()
            cost = burgers_step_costs(task, x_start, u, checkpoint).mean(dim=1)
            cost.sum().backward()
            return cost.detach().numpy(), u.grad.numpy()  # type: ignore[union-attr]

        def cost(a: Array, x_start: Any = x_start) -> Array:
            with torch.no_grad():
                u = torch.from_numpy(np.ascontiguousarray(a))
                return burgers_step_costs(task, x_start, u, False).mean(dim=1).numpy()

        starts = {
            "lqr": _lqr_actions(task, lqr, state, stop - start),
            "zero": np.zeros((len(x0), stop - start, n_actions)),
        }
        limit = max_iterations[name] if isinstance(max_iterations, dict) else max_iterations
        budget = time_limit_s[name] if isinstance(time_limit_s, dict) else time_limit_s
        span = (name, start, stop)
        best, stage = _lbfgsb(objective, cost, starts, bounds, limit, span, budget)
        stages.append(stage)
        actions[:, start:stop] = best
        with torch.no_grad():
            u = torch.from_numpy(best)
            rewards[:, start:stop] = -burgers_step_costs(task, x_start, u, False).numpy()
            x = x_start
            for k in range(stop - start):
                x = task.solver.step_torch(x, u[:, k])
            state = x.numpy()
    return OracleResult(actions, rewards, tuple(stages))


def _full_state(task: Any) -> Any:
    """The noise-free fully observed twin of a Burgers task (what the privileged LQR reads)."""
    from symctl.envs import BurgersTask

    return BurgersTask(
        nu=task.nu,
        n_sensors=task.state_shape[0],
        n_actuators=task.n_actions,
        sensor_noise_std=0.0,
        q_weight=task.q_weight,
        r_weight=task.r_weight,
        episode_steps=task.episode_steps,
        action_limit=float(task.action_high[0]),
        n_grid=task.state_shape[0],
        divergence_bound=task.divergence_bound,
    )


def lid_basis(steps: int, knots: int) -> Array:
    """Hat functions ``(steps, knots)``: step ``k``'s lid is ``basis[k] @ knot_values``.

    Knot ``j`` sits at step ``j (steps - 1) / (knots - 1)``; between knots the lid is linear.
    """
    positions = np.linspace(0.0, steps - 1, knots)
    return np.stack(
        [np.interp(np.arange(steps), positions, np.eye(knots)[j]) for j in range(knots)], axis=1
    )


def navier_stokes_oracle(
    task: Any,
    initial_states: Any,
    knots: int = 21,
    max_iterations: int = 40,
    step: float = 1e-5,
    window: tuple[str, int, int] = ("episode", 0, 199),
    time_limit_s: float = np.inf,
) -> OracleResult:
    r"""Open-loop lid schedules of the cavity, piecewise linear in time, one per state.

    Minimises the episode's mean cost :math:`-r_k` over the knot values of the lid in
    ``[action_low, action_high]`` with L-BFGS-B. The gradient is the central difference of
    every knot (step ``step``): all ``2 knots + 1`` schedules of all members run in one
    batched solve of the real solver. Each member starts from the better of ``3 - 5 t`` and
    the constant lid 2.5.

    Parameters
    ----------
    task : NavierStokesTask
    initial_states : array_like, shape (members, n, n, 3)
    knots : int
        Knots of the schedule (at least 2), evenly spread over the steps.
    max_iterations : int
        L-BFGS-B iterations.
    step : float
        Finite-difference step of the knot values.
    window : (str, int, int)
        The scored window's name and controlled steps (``start`` must be 0).
    time_limit_s : float
        Wall-time budget of the L-BFGS-B run (checked at the end of every iteration).

    Returns
    -------
    OracleResult
        With ``actions`` of shape (members, steps, 1).
    """
    x0 = np.asarray(initial_states, dtype=np.float64)
    members, steps = len(x0), window[2]
    basis = lid_basis(steps, knots)
    perturb = np.concatenate([np.zeros((1, knots)), step * np.eye(knots), -step * np.eye(knots)])

    def costs(values: Array) -> Array:
        """Per-schedule mean costs of lid knots ``(batch, knots)`` from the matching states."""
        lids = values @ basis.T  # (batch, steps)
        state = np.repeat(x0, len(values) // members, axis=0)
        total = np.zeros(len(values))
        for k in range(steps):
            a = lids[:, k : k + 1]
            state = task.solver.step(state, a)
            total -= task.reward(state, a, np.full(len(values), k + 1))
        return total / steps

    def objective(values: Array) -> tuple[Array, Array]:
        trial = (values[:, None, :] + perturb[None]).reshape(-1, knots)
        c = costs(trial).reshape(members, 2 * knots + 1)
        return c[:, 0], (c[:, 1 : knots + 1] - c[:, knots + 1 :]) / (2 * step)

    times = np.linspace(0.0, steps - 1, knots) * task.solver.dt
    starts = {
        "3-5t": np.tile(3.0 - 5.0 * times, (members, 1)),
        "constant-2.5": np.full((members, knots), 2.5),
    }
    bounds = (float(task.action_low[0]), float(task.action_high[0]))
    best, stage = _lbfgsb(objective, costs, starts, bounds, max_iterations, window, time_limit_s)
    lids = np.clip(best @ basis.T, *bounds)
    state, rewards = x0, np.zeros((members, steps))
    for k in range(steps):
        a = lids[:, k : k + 1]
        state = task.solver.step(state, a)
        rewards[:, k] = task.reward(state, a, np.full(members, k + 1))
    return OracleResult(lids[..., None], rewards, (stage,))
