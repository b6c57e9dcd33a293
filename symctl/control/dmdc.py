r"""The peer: DMDc on POD coordinates driven by the linear MPC, fitted on random actions.

What a control engineer would pick instead of AE+SINDy-C is a linear predictor identified
from data and an MPC on it, as Arbabi, Korda and Mezić (2018, "A data-driven Koopman model
predictive control framework for nonlinear partial differential equations", IEEE CDC) did on
periodic Burgers and the lid-driven cavity. symctl's version:

1. **Data**: a Dyna run's real-step budget of random actions (:data:`REAL_STEPS`: 2,400 for
   Burgers, 6,169 for the cavity), uniform per actuator on the warm-up's range
   (:data:`EXPLORATION`), whole training episodes from fresh initial conditions, observed
   through the env's sensor noise (:func:`random_action_buffer`).
2. **Model**: :class:`~symctl.surrogate.DMDc` of rank ``r`` on the raw snapshots
   (``centre=False``): ``z = Phi^T y``, ``z' = A z + B u``, ``y ~ Phi z``. Zero is the
   equilibrium of zero action of both PDEs, so the plain form has no offset and the model is
   a linear :class:`~symctl.symbolic.LatentModel` (:func:`dmdc_plant`).
3. **Filter**: on noisy sensors, the time-varying Kalman filter of the model
   (:class:`~symctl.rl.observer.LinearObserver`, :func:`dmdc_observer`): measurement noise
   ``sigma^2 I`` (the basis is orthonormal), process noise the residual covariance with the
   noise's share removed, the prior from the data's first observations.
4. **Control**: :class:`~symctl.control.LinearMPC` (horizon 20, the env's cost pulled back
   through ``Phi``, a Riccati terminal weight) on the filtered estimate.

The rank is the one a user would tune: :func:`tune_rank` picks it from :data:`RANKS` on the
``dev`` seeds of the case's headline window, the same way for every case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symctl.control.linear import LinearMPC
from symctl.control.plant import LatentPlant, linearise, task_cost
from symctl.data import TransitionBuffer
from symctl.envs._base import BatchedPDE, PDETask
from symctl.errors import DataError
from symctl.rl.observer import FilteredController, LinearObserver, floor_eigenvalues
from symctl.surrogate.dmdc import DMDc
from symctl.symbolic.latent_model import LatentModel

__all__ = [
    "EXPLORATION",
    "RANKS",
    "REAL_STEPS",
    "DMDcMPC",
    "RankChoice",
    "dmdc_observer",
    "dmdc_plant",
    "fit_dmdc_mpc",
    "random_action_buffer",
    "tune_rank",
]

Array = NDArray[np.float64]

REAL_STEPS = {"burgers": 2400, "ns": 6169}
"""Real env steps of a Dyna run's budget (``burgers-*-k5``: 2,400; ``ns-k5-*``: 6,169)."""

EXPLORATION = {"burgers": (-1.0, 1.0), "ns": (0.0, 4.0)}
"""The range of the random actions, per actuator: the Dyna warm-up's."""

RANKS = (2, 4, 6, 8, 12, 16)
"""The ranks :func:`tune_rank` tries."""

_DATA_TAG = 0xD3DC  # tags the data's seed sequence: no evaluation seed can draw its members


def _family(task: PDETask) -> str:
    return "ns" if hasattr(task, "velocity_ref") else "burgers"


def random_action_buffer(
    task: PDETask, steps: int | None = None, seed: int = 0, action_range: Any = None
) -> TransitionBuffer:
    """Whole episodes of random actions on the real env, ``steps`` transitions or more.

    Parameters
    ----------
    task : PDETask
        The training task (its ``episode_steps`` is the episode length).
    steps : int, optional
        Real steps to collect (default :data:`REAL_STEPS` of the task's PDE); rounded up to
        whole episodes.
    seed : int
        Seeds the initial conditions, the sensor noise and the actions, through a seed
        sequence of its own (so the data share no initial condition with an evaluation seed).
    action_range : (float, float), optional
        Bounds of the uniform actions (default :data:`EXPLORATION` of the task's PDE).
    """
    family = _family(task)
    steps = REAL_STEPS[family] if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps}")
    low, high = EXPLORATION[family] if action_range is None else action_range
    episodes = math.ceil(steps / task.episode_steps)
    root = np.random.SeedSequence(int(seed), spawn_key=(_DATA_TAG,))
    children = root.spawn(episodes + 1)
    batch = BatchedPDE(task, episodes)
    batch.rngs = [np.random.Generator(np.random.PCG64(c)) for c in children[:-1]]
    actions_rng = np.random.Generator(np.random.PCG64(children[-1]))
    observations, actions = [batch.reset()], []
    for _ in range(task.episode_steps):
        action = actions_rng.uniform(low, high, (episodes, task.n_actions))
        out = batch.step(action)
        if out["diverged"].any():  # random actions in range never drive these PDEs there
            raise DataError(f"{int(out['diverged'].sum())} random-action episodes diverged")
        observations.append(out["obs"])
        actions.append(action)
    obs, act = np.stack(observations, axis=1), np.stack(actions, axis=1)
    n = episodes * task.episode_steps
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0, warmup_capacity=n)
    for i in range(episodes):
        buffer.add_episode(obs[i], act[i], warmup=True)
    return buffer


