"""Model-based control on the latent model: the plant, NMPC, linear MPC, LQR and analysis."""

from symctl.control.analysis import (
    AnalysisResult,
    ClosedLoopJacobian,
    EquilibriumAnalysis,
    analyse,
    analyse_equilibrium,
    closed_loop_jacobian,
)
from symctl.control.equilibria import Equilibrium, LatentRegion, find_equilibria, latent_region
from symctl.control.linear import LinearMPC, LinearMPCState, LinearMPCStep, LQRController
from symctl.control.nmpc import LatentNMPC, MPCStep, NMPCMemory
from symctl.control.plant import LatentPlant, Linearisation, linearise

__all__ = [
    "AnalysisResult",
    "ClosedLoopJacobian",
    "Equilibrium",
    "EquilibriumAnalysis",
    "LQRController",
    "LatentNMPC",
    "LatentPlant",
    "LatentRegion",
    "LinearMPC",
    "LinearMPCState",
    "LinearMPCStep",
    "Linearisation",
    "MPCStep",
    "NMPCMemory",
    "analyse",
    "analyse_equilibrium",
    "closed_loop_jacobian",
    "find_equilibria",
    "latent_region",
    "linearise",
]
