"""Reinforcement learning: Dyna-style PPO on the surrogate and the model-free baseline."""

from symctl.rl.policy import PAPER_PARAMETER_COUNTS, PolicyController, make_ppo, parameter_counts
from symctl.rl.train import TrainResult, make_surrogate, train, train_dyna, train_model_free
from symctl.rl.wrappers import InteractionCounter, RescaleActions, to_physical

__all__ = [
    "PAPER_PARAMETER_COUNTS",
    "InteractionCounter",
    "PolicyController",
    "RescaleActions",
    "TrainResult",
    "make_ppo",
    "make_surrogate",
    "parameter_counts",
    "to_physical",
    "train",
    "train_dyna",
    "train_model_free",
]