def _linear_function(name: str, matrix: Array) -> Any:
    import casadi

    x = casadi.SX.sym("x", matrix.shape[1])
    return casadi.Function(name, [x], [casadi.mtimes(casadi.DM(matrix), x)])


def dmdc_plant(model: DMDc, task: Any) -> LatentPlant:
    """The :class:`~symctl.control.LatentPlant` of an uncentred, offset-free DMDc on a task.

    The latent model is ``z' = A z + B u`` as a linear :class:`LatentModel` (its equations
    print, its CasADi functions build, like a SINDy model's), the encoder ``Phi^T``, the
    decoder ``Phi``, and the task's cost (:func:`~symctl.control.plant.task_cost`).

    Raises
    ------
    ValueError
        If the model is centred or has an offset: its latent origin is then not the zero
        observation, and a latent model without a constant term cannot hold it.
    """
    if not model.is_fitted or model.centre or np.any(model.c != 0):
        raise ValueError(
            "dmdc_plant needs a fitted DMDc(rank, centre=False, affine=False): a linear latent "
            f"model has no constant term; got {model!r}"
        )
    n, m = model.rank, model.n_actions
    latent = LatentModel(
        exponents=np.eye(n + m, dtype=np.int64),
        coefficients=np.vstack([model.A.T, model.B.T]),
        n_state=n,
        n_control=m,
        provenance={"model": "DMDc", **model.to_dict()},
    )
    q, obs_ref, u_ref = task_cost(task)
    return LatentPlant(
        latent,
        _linear_function("state_encode", model.basis.T),
        _linear_function("state_decode", model.basis),
        _linear_function("control_encode", np.eye(m)),
        task.action_low,
        task.action_high,
        q,
        task.r_weight,
        obs_ref,
        u_ref,
    )


def dmdc_observer(
    model: DMDc, buffer: TransitionBuffer, noise_std: float, process_floor: float = 0.03
) -> LinearObserver:
    """The Kalman filter of an uncentred DMDc on observations with sensor noise ``noise_std``.

    The one-step residual of noisy data has covariance ``Q + R + A R A^T``; ``Q`` is that
    less the noise's share, its eigenvalues raised to ``process_floor`` times the noise
    variance (as :func:`~symctl.rl.observer.fit_observer` does, for the same reason). The
    prior is the mean and covariance (less ``R``) of the episodes' first observations.
    """
    if noise_std <= 0:
        raise ValueError(f"a filter needs sensor noise: noise_std must be > 0, got {noise_std}")
    if model.centre:
        raise ValueError(f"dmdc_observer needs an uncentred DMDc, got {model!r}")
    k = model.rank
    r = noise_std**2 * np.eye(k)
    z, z_next = model.encode(buffer.observations), model.encode(buffer.next_observations)
    residual = z_next - model.step(z, buffer.actions)
    a = model.A
    q = floor_eigenvalues(
        np.cov(residual.T).reshape(k, k) - r - a @ r @ a.T, process_floor * noise_std**2
    )
    first = model.encode(buffer.observations[buffer.steps == 0])
    p0 = floor_eigenvalues(np.cov(first.T).reshape(k, k) - r, 1e-3 * noise_std**2)
    n_obs = model.n_obs
    return LinearObserver(
        model.basis.T, np.zeros(n_obs), np.ones(n_obs), a, model.B, model.c, r, q, first.mean(0), p0
    )


