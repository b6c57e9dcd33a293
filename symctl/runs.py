"""The run directory: everything needed to inspect or reuse a training run, in safe formats.

::

    DIR/config.json       the resolved TrainConfig (load it with config_from_dict)
    DIR/versions.json     package versions
    DIR/metrics.json      final windows, learning curve, interactions, wall time, fits
    DIR/progress.csv      SB3's logger (and TensorBoard files when tensorboard is installed)
    DIR/buffer.npz        the transition buffer (Dyna)
    DIR/surrogate/        the fitted, thresholded surrogate (Dyna; symctl.surrogate.io)
    DIR/surrogate-dense/  the same surrogate before its final thresholding (Dyna)
    DIR/policy.pt         the PPO policy's state_dict (tensors only)
    DIR/policy.json       what rebuilds the policy: config name, spaces, parameter counts

SB3's own ``.zip`` holds cloudpickled objects and is never written or loaded: the policy is
rebuilt from the config and filled with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

from symctl.config import TrainConfig, config_from_dict, config_to_dict
from symctl.data import TransitionBuffer
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.rl.policy import PolicyController, make_ppo
from symctl.rl.train import TrainResult
from symctl.rl.wrappers import RescaleActions
from symctl.surrogate import AESINDyC, load_model, save_model

__all__ = [
    "LoadedRun",
    "RunFileError",
    "RunInfo",
    "load_buffer",
    "load_run",
    "load_surrogate",
    "read_run",
    "save_run",
]

PACKAGES = ("symctl", "numpy", "scipy", "torch", "gymnasium", "stable-baselines3")


class RunFileError(ValueError):
    """A run directory is missing a file or does not match its config."""


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def save_run(result: TrainResult, directory: str | os.PathLike[str]) -> Path:
    """Write a finished run to ``directory`` (created if needed); returns the directory."""
    path = Path(directory)
    logs = ("progress.csv", "events.")  # what the training logger already wrote there
    if path.exists() and any(not p.name.startswith(logs) for p in path.iterdir()):
        raise RunFileError(f"{path} already holds files; choose an empty or new directory")
    path.mkdir(parents=True, exist_ok=True)
    config = config_to_dict(result.config)
    _write_json(path / "config.json", {**config, "fast": result.fast, "seed": result.seed})
    _write_json(path / "versions.json", {name: version(name) for name in PACKAGES})
    if result.buffer is not None:
        result.buffer.save(path / "buffer.npz")
    if result.surrogate is not None:
        save_model(result.surrogate.model_, path / "surrogate")
    if result.dense_model is not None:
        save_model(result.dense_model, path / "surrogate-dense")
    torch.save(result.model.policy.state_dict(), path / "policy.pt")
    space = result.model.observation_space
    _write_json(
        path / "policy.json",
        {
            "preset": result.config.name,
            "observation_shape": list(space.shape or ()),
            "action_shape": list(result.model.action_space.shape or ()),
            "parameters": result.parameters,
        },
    )
    _write_json(path / "metrics.json", _finite(result.metrics()))  # last: marks a finished run
    return path


def _finite(data: Any) -> Any:
    """``data`` with non-finite floats replaced by None (JSON has no NaN or infinity)."""
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(v) for v in data]
    if isinstance(data, float) and not (data == data and abs(data) != float("inf")):
        return None
    return data


@dataclass(frozen=True)
class LoadedRun:
    """A run read back: its config, metrics, policy controller and surrogate model."""

    config: TrainConfig
    seed: int
    fast: bool
    metrics: dict[str, Any]
    controller: PolicyController
    surrogate: AESINDyC | None


@dataclass(frozen=True)
class RunInfo:
    """What a run directory says about itself: its config, seed, ``fast`` flag and metrics."""

    directory: Path
    config: TrainConfig
    seed: int
    fast: bool
    metrics: dict[str, Any]


def read_run(directory: str | os.PathLike[str]) -> RunInfo:
    """Read a finished run's config and metrics (no models are loaded).

    Raises
    ------
    RunFileError
        If the directory holds no finished run or its config does not parse.
    """
    path = Path(directory)
    try:
        stored = json.loads((path / "config.json").read_text())
        metrics = json.loads((path / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise RunFileError(f"{path} is not a readable run directory: {err}") from None
    try:
        fast, seed = bool(stored.pop("fast")), int(stored.pop("seed"))
        config = config_from_dict(stored)
    except (KeyError, TypeError, ValueError) as err:
        raise RunFileError(f"{path}/config.json is not a run config: {err}") from None
    return RunInfo(path, config, seed, fast, metrics)


def load_surrogate(directory: str | os.PathLike[str], dense: bool = False) -> AESINDyC:
    """The run's deployed (thresholded) surrogate model, or with ``dense`` the one before.

    Raises
    ------
    RunFileError
        If the run has no such model (a model-free run has none).
    """
    path = Path(directory) / ("surrogate-dense" if dense else "surrogate")
    if not path.is_dir():
        what = "dense surrogate (surrogate-dense/)" if dense else "surrogate"
        raise RunFileError(
            f"{Path(directory)} has no {what}: only Dyna runs have a latent model"
            + (", and runs written before it was saved lack the dense one" if dense else "")
        )
    return load_model(path)


def load_buffer(directory: str | os.PathLike[str]) -> TransitionBuffer:
    """The run's transition buffer (Dyna runs).

    Raises
    ------
    RunFileError
        If the run has none.
    """
    path = Path(directory) / "buffer.npz"
    if not path.is_file():
        raise RunFileError(f"{Path(directory)} has no buffer.npz: only Dyna runs keep their data")
    return TransitionBuffer.load(path)


def load_run(directory: str | os.PathLike[str]) -> LoadedRun:
    """Read a run written by :func:`save_run` without retraining anything.

    Raises
    ------
    RunFileError
        If a file is missing or the saved policy does not fit the config's PPO.
    """
    info = read_run(directory)
    path, config, seed, fast, metrics = (
        info.directory,
        info.config,
        info.seed,
        info.fast,
        info.metrics,
    )
    task, _ = make_task(config.env, **config.env_overrides)
    env = RescaleActions(PDEVecEnv(task, config.ppo.n_envs))
    model = make_ppo(config.ppo, env, seed=None)
    try:
        state = torch.load(path / "policy.pt", weights_only=True, map_location="cpu")
        model.policy.load_state_dict(state)
    except Exception as err:  # torch raises several types for corrupt or mismatched files
        raise RunFileError(f"{path}/policy.pt does not fit the config's policy: {err}") from None
    surrogate = load_model(path / "surrogate") if (path / "surrogate").is_dir() else None
    controller = PolicyController(model, task.action_low, task.action_high)
    return LoadedRun(config, seed, fast, metrics, controller, surrogate)
