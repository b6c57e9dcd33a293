"""Configs from and to dicts and TOML files."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from symctl.config._presets import PRESETS, resolve_preset
from symctl.config._schema import PPOConfig, SurrogateConfig, TrainConfig
from symctl.errors import ConfigError, UnknownNameError, suggest

__all__ = ["RETIRED", "config_from_dict", "config_to_dict", "load_config"]

#: Switches that were measured as not helping or that no preset used, each with the value
#: that meant "off" and where the measurement is. A saved run or TOML file that holds one at
#: that value loads as before (runs saved before the retirement record every key); any
#: other value is refused, since symctl no longer runs it.
RETIRED: dict[tuple[str, str], tuple[Any, str]] = {
    ("ppo", "reward_scale"): (
        1.0,
        "no gain on three dev seeds: reports/ablations/critic-ablation.md",
    ),
    ("ppo", "privileged_critic"): (
        False,
        "no gain on three dev seeds: reports/ablations/critic-ablation.md",
    ),
    ("surrogate", "renormalise"): (False, "no preset used it"),
    ("surrogate", "episode_steps"): (0, "no preset used it"),
}


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    """A JSON/TOML-ready dict of a config (nested tables for ``ppo`` and ``surrogate``)."""
    return dataclasses.asdict(config)


def _table(data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table of keys, got {data!r}")
    return data


def _is_off(value: Any, off: Any) -> bool:
    """Whether a retired key's ``value`` is its off value (an integer for a float's is)."""
    if isinstance(off, bool) or isinstance(value, bool):
        return value is off
    return isinstance(value, int | float) and value == off


def _build(cls: type, data: dict[str, Any], where: str, base: Any = None) -> Any:
    """Instantiate dataclass ``cls`` from ``data`` (over ``base``), rejecting unknown keys."""
    names = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in _table(data, f"[{where}]").items():
        if (where, key) in RETIRED:
            off, why = RETIRED[where, key]
            if _is_off(value, off):
                continue
            raise ConfigError(
                f"[{where}] {key} was retired ({why}); this config sets it to {value!r}, which "
                f"this version of symctl does not run (it runs {off!r}): a run saved with it "
                "needs the version that trained it, a config file can drop the key"
            )
        if key not in names:
            raise ConfigError(f"unknown key {key!r} in [{where}]{suggest(str(key), names)}")
        kwargs[key] = value
    return replace(base, **kwargs) if base is not None else cls(**kwargs)


def config_from_dict(data: dict[str, Any]) -> TrainConfig:
    """Build a config from a dict of the TOML layout (``preset`` optional).

    Raises
    ------
    ConfigError
        If a key is unknown (the message suggests the close match), a value has the wrong
        type or is out of range.
    UnknownNameError
        If a preset, env, evaluation case, method, architecture, activation or
        initialisation name is not known.
    """
    data = dict(_table(data, "a config"))
    base = PRESETS[_preset_name(data.pop("preset"))] if "preset" in data else TrainConfig()
    ppo = _build(PPOConfig, data.pop("ppo", {}), "ppo", base.ppo)
    surrogate = _build(SurrogateConfig, data.pop("surrogate", {}), "surrogate", base.surrogate)
    return _build(TrainConfig, {**data, "ppo": ppo, "surrogate": surrogate}, "top level", base)


def _preset_name(name: Any) -> str:
    if not isinstance(name, str):
        raise ConfigError(f"preset must be a string, got {name!r}")
    name = resolve_preset(name)
    if name not in PRESETS:
        raise UnknownNameError("training preset", name, PRESETS)
    return name


def load_config(preset_or_file: str | Path) -> TrainConfig:
    """A preset by name, or a TOML file with the keys of :class:`TrainConfig`.

    Raises
    ------
    OSError
        If a ``.toml`` file cannot be read.
    ConfigError
        If the file is not valid TOML or its keys do not make a config
        (see :func:`config_from_dict`).
    UnknownNameError
        If the name is neither a preset nor a file.
    """
    text = str(preset_or_file)
    if text.endswith(".toml") or Path(text).is_file():
        with open(text, "rb") as f:
            try:
                data = tomllib.load(f)
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
                raise ConfigError(f"{text} is not a valid TOML file: {err}") from None
        return config_from_dict({"name": Path(text).stem, **data})
    return PRESETS[_preset_name(text)]
