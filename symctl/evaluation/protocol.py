"""The evaluation protocol: seeds, cases, windows and one loop for every controller.

``evaluate(controller, "burgers-fo")`` runs the controller on the real PDE from one initial
condition per evaluation seed (all seeds in one batched env) and summarises the rewards of
each window: the per-step mean and the episode sum, mean and std over the seeds.

Cases (corrected protocol, the default):

===================  =====================================  ===============================
case                 episode                                windows (controlled steps)
===================  =====================================  ===============================
burgers-fo/-po       100 steps (5 s), uniform IC, nu = 1     train 0-19, extrapolation 20-99
burgers-fo/po-nu001  100 steps (5 s), uniform IC, nu = 0.01  train 0-19, extrapolation 20-99
burgers-fo/po-bell   20 zero-action steps, then 100 steps,   train 0-19, extrapolation 20-99
                     bell IC, nu = 0.01
ns                   199 steps, random constant fields       episode 0-198
===================  =====================================  ===============================

Initial conditions come in two named sets (``seeds="dev"`` or ``"test"``), or as any
integer seeds. ``dev`` is :data:`SEEDS`, the paper's five seeds: everything may be tuned on
them. ``test`` is held out: :data:`TEST_SIZES` members per case (100 for Burgers, 50 for
Navier-Stokes), each with its own generator spawned from one :class:`numpy.random.SeedSequence`
tagged :data:`TEST_ENTROPY` (:func:`held_out_generators`), so no training seed, which seeds a
generator with a plain integer, can draw them. Member ``i`` of a set draws its initial
condition and then its sensor noise from its own generator, so every controller evaluated
on a set sees the same initial conditions and the same noise: paired differences between
controllers are exact (common random numbers).

The paper protocol (``protocol="paper"``) reproduces the paper scripts: ControlGym's
pre-step semantics, one initial condition (drawn from the first seed) shared by all seeds,
and windows ``train`` = rewards 1-19 and ``extrapolation`` = rewards 20-98 of the pre-step
reward sequence (reward 0, the action-independent cost of the initial state, is dropped).

Divergence: an episode that diverges (also during the uncontrolled warm-up of the bell cases)
stops there; its remaining controlled steps count at the env's per-step divergence penalty,
the worst reward of the episode so far (never better than the last finite step), so every
window mean runs over all its steps, and the number of diverged episodes is reported.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symctl.controllers.base import Controller
from symctl.envs._base import BatchedPDE, PDETask
from symctl.envs.registration import make_task
from symctl.errors import UnknownNameError

__all__ = [
    "CASES",
    "PROTOCOLS",
    "SEEDS",
    "SEED_SETS",
    "TEST_ENTROPY",
    "TEST_SIZES",
    "EvaluationCase",
    "EvaluationResult",
    "WindowStats",
    "evaluate",
    "evaluation_task",
    "held_out_generators",
]

SEEDS: tuple[int, ...] = (42, 123, 789, 2024, 5678)
SEED_SETS = ("dev", "test")
TEST_ENTROPY = 0x7E57_5E7  # the tag of the held-out `test` set's SeedSequence
TEST_SIZES = {"burgers": 100, "ns": 50}
_FAMILIES = {"burgers": 1, "ns": 2}  # the spawn key of each system's test set
PROTOCOLS = ("corrected", "paper")
_BURGERS_WINDOWS = {"train": (0, 20), "extrapolation": (20, 100)}
_PAPER_WINDOWS = {"train": (1, 20), "extrapolation": (20, 99)}


@dataclass(frozen=True)
class EvaluationCase:
    """One evaluation setting.

    Attributes
    ----------
    preset : str
        Env preset (see :data:`symctl.envs.ENV_PRESETS`).
    steps : int
        Controlled steps.
    windows : dict
        Window name -> ``(start, stop)`` over the controlled rewards (``stop`` exclusive).
    paper_windows : dict or None
        The paper scripts' windows over the pre-step rewards; ``None`` where the paper
        protocol does not apply.
    warmup_steps : int
        Zero-action steps before the controller takes over (not scored).
    """

    preset: str
    steps: int
    windows: dict[str, tuple[int, int]]
    paper_windows: dict[str, tuple[int, int]] | None = None
    warmup_steps: int = 0


CASES: dict[str, EvaluationCase] = {
    "burgers-fo": EvaluationCase("burgers-fo", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS),
    "burgers-po": EvaluationCase("burgers-po", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS),
    "burgers-fo-nu001": EvaluationCase("burgers-fo-nu001", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS),
    "burgers-po-nu001": EvaluationCase("burgers-po-nu001", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS),
    "burgers-fo-bell": EvaluationCase("burgers-fo-bell", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS, 20),
    "burgers-po-bell": EvaluationCase("burgers-po-bell", 100, _BURGERS_WINDOWS, _PAPER_WINDOWS, 20),
    "ns": EvaluationCase("ns", 199, {"episode": (0, 199)}),
}


@dataclass(frozen=True)
class WindowStats:
    """Rewards of one window: per-step mean and episode sum, mean and std over the seeds."""

    per_step_mean: float
    per_step_std: float
    sum_mean: float
    sum_std: float
    steps: int


@dataclass(frozen=True)
class EvaluationResult:
    """What :func:`evaluate` measured.

    Attributes
    ----------
    rewards : ndarray, shape (n_seeds, steps)
        The scored rewards of every seed (after a divergence: the penalty).
    diverged : int
        Number of episodes that diverged.
    predict_time_s : float
        Median wall time of one batched ``predict`` call.
    seeds : tuple of int
        The integer seeds; for the ``test`` set the members' indices.
    seed_set : {"dev", "test", "custom"}
        Which set of initial conditions (``custom``: integer seeds other than ``dev``).
    """

    env: str
    controller: str
    protocol: str
    seeds: tuple[int, ...]
    windows: dict[str, WindowStats]
    diverged: int
    rewards: NDArray[np.float64] = field(repr=False)
    predict_time_s: float = float("nan")
    seed_set: str = "custom"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (without the per-step rewards)."""
        return {
            "env": self.env,
            "controller": self.controller,
            "protocol": self.protocol,
            "seed_set": self.seed_set,
            "seeds": list(self.seeds),
            "diverged": self.diverged,
            "windows": {name: asdict(w) for name, w in self.windows.items()},
            "predict_time_s": self.predict_time_s,
        }

    def save_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def _stats(rewards: NDArray[np.float64], start: int, stop: int) -> WindowStats:
    window = rewards[:, start:stop]
    means, sums = window.mean(axis=1), window.sum(axis=1)
    return WindowStats(
        float(means.mean()), float(means.std()), float(sums.mean()), float(sums.std()), stop - start
    )


