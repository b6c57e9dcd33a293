"""Controllers behind one protocol (SB3's ``predict``), and the classical baselines."""

from __future__ import annotations

from typing import Any

from symctl.controllers.base import Controller, StatelessController, as_batch
from symctl.controllers.classical import (
    ConstantController,
    OpenLoopController,
    ProportionalController,
    ZeroController,
)
from symctl.controllers.oracle import (
    ActionSequence,
    OracleResult,
    ReplayError,
    StageResult,
    burgers_oracle,
    burgers_step_costs,
    held_out_states,
    lid_basis,
    navier_stokes_oracle,
)
from symctl.controllers.physics import (
    BurgersLinearisation,
    ExtendedKalmanState,
    KalmanState,
    PhysicsEKF,
    PhysicsLQG,
    PhysicsLQR,
    burgers_linearisation,
    empirical_prior,
    initial_prior,
    lqr_gain,
)
from symctl.envs import BurgersTask, NavierStokesTask, PDETask
from symctl.errors import UnknownNameError

__all__ = [
    "BASELINES",
    "ActionSequence",
    "BurgersLinearisation",
    "ConstantController",
    "Controller",
    "ExtendedKalmanState",
    "KalmanState",
    "OpenLoopController",
    "OracleResult",
    "PhysicsEKF",
    "PhysicsLQG",
    "PhysicsLQR",
    "ProportionalController",
    "ReplayError",
    "StageResult",
    "StatelessController",
    "ZeroController",
    "as_batch",
    "burgers_linearisation",
    "burgers_oracle",
    "burgers_step_costs",
    "empirical_prior",
    "held_out_states",
    "initial_prior",
    "lid_basis",
    "lqr_gain",
    "make_baseline",
    "navier_stokes_oracle",
]

BASELINES = {"burgers": ("zero", "p"), "ns": ("zero", "constant", "open-loop", "reference-lid")}
"""The classical baselines of each PDE (names accepted by :func:`make_baseline`)."""


def make_baseline(name: str, task: PDETask, gain: float = 5.0, value: float = 2.0) -> Any:
    """Build a classical baseline by name for a task.

    Parameters
    ----------
    name : {"zero", "p", "constant", "open-loop", "reference-lid"}
        ``p`` (Burgers): ``u_i = -gain * mean(sensors inside actuator i)``; ``constant`` (NS):
        lid velocity ``value``; ``open-loop`` (NS): lid velocity ``3 - 5 t``;
        ``reference-lid`` (NS): the lid that produced the reward's reference flow, as an open
        loop: ``4 - 10 (t + dt)`` at step ``k``, ``t = k dt`` (the reference imposes each
        step's lid at its end). From the reference's own first field it tracks exactly.
    task : PDETask
        The task the controller will run on.
    gain, value : float
        Gain of ``p`` and action of ``constant``.
    """
    if isinstance(task, BurgersTask):
        known = BASELINES["burgers"]
    elif isinstance(task, NavierStokesTask):
        known = BASELINES["ns"]
    else:
        known = ("zero",)
    if name not in known:
        raise UnknownNameError(f"baseline for {type(task).__name__}", name, known)
    if name == "zero":
        return ZeroController(task.n_actions)
    if name == "p":
        return ProportionalController.for_task(task, gain)
    if name == "open-loop" and isinstance(task, NavierStokesTask):
        return OpenLoopController(lambda t: 3.0 - 5.0 * t, task.solver.dt)
    if name == "reference-lid" and isinstance(task, NavierStokesTask):
        dt = task.solver.dt
        return OpenLoopController(lambda t: 4.0 - 10.0 * (t + dt), dt)
    return ConstantController([value])
