"""PDE environments: batched solvers, control tasks, Gymnasium and SB3 envs.

``symctl/Burgers-v0`` and ``symctl/NavierStokes2D-v0`` are registered with Gymnasium on import.
The SB3 ``VecEnv`` (:class:`symctl.envs.vec.PDEVecEnv`) lives in ``symctl.envs.vec`` so that
importing the envs does not import stable-baselines3.
"""

from symctl.envs._base import BatchedPDE, BatchedSolver, PDEEnv, PDETask, VectorPDEEnv
from symctl.envs.burgers import BurgersSolver
from symctl.envs.navier_stokes import NavierStokesSolver, reference_flow
from symctl.envs.registration import (
    ENV_PRESETS,
    make_env,
    make_task,
    make_vec_env,
    register_envs,
)
from symctl.envs.tasks import BurgersTask, NavierStokesTask

register_envs()

__all__ = [
    "ENV_PRESETS",
    "BatchedPDE",
    "BatchedSolver",
    "BurgersSolver",
    "BurgersTask",
    "NavierStokesSolver",
    "NavierStokesTask",
    "PDEEnv",
    "PDETask",
    "VectorPDEEnv",
    "make_env",
    "make_task",
    "make_vec_env",
    "reference_flow",
    "register_envs",
]
