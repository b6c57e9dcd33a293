"""Checkpoints of a Dyna training run, so that an interrupted run resumes where it stopped.

After every collection (real data, refit, evaluation) :func:`train_dyna` writes
``DIR/checkpoint-NNNNN/`` (``NNNNN``: collections done), and after every evaluation chunk
:func:`train_model_free` does the same (``NNNNN``: PPO updates done), holding everything the
rest of the run depends on:

::

    state.json     written last: the loop position, real-step counts, the learning curve and
                   the surrogate fits so far, the seed streams' position, the states of every
                   random generator (numpy's global one, the real collector's members, the
                   warm-up actions'), SB3's counters, and the config it belongs to
    buffer.npz     the transition buffer (Dyna)
    surrogate/     the surrogate model (Dyna; symctl.surrogate.io)
    surrogate-dense/  with ``threshold_every_refit``: the last refit's model before its
                   thresholding (the state holds that thresholding's record)
    arrays.npz     the real training env's states and SB3's last observations (model-free:
                   that env carries on between PPO updates)
    ppo.pt         the policy's and its optimiser's state_dicts and torch's RNG state
                   (tensors and numbers only: read with ``weights_only=True``)

A checkpoint directory without ``state.json`` was interrupted while being written and is
ignored; once a new one is complete the older ones are removed. Resuming rebuilds the run
exactly as a fresh start does (so every object is in the state its constructor gives),
then overwrites the state with the checkpoint's: with one seed, a resumed run ends in the
same state as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from symctl.config import config_from_dict, config_to_dict
from symctl.errors import ConfigError, UnknownNameError

__all__ = [
    "FORMAT",
    "Checkpoint",
    "CheckpointError",
    "latest_checkpoint",
    "remove_checkpoints",
    "write_checkpoint",
]

FORMAT, FORMAT_VERSION = "symctl-checkpoint", 1
_PREFIX = "checkpoint-"


class CheckpointError(ValueError):
    """A run cannot be resumed: no checkpoint, or one of another config or seed."""


@dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint read back."""

    directory: Path
    state: dict[str, Any]
    ppo: dict[str, Any]

    def arrays(self) -> dict[str, np.ndarray]:
        """The checkpoint's ``arrays.npz`` (empty when it has none)."""
        path = self.directory / "arrays.npz"
        if not path.is_file():
            return {}
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, ValueError) as err:
            raise CheckpointError(f"{path} is unreadable: {err}") from None


def _legacy_numpy_state() -> dict[str, Any]:
    # SB3 shuffles its minibatches with numpy's legacy global generator
    name, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    return {
        "name": name,
        "keys": np.asarray(keys).tolist(),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached": float(cached),
    }


def _set_legacy_numpy_state(s: dict[str, Any]) -> None:
    keys = np.array(s["keys"], dtype=np.uint32)
    np.random.set_state((s["name"], keys, s["pos"], s["has_gauss"], s["cached"]))  # noqa: NPY002


def _python_state() -> list[Any]:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_python_state(s: list[Any]) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))


def global_rng_states() -> dict[str, Any]:
    """The JSON-ready states of numpy's and Python's global generators (SB3 uses them)."""
    return {"numpy": _legacy_numpy_state(), "python": _python_state()}


def set_global_rng_states(states: dict[str, Any]) -> None:
    """Restore :func:`global_rng_states`."""
    _set_legacy_numpy_state(states["numpy"])
    _set_python_state(states["python"])


def write_checkpoint(
    directory: Path,
    done: int,
    state: dict[str, Any],
    model: Any,
    buffer: Any = None,
    surrogate_model: Any = None,
    arrays: dict[str, np.ndarray] | None = None,
    dense_model: Any = None,
) -> Path:
    """Write checkpoint ``done`` into ``directory`` (state.json last) and drop older ones.

    ``arrays`` (saved as ``arrays.npz``) holds what else the run needs, such as the states
    of a real env that carries on between PPO updates.
    """
    from symctl.surrogate import save_model

    path = directory / f"{_PREFIX}{done:05d}"
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    if buffer is not None:
        buffer.save(path / "buffer.npz")
    if surrogate_model is not None:
        save_model(surrogate_model, path / "surrogate")
    if dense_model is not None:
        save_model(dense_model, path / "surrogate-dense")
    if arrays:
        np.savez(path / "arrays.npz", allow_pickle=False, **arrays)
    torch.save(
        {
            "policy": model.policy.state_dict(),
            "optimizer": model.policy.optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
        },
        path / "ppo.pt",
    )
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "done": done, **state}
    temporary = path / "state.json.tmp"
    with temporary.open("w") as handle:
        json.dump(payload, handle)  # Infinity is valid here: a diverged rollout error is inf
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path / "state.json")  # the checkpoint is complete from here on
    for old in directory.glob(f"{_PREFIX}*"):
        if old != path and old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
    return path


def latest_checkpoint(directory: Path, config: Any, seed: int, fast: bool) -> Checkpoint:
    """The newest complete checkpoint in ``directory``, checked against the config and seed.

    Raises
    ------
    CheckpointError
        If there is none, or it belongs to another config, seed or budget.
    """
    complete = sorted(p for p in directory.glob(f"{_PREFIX}*") if (p / "state.json").is_file())
    if not complete:
        raise CheckpointError(
            f"{directory} holds no complete checkpoint to resume from (they are written after "
            "every collection of a Dyna run)"
        )
    path = complete[-1]
    try:
        state = json.loads((path / "state.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}/state.json is unreadable: {err}") from None
    if state.get("format") != FORMAT or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a {FORMAT} of version {FORMAT_VERSION}")
    differs = _config_differences(state.get("config"), config)
    differs += [key for key, value in (("seed", seed), ("fast", fast)) if state.get(key) != value]
    if differs:
        raise CheckpointError(
            f"{path} belongs to another run (it differs in {', '.join(differs)}); resume with the "
            "run's own config, --seed and --fast"
        )
    try:
        ppo = torch.load(path / "ppo.pt", weights_only=True, map_location="cpu")
    except Exception as err:  # torch raises several types for corrupt files
        raise CheckpointError(f"{path}/ppo.pt is unreadable: {err}") from None
    return Checkpoint(path, state, ppo)


def _config_differences(saved: Any, config: Any) -> list[str]:
    """The keys (``ppo.n_samples``, ...) in which a checkpoint's config differs from ``config``.

    Keys the saved config lacks, added to symctl after it was written, take their defaults,
    which keep the behaviour of the version that wrote it.
    """
    try:
        saved = config_to_dict(config_from_dict(saved))
    except (ConfigError, UnknownNameError, TypeError) as err:
        return [f"config (not one this version reads: {err})"]
    current = config_to_dict(config)
    differs = []
    for key, value in current.items():
        if key in ("ppo", "surrogate"):  # the tables, key by key
            differs += [f"{key}.{sub}" for sub in value if saved[key][sub] != value[sub]]
        elif saved[key] != value:
            differs.append(key)
    return differs


def generator_state(generator: np.random.Generator) -> dict[str, Any]:
    """A numpy Generator's bit-generator state (JSON-ready: ints and strings)."""
    return dict(generator.bit_generator.state)


def set_generator_state(generator: np.random.Generator, state: dict[str, Any]) -> None:
    """Restore :func:`generator_state`."""
    generator.bit_generator.state = state


def remove_checkpoints(directory: Path) -> None:
    """Delete a finished run's checkpoints (call after the run is saved)."""
    for path in Path(directory).glob(f"{_PREFIX}*"):
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
