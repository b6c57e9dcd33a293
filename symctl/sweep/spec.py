"""What a sweep runs: :class:`SweepSpec` (from TOML by :func:`load_spec`) and its points."""

from __future__ import annotations

import math
import numbers
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from itertools import product
from pathlib import Path
from typing import Any

from symctl.config import TrainConfig, config_to_dict, load_config
from symctl.errors import UnknownNameError, suggest

__all__ = [
    "GRIDS",
    "SweepPoint",
    "SweepSpec",
    "SweepSpecError",
    "SweepSpecTypeError",
    "load_spec",
    "points",
]

#: The optional grids, in the order their values appear in a point's directory name. They
#: vary Dyna presets only (a model-free preset has neither a surrogate nor Dyna updates).
GRIDS = ("k_dyn", "architecture", "threshold")


class SweepSpecError(ValueError):
    """A sweep spec is invalid: an unknown key, an empty or repeated value, a bad combination."""


class SweepSpecTypeError(SweepSpecError, TypeError):
    """A value of a sweep spec has the wrong type (``seeds = "0"`` instead of ``[0]``)."""


def _values(name: str, value: Any, kind: str, check: Any = None) -> tuple[Any, ...]:
    """``value`` as a tuple of ``kind`` values, each passing ``check`` (a message or None)."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise SweepSpecTypeError(f"{name} must be a list of {kind}s, got {value!r}")
    items = []
    for item in value:
        converted = _scalar(item, kind)
        if converted is None:
            raise SweepSpecTypeError(f"{name} must be a list of {kind}s, got {item!r} in it")
        problem = check(converted) if check else None
        if problem:
            raise SweepSpecError(f"{name}: {problem}")
        items.append(converted)
    if len(set(map(repr, items))) != len(items):
        raise SweepSpecError(f"{name} repeats a value: {list(value)!r}")
    return tuple(items)


def _scalar(item: Any, kind: str) -> Any:
    """``item`` as a ``kind`` value, or None. Booleans are neither integers nor numbers."""
    if isinstance(item, bool):
        return None
    if kind == "integer" and isinstance(item, numbers.Integral):
        return int(item)
    if kind == "number" and isinstance(item, numbers.Real):
        return float(item)
    if kind == "string" and isinstance(item, str):
        return item
    return None


def _unknown(architecture: str) -> str | None:
    from symctl.surrogate import ARCHITECTURES

    if architecture in ARCHITECTURES:
        return None
    return str(UnknownNameError("surrogate architecture", architecture, ARCHITECTURES))


def _not_a_threshold(value: float) -> str | None:
    return None if math.isfinite(value) and value >= 0 else "must be finite and >= 0"


@dataclass(frozen=True)
class SweepSpec:
    """A grid of training runs: presets x seeds x the optional grids.

    Attributes
    ----------
    presets : sequence of str or TrainConfig
        Preset names (:data:`symctl.config.PRESETS`), TOML config files (``*.toml``, as
        ``symctl train`` takes them) or configs. The point directories are named after
        ``config.name``, so two entries must not share a name.
    seeds : sequence of int
        Training seeds (>= 0).
    k_dyn : sequence of int, optional
        Sets ``ppo_updates_per_collection = k - 1`` (Dyna presets); the real-step budget
        stays the preset's (``burgers-fo-k10-paper`` also halves ``n_collections``).
    architecture : sequence of str, optional
        Surrogate architectures (:data:`symctl.surrogate.ARCHITECTURES`: the latent sizes);
        each must fit the preset's env.
    threshold : sequence of float, optional
        The surrogate's final sparsity threshold (``surrogate.threshold``), which the
        equations, control and benchmark stages take as the run's.
    fast : bool
        Every budget cut (:meth:`TrainConfig.fast`): for tests, never for reporting. It caps
        the PPO updates per collection at 1, so a ``k_dyn`` grid collapses under it.
    pipeline : bool
        Run the whole pipeline per Dyna point (:func:`symctl.pipeline.run.run_pipeline`), or
        only train and save the run; model-free points always only train.

    An empty grid keeps the preset's value; a grid of one value sets it without naming it
    in the directories.
    """

    presets: Sequence[str | TrainConfig]
    seeds: Sequence[int]
    k_dyn: Sequence[int] = ()
    architecture: Sequence[str] = ()
    threshold: Sequence[float] = ()
    fast: bool = False
    pipeline: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.presets, str) or not isinstance(self.presets, Sequence):
            raise SweepSpecTypeError(f"presets must be a list, got {self.presets!r}")
        for preset in self.presets:
            if not isinstance(preset, str | TrainConfig):
                raise SweepSpecTypeError(
                    f"presets must hold preset names, TOML paths or TrainConfigs, got {preset!r}"
                )
        checked = {
            "presets": tuple(self.presets),
            "seeds": _values("seeds", self.seeds, "integer", lambda s: s < 0 and "must be >= 0"),
            "k_dyn": _values("k_dyn", self.k_dyn, "integer", lambda k: k < 1 and "must be >= 1"),
            "architecture": _values("architecture", self.architecture, "string", _unknown),
            "threshold": _values("threshold", self.threshold, "number", _not_a_threshold),
        }
        if not checked["presets"] or not checked["seeds"]:
            raise SweepSpecError("a sweep needs at least one preset and one seed")
        for name in ("fast", "pipeline"):
            if not isinstance(getattr(self, name), bool):
                raise SweepSpecTypeError(
                    f"{name} must be true or false, got {getattr(self, name)!r}"
                )
        for name, value in checked.items():
            object.__setattr__(self, name, value)  # lists -> tuples: hashable and frozen

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (configs given as objects as their dicts)."""
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        data["presets"] = [
            config_to_dict(p) if isinstance(p, TrainConfig) else p for p in self.presets
        ]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep.

    Attributes
    ----------
    name : str
        The run directory relative to the sweep's, ``PRESET[/GRID-VALUES]/seed-S`` with only
        the varied grids named (``burgers-fo-k5-paper/k10-t0.01/seed-2``).
    config : TrainConfig
        The resolved config (not yet cut by ``fast``: training does that).
    params : dict
        The grid values set on the preset (``{"k_dyn": 10, "threshold": 0.01}``).
    pipeline : bool
        Whether the point runs the whole pipeline (a Dyna point of a ``pipeline`` sweep).
    """

    name: str
    preset: str
    seed: int
    config: TrainConfig
    fast: bool
    pipeline: bool
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def trained_config(self) -> TrainConfig:
        """The config as training runs it and the run directory stores it (``fast``: cut)."""
        return self.config.fast() if self.fast else self.config


def _resolve(preset: str | TrainConfig) -> TrainConfig:
    if isinstance(preset, TrainConfig):
        return preset
    return load_config(preset)  # a TOML file or a preset's name (an old name resolves)


def _apply(config: TrainConfig, params: Mapping[str, Any]) -> TrainConfig:
    """``config`` with the grid values set (its ``__post_init__`` validates the result)."""
    surrogate = config.surrogate
    if "architecture" in params:
        surrogate = replace(surrogate, architecture=params["architecture"])
    if "threshold" in params:
        surrogate = replace(surrogate, threshold=params["threshold"])
    updates = config.ppo_updates_per_collection
    if "k_dyn" in params:
        updates = params["k_dyn"] - 1
    return replace(config, ppo_updates_per_collection=updates, surrogate=surrogate)


def _label(grid: str, value: Any) -> str:
    return {"k_dyn": f"k{value}", "architecture": str(value), "threshold": f"t{value:g}"}[grid]


def _check_architecture(config: TrainConfig, name: str) -> None:
    """Raise if the architecture does not fit the env's observation and action sizes."""
    from symctl.envs import make_task
    from symctl.surrogate import ARCHITECTURES

    arch = ARCHITECTURES[config.surrogate.architecture]
    try:
        task, _ = make_task(config.env, **config.env_overrides)
    except Exception:  # the point will fail at run time with the env's own message
        return
    if (arch.n_obs, arch.n_actions) != (task.n_obs, task.n_actions):
        raise SweepSpecError(
            f"{name}: architecture {config.surrogate.architecture!r} is for "
            f"{arch.n_obs} observations and {arch.n_actions} actions, env {config.env!r} has "
            f"{task.n_obs} and {task.n_actions}"
        )


