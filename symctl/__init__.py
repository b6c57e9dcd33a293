"""symctl: interpretable, data-efficient control of PDE systems.

AE+SINDy-C surrogates (Wolf, Botteghi, Fasel, Manzoni, arXiv 2411.04098), Dyna-style PPO on
them, and the learned latent model as a sparse symbolic system for model-based control.
"""

from symctl import envs

__version__ = "0.1.0.dev0"
__all__ = ["__version__", "envs"]
