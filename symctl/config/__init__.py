"""Frozen, typed training configs, the paper's experiments as named presets, and TOML files.

A config's fields are the keyword arguments of the objects it builds (PPO, the surrogate,
the Dyna loop); each fact lives in one place and the rest is derived (the real-step budget,
for one, follows from the loop's fields). ``load_config("burgers-fo-k5-paper")`` returns a preset;
``load_config("my.toml")`` reads a file with the same keys, where ``preset = "..."`` starts
from a preset and unknown keys are errors that suggest the close match::

    preset = "burgers-fo-k5-paper"
    n_collections = 20

    [ppo]
    learning_rate = 1e-4

    [surrogate]
    epochs = 50

The config classes and their checks are in ``_schema``, the presets in ``_presets``, and
reading and writing in ``_files``.
"""

from symctl.config._files import RETIRED, config_from_dict, config_to_dict, load_config
from symctl.config._presets import (
    PAPER_RESULTS,
    PRESETS,
    RENAMED,
    preset_order,
    preset_summary,
    resolve_preset,
)
from symctl.config._schema import PPOConfig, SurrogateConfig, TrainConfig
from symctl.errors import ConfigError

__all__ = [
    "PAPER_RESULTS",
    "PRESETS",
    "RENAMED",
    "RETIRED",
    "ConfigError",
    "PPOConfig",
    "SurrogateConfig",
    "TrainConfig",
    "config_from_dict",
    "config_to_dict",
    "load_config",
    "preset_order",
    "preset_summary",
    "resolve_preset",
]