@dataclass
class DMDcMPC:
    """The peer controller: the linear MPC on a DMDc model, behind its filter on noisy sensors.

    Attributes
    ----------
    model : DMDc
    plant : LatentPlant
    mpc : LinearMPC
    observer : LinearObserver or None
        The Kalman filter, where the sensors are noisy.
    """

    model: DMDc
    plant: LatentPlant
    mpc: LinearMPC
    observer: LinearObserver | None

    def __post_init__(self) -> None:
        inner: Any = self.mpc
        self._controller = (
            inner if self.observer is None else FilteredController(inner, self.observer)
        )

    @property
    def n_failures(self) -> int:
        """OSQP solves that did not converge (their previous plan was applied)."""
        return int(self.mpc.n_failures)

    def predict(
        self,
        observation: Array,
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, Any]:
        """SB3's ``predict``: the MPC's first move on (the filter's estimate of) the state."""
        return self._controller.predict(observation, state, episode_start, deterministic)


def fit_dmdc_mpc(
    task: PDETask, buffer: TransitionBuffer, rank: int, horizon: int = 20, ridge: float = 0.0
) -> DMDcMPC:
    """Fit the peer on ``buffer`` for ``task`` (module docstring, steps 2-4).

    Parameters
    ----------
    task : PDETask
        The task the controller acts on (its cost, bounds and sensor noise).
    buffer : TransitionBuffer
        The data (:func:`random_action_buffer`), observed with ``task``'s sensors.
    rank : int
        DMDc rank.
    horizon : int
        MPC horizon.
    ridge : float
        Tikhonov weight of the DMDc fit.
    """
    if buffer.n_obs != task.n_obs or buffer.n_actions != task.n_actions:
        raise DataError(
            f"the buffer holds ({buffer.n_obs} observations, {buffer.n_actions} actions) per "
            f"step; the task needs ({task.n_obs}, {task.n_actions})"
        )
    model = DMDc.from_buffer(buffer, rank, ridge, affine=False, centre=False)
    plant = dmdc_plant(model, task)
    lin = linearise(plant, np.zeros(rank), plant.u_ref)
    mpc = LinearMPC(plant, lin, horizon=horizon)
    noise = float(getattr(task, "observation_noise_std", 0.0))
    observer = dmdc_observer(model, buffer, noise) if noise > 0 else None
    return DMDcMPC(model, plant, mpc, observer)


@dataclass(frozen=True)
class RankChoice:
    """What :func:`tune_rank` chose and the ``dev`` score of every rank it tried.

    Attributes
    ----------
    rank : int
    scores : dict
        Rank -> per-step reward of ``window`` on ``dev``, mean over the fits (empty when a
        single rank was given: nothing to choose).
    case, window : str
    real_steps : int
        Real env steps of the search's evaluations.
    """

    rank: int
    scores: dict[int, float]
    case: str
    window: str
    real_steps: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        grid = [{"rank": r, "per_step_mean": s} for r, s in self.scores.items()]
        return {
            "parameter": "rank",
            "value": self.rank,
            "case": self.case,
            "window": self.window,
            "seeds": "dev",
            "real_steps": self.real_steps,
            "grid": grid,
        }


def tune_rank(
    case: str,
    buffers: Sequence[TransitionBuffer],
    ranks: Sequence[int] = RANKS,
    window: str | None = None,
) -> RankChoice:
    """The rank of ``ranks`` whose peers score best on ``dev``, mean over the ``buffers``.

    Parameters
    ----------
    case : str
        A key of :data:`~symctl.evaluation.CASES`; the peers act on its evaluation task.
    buffers : sequence of TransitionBuffer
        One fit per buffer and rank (the data seeds).
    ranks : sequence of int
        The grid; ties go to the first (the smallest model first, by default).
    window : str, optional
        The window scored (default: the case's headline window).
    """
    from symctl.evaluation.protocol import CASES, evaluate, evaluation_task

    window = window or ("episode" if case == "ns" else "train")
    start, stop = CASES[case].windows[window]
    grid = [int(r) for r in ranks]
    if not grid or min(grid) < 1:
        raise ValueError(f"ranks must be a non-empty grid of positive integers, got {ranks!r}")
    if len(grid) == 1:
        return RankChoice(grid[0], {}, case, window, 0)
    task = evaluation_task(case)
    scores, steps = {}, 0
    for rank in grid:
        per_fit = []
        for buffer in buffers:
            result = evaluate(fit_dmdc_mpc(task, buffer, rank), case, "dev", task=task)
            per_fit.append(result.rewards[:, start:stop].mean())
            steps += result.rewards.size + len(result.seeds) * CASES[case].warmup_steps
        scores[rank] = float(np.mean(per_fit))
    best = max(scores, key=lambda r: scores[r])  # the first of equal scores
    return RankChoice(best, scores, case, window, steps)