def held_out_generators(env: str, n: int | None = None) -> list[np.random.Generator]:
    """The generators of the held-out ``test`` set of case ``env``, fresh at every call.

    Member ``i`` is child ``i`` of ``SeedSequence(TEST_ENTROPY, spawn_key=(family,))``, one
    family per system (every Burgers case shares its members, as do their ``dev`` seeds).

    Parameters
    ----------
    env : str
        A key of :data:`CASES`.
    n : int, optional
        The first ``n`` members (default: all :data:`TEST_SIZES` of the system).
    """
    if env not in CASES:
        raise UnknownNameError("evaluation case", env, CASES)
    family = "ns" if CASES[env].preset.startswith("ns") else "burgers"
    size = TEST_SIZES[family] if n is None else int(n)
    if not 1 <= size <= TEST_SIZES[family]:
        raise ValueError(f"the {family} test set has {TEST_SIZES[family]} members, asked {n}")
    root = np.random.SeedSequence(TEST_ENTROPY, spawn_key=(_FAMILIES[family],))
    return [np.random.Generator(np.random.PCG64(child)) for child in root.spawn(size)]


def evaluation_task(env: str, **env_overrides: Any) -> PDETask:
    """The task an evaluation case runs on (its episode covers warm-up and controlled steps).

    Build a controller for it, then pass it to :func:`evaluate` as ``task`` to build it once.
    """
    if env not in CASES:
        raise UnknownNameError("evaluation case", env, CASES)
    if "controlgym_compat" in env_overrides:
        raise ValueError(
            "the semantics are set by protocol='paper' (ControlGym's), not by controlgym_compat"
        )
    case = CASES[env]
    task, _ = make_task(case.preset, episode_steps=case.warmup_steps + case.steps, **env_overrides)
    return task


