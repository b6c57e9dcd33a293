"""Gymnasium registration, the named env presets and the ``make_*`` factories.

``gymnasium.make("symctl/Burgers-v0", **kwargs)`` builds one env and
``gymnasium.make_vec("symctl/Burgers-v0", num_envs=B, **kwargs)`` the batched one (registered
as the ``vector_entry_point``); the keyword arguments are those of the task
(:class:`~symctl.envs.BurgersTask`, :class:`~symctl.envs.NavierStokesTask`) plus
``controlgym_compat``. ``import symctl`` registers the ids.
"""

from __future__ import annotations

import inspect
from types import MappingProxyType
from typing import Any

import gymnasium as gym

from symctl.envs._base import PDEEnv, PDETask, VectorPDEEnv
from symctl.envs.tasks import BurgersTask, NavierStokesTask
from symctl.errors import UnknownNameError, suggest

__all__ = [
    "ENV_PRESETS",
    "burgers_env",
    "burgers_vector_env",
    "make_env",
    "make_task",
    "make_vec_env",
    "navier_stokes_env",
    "navier_stokes_vector_env",
    "register_envs",
]

ENV_PRESETS: MappingProxyType[str, tuple[type[PDETask], dict[str, Any]]] = MappingProxyType(
    {
        "burgers-fo": (BurgersTask, {"n_sensors": 256}),
        "burgers-po": (BurgersTask, {"n_sensors": 48}),
        "burgers-fo-nu001": (BurgersTask, {"n_sensors": 256, "nu": 0.01}),
        "burgers-po-nu001": (BurgersTask, {"n_sensors": 48, "nu": 0.01}),
        "burgers-fo-bell": (
            BurgersTask,
            {"n_sensors": 256, "nu": 0.01, "initial_condition": "bell"},
        ),
        "burgers-po-bell": (
            BurgersTask,
            {"n_sensors": 48, "nu": 0.01, "initial_condition": "bell"},
        ),
        "ns": (NavierStokesTask, {}),
    }
)
"""Preset name -> (task class, keyword arguments)."""


def _build_task(cls: type[PDETask], kwargs: dict[str, Any]) -> tuple[PDETask, bool]:
    """Split off ``controlgym_compat``, check the other names and build the task."""
    kwargs = dict(kwargs)
    compat = bool(kwargs.pop("controlgym_compat", False))
    known = [p for p in inspect.signature(cls).parameters if p != "self"]
    for key in kwargs:
        if key not in known:
            raise TypeError(
                f"{cls.__name__} got an unknown argument {key!r}"
                f"{suggest(key, [*known, 'controlgym_compat'])}; known: "
                f"{', '.join(known)}, controlgym_compat"
            )
    return cls(**kwargs), compat


def burgers_env(**kwargs: Any) -> PDEEnv:
    """Entry point of ``symctl/Burgers-v0``: one Burgers env."""
    return PDEEnv(*_build_task(BurgersTask, kwargs))


def burgers_vector_env(num_envs: int = 1, **kwargs: Any) -> VectorPDEEnv:
    """Vector entry point of ``symctl/Burgers-v0``: ``num_envs`` systems in one solver call."""
    task, compat = _build_task(BurgersTask, kwargs)
    return VectorPDEEnv(task, num_envs, compat)


def navier_stokes_env(**kwargs: Any) -> PDEEnv:
    """Entry point of ``symctl/NavierStokes2D-v0``: one lid-driven cavity env."""
    return PDEEnv(*_build_task(NavierStokesTask, kwargs))


def navier_stokes_vector_env(num_envs: int = 1, **kwargs: Any) -> VectorPDEEnv:
    """Vector entry point of ``symctl/NavierStokes2D-v0``."""
    task, compat = _build_task(NavierStokesTask, kwargs)
    return VectorPDEEnv(task, num_envs, compat)


def make_task(preset: str, **overrides: Any) -> tuple[PDETask, bool]:
    """Build the task of a named preset, with keyword overrides.

    Returns
    -------
    task : PDETask
    controlgym_compat : bool
        Whether ``controlgym_compat=True`` was among the overrides.
    """
    if preset not in ENV_PRESETS:
        raise UnknownNameError("env preset", preset, ENV_PRESETS)
    cls, kwargs = ENV_PRESETS[preset]
    return _build_task(cls, {**kwargs, **overrides})


def make_env(preset: str, **overrides: Any) -> PDEEnv:
    """One env of a named preset (``burgers-fo``, ``burgers-po``, ``ns``, ...)."""
    return PDEEnv(*make_task(preset, **overrides))


def make_vec_env(preset: str, num_envs: int, **overrides: Any) -> VectorPDEEnv:
    """A Gymnasium vector env of ``num_envs`` systems of a named preset."""
    task, compat = make_task(preset, **overrides)
    return VectorPDEEnv(task, num_envs, compat)


def register_envs() -> None:
    """Register ``symctl/Burgers-v0`` and ``symctl/NavierStokes2D-v0`` (idempotent)."""
    for env_id, name in (
        ("symctl/Burgers-v0", "burgers"),
        ("symctl/NavierStokes2D-v0", "navier_stokes"),
    ):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=f"{__name__}:{name}_env",
                vector_entry_point=f"{__name__}:{name}_vector_env",
                disable_env_checker=False,
            )