def _points(spec: SweepSpec) -> Iterator[SweepPoint]:
    grids = {g: tuple(getattr(spec, g)) for g in GRIDS}
    named = [g for g in GRIDS if len(grids[g]) > 1]
    configs = [_resolve(p) for p in spec.presets]
    if any(grids.values()) and not any(c.method == "dyna" for c in configs):
        given = ", ".join(g for g in GRIDS if grids[g])
        raise SweepSpecError(f"{given} vary Dyna presets only, and the sweep has none")
    for config in configs:
        dyna = config.method == "dyna"
        combos = product(*(grids[g] or (None,) for g in GRIDS)) if dyna else [(None,) * 3]
        for combo in combos:
            params = {g: v for g, v in zip(GRIDS, combo, strict=True) if v is not None}
            label = "-".join(_label(g, params[g]) for g in named if g in params)
            resolved = _apply(config, params)
            where = "/".join(filter(None, (config.name, label)))
            if "architecture" in params:
                _check_architecture(resolved, where)
            for seed in spec.seeds:
                yield SweepPoint(
                    f"{where}/seed-{seed}",
                    config.name,
                    seed,
                    resolved,
                    spec.fast,
                    spec.pipeline and dyna,
                    params,
                )


def points(spec: SweepSpec) -> list[SweepPoint]:
    """The cartesian product of a spec's presets, grids and seeds, in a stable order.

    Raises
    ------
    SweepSpecError
        If two points would share a directory (two presets of one name), a grid is given
        without a Dyna preset, or an architecture does not fit its preset's env.
    UnknownNameError, ConfigError, OSError
        If a preset is unknown, a config file is invalid or unreadable, or a grid value
        makes an invalid config.
    """
    result = list(_points(spec))
    seen: set[str] = set()
    for point in result:
        if point.name in seen:
            raise SweepSpecError(
                f"two points share the directory {point.name!r}: give the presets distinct names"
            )
        seen.add(point.name)
    return result


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec from TOML (relative config paths are relative to the file).

    ::

        presets = ["burgers-fo-k5-paper", "configs/slow-lr.toml"]
        seeds = [0, 1, 2]
        k_dyn = [5, 10]
        threshold = [0.15, 0.01]
        fast = false
        pipeline = true

    Raises
    ------
    SweepSpecError
        If a key is unknown (the message suggests the close match), a value is invalid or
        the points do not resolve (see :func:`points`); :class:`SweepSpecTypeError` if a value
        has the wrong type.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SweepSpecError(f"{path} is not a valid TOML file: {err}") from None
    names = [f.name for f in fields(SweepSpec)]
    for key in data:
        if key not in names:
            raise SweepSpecError(f"unknown key {key!r} in sweep spec {path}{suggest(key, names)}")
    for key in ("presets", "seeds"):
        if key not in data:
            raise SweepSpecError(f"sweep spec {path} has no {key!r} (a list)")
    presets = data["presets"]
    if isinstance(presets, list):
        presets = [
            str(path.parent / p) if isinstance(p, str) and p.endswith(".toml") else p
            for p in presets
        ]
    spec = SweepSpec(**{**data, "presets": presets})
    points(spec)  # every config resolves and no two points collide
    return spec