def evaluate(
    controller: Controller,
    env: str,
    seeds: Sequence[int] | str = SEEDS,
    protocol: str = "corrected",
    controller_name: str | None = None,
    task: PDETask | None = None,
    members: int | None = None,
    **env_overrides: Any,
) -> EvaluationResult:
    """Run ``controller`` on an evaluation case, one episode per seed, all seeds batched.

    Parameters
    ----------
    controller : Controller
        Anything with SB3's ``predict``; it receives the observations of all seeds at once.
    env : str
        A key of :data:`CASES`.
    seeds : sequence of int, or {"dev", "test"}
        Evaluation seeds (seed ``s`` seeds the initial condition and sensor noise of its
        member), or a named set of initial conditions (see the module docstring).
    protocol : {"corrected", "paper"}
        See the module docstring.
    controller_name : str, optional
        Name recorded in the result (default: the class name).
    task : PDETask, optional
        The task from :func:`evaluation_task` (built here when not given).
    members : int, optional
        With ``seeds="test"``: only the first ``members`` members of the set (a quick look;
        the published figures use them all).
    **env_overrides
        Task keyword arguments overriding the preset (for example ``pressure="jacobi"``).

    Returns
    -------
    EvaluationResult
    """
    if protocol not in PROTOCOLS:
        raise UnknownNameError("protocol", protocol, PROTOCOLS)
    task = evaluation_task(env, **env_overrides) if task is None else task
    case = CASES[env]
    if task.episode_steps != case.warmup_steps + case.steps:
        raise ValueError(
            f"task episodes of {task.episode_steps} steps do not fit case {env!r}; "
            "build the task with evaluation_task()"
        )
    windows = case.windows
    if protocol == "paper":
        if case.paper_windows is None:
            raise ValueError(f"the paper protocol is defined for the Burgers cases, not {env!r}")
        windows = case.paper_windows
    if members is not None and seeds != "test":
        raise ValueError(f"members selects part of the test set; seeds are {seeds!r}")
    generators = held_out_generators(env, members) if seeds == "test" else None
    if generators is not None:
        seeds = range(len(generators))  # the members' indices
    elif seeds == "dev":
        seeds = SEEDS
    elif isinstance(seeds, str):
        raise UnknownNameError("seed set", seeds, SEED_SETS)
    seeds = tuple(int(s) for s in seeds)
    seed_set = "test" if generators is not None else "dev" if seeds == SEEDS else "custom"
    if not seeds:
        raise ValueError("need at least one evaluation seed")
    n = len(seeds)
    batch = BatchedPDE(task, n, controlgym_compat=protocol == "paper")
    if generators is None:
        batch.seed(seeds)
    else:
        batch.rngs = generators
    # the paper protocol: one initial condition (drawn with the first seed) for every seed
    shared = task.sample_initial_state(batch.rngs[0]) if protocol == "paper" else None
    obs = batch.reset(initial_state=shared)

    rewards = np.zeros((n, case.steps))
    active = np.ones(n, dtype=bool)

    def advance(action: np.ndarray, k: int | None) -> None:
        """Step the active members; a divergence charges the rest of the episode."""
        nonlocal obs
        rows = np.flatnonzero(active)
        out = batch.step(action[rows], rows)
        obs = obs.copy()
        obs[rows] = out["obs"]
        gone = out["diverged"]
        if k is not None:
            rewards[rows, k] = out["reward"]
        # the penalty: every remaining controlled step at the worst reward of the episode
        rewards[rows[gone], (k or 0) :] = out["step_penalty"][gone, None]
        active[rows[gone]] = False

    for _ in range(case.warmup_steps):
        if active.any():
            advance(np.zeros((n, task.n_actions)), None)
    state: Any = None
    episode_start = np.ones(n, dtype=bool)
    timings = []
    for k in range(case.steps):
        if not active.any():
            break
        tic = time.perf_counter()
        action, state = controller.predict(obs, state, episode_start, deterministic=True)
        timings.append(time.perf_counter() - tic)
        episode_start = np.zeros(n, dtype=bool)
        advance(np.asarray(action, dtype=np.float64).reshape(n, -1), k)

    name = controller_name or type(controller).__name__
    return EvaluationResult(
        env=env,
        controller=name,
        protocol=protocol,
        seeds=seeds,
        windows={w: _stats(rewards, *bounds) for w, bounds in windows.items()},
        diverged=int(n - active.sum()),
        rewards=rewards,
        predict_time_s=float(np.median(timings)) if timings else float("nan"),
        seed_set=seed_set,
    )
