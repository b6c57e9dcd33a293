"""The run directory: everything needed to inspect or reuse a training run, in safe formats.

Every file has a versioned schema, and ``MANIFEST.json`` lists each artifact with its size
and SHA-256 (:mod:`symctl.artifacts`). Every file is written atomically (a temporary file
renamed onto the final name). ``save_run`` writes the manifest last: a directory without one
is an unfinished run. Each later stage updates it for the files it writes.

::

    file                    format   schema (format, version)         writer
    ----------------------  -------  -------------------------------  ----------------------
    MANIFEST.json           JSON     symctl-run 1                     save_run, each stage
    config.json             JSON     symctl-run-config 1: the         save_run
                                     TrainConfig, seed and fast flag
    versions.json           JSON     symctl-versions 1                save_run
    metrics.json            JSON     symctl-metrics 1: final windows, save_run
                                     curve, interactions, fits
    policy.json             JSON     symctl-policy 1: preset, spaces, save_run
                                     parameter counts
    policy.pt               torch    the PPO policy's state_dict      save_run
                                     (tensors; versioned by
                                     policy.json)
    observer.npz            npz      the policy's filter's arrays     save_run ([ppo]
                                     (versioned by policy.json)       observer)
    buffer.npz              npz      format_version 1 (an int64       TransitionBuffer.save
                                     scalar in the file)
    surrogate/              dir      symctl-aesindyc 1 (surrogate.    save_model
                                     json; surrogate.pt its tensors)
    surrogate-dense/        dir      as surrogate/ (before the final  save_run (Dyna)
                                     thresholding)
    latent_model.json       JSON     symctl-latent-model 1            symctl equations
    equations.tex, .md      text     for people; never read back      symctl equations
    c/                      C        CasADi's generated code          symctl equations --c-code
    surrogate-threshold-T/  dir      as surrogate/                    symctl equations
                                                                      --threshold T
    analysis.json           JSON     symctl-analysis 1                symctl analyze
    benchmark.json          JSON     symctl-benchmark 1               symctl benchmark
    benchmark.csv           CSV      a header row; for spreadsheets,  symctl benchmark
                                     never read back

Not listed in the manifest, and never loaded by symctl as data: ``report/`` (derived pages
and figures, rewritten by every ``symctl report``), the training logs (``progress*.csv``,
TensorBoard's ``events.*``) and the resume checkpoints (``checkpoint-NNNNN/``, see
:mod:`symctl.rl.checkpoint`).

Loading checks the manifest first (:func:`verify_run`: schema version, every listed file
present with its size and checksum, every JSON file of its format and version, and of the
run's preset), then each file's own schema. SB3's own ``.zip`` holds cloudpickled objects and
is never written or loaded: the policy is rebuilt from the config and filled with
``torch.load(weights_only=True)``; ``.npz`` files are read with ``allow_pickle=False``.
"""

from __future__ import annotations

import fnmatch
import os
from collections.abc import Collection
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.vec_env import VecEnv

from symctl import artifacts
from symctl.artifacts import (
    MANIFEST,
    CorruptArtifactError,
    FileRecord,
    IncompatibleVersionError,
    Manifest,
    MissingArtifactError,
    MissingStageError,
    PresetMismatchError,
    RunFileError,
    UnfinishedRunError,
    atomic_write,
    atomic_write_json,
    read_json,
)
from symctl.config import PPOConfig, TrainConfig, config_from_dict, config_to_dict
from symctl.data import TransitionBuffer
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.rl.latent_filter import LatentEKF
from symctl.rl.observer import (
    Filter,
    LinearObserver,
    ObserverVecEnv,
    TrainedController,
    policy_controller,
)
from symctl.rl.policy import make_ppo
from symctl.rl.train import TrainResult
from symctl.rl.wrappers import PhaseVecEnv, RescaleActions, phase_scale
from symctl.surrogate import (
    AESINDyC,
    SurrogateFileError,
    load_model,
    save_model,
)
from symctl.surrogate import io as surrogate_io
from symctl.symbolic import latent_model

__all__ = [
    "JSON_SCHEMAS",
    "CorruptArtifactError",
    "IncompatibleVersionError",
    "LoadedRun",
    "MissingArtifactError",
    "MissingStageError",
    "PresetMismatchError",
    "RunFileError",
    "RunInfo",
    "UnfinishedRunError",
    "load_buffer",
    "load_observer",
    "load_run",
    "load_surrogate",
    "read_run",
    "save_run",
    "stage_file",
    "verify_run",
]

PACKAGES = ("symctl", "numpy", "scipy", "torch", "gymnasium", "stable-baselines3")

CONFIG_FORMAT = ("symctl-run-config", 1)
VERSIONS_FORMAT = ("symctl-versions", 1)
METRICS_FORMAT = ("symctl-metrics", 1)
POLICY_FORMAT = ("symctl-policy", 1)
ANALYSIS_FORMAT = ("symctl-analysis", 1)
BENCHMARK_FORMAT = ("symctl-benchmark", 1)

#: The (format, format_version) of every JSON file of a run directory, by path pattern.
JSON_SCHEMAS: dict[str, tuple[str, int]] = {
    "config.json": CONFIG_FORMAT,
    "versions.json": VERSIONS_FORMAT,
    "metrics.json": METRICS_FORMAT,
    "policy.json": POLICY_FORMAT,
    "latent_model.json": (latent_model.FORMAT, latent_model.FORMAT_VERSION),
    "analysis.json": ANALYSIS_FORMAT,
    "benchmark.json": BENCHMARK_FORMAT,
    "surrogate*/surrogate.json": (surrogate_io.FORMAT, surrogate_io.FORMAT_VERSION),
}

#: Where each JSON file says which preset it belongs to.
_PRESET_KEYS: dict[str, tuple[str, ...]] = {
    "config.json": ("name",),
    "metrics.json": ("preset",),
    "policy.json": ("preset",),
    "latent_model.json": ("provenance", "preset"),
    "analysis.json": ("preset",),
    "benchmark.json": ("preset",),
}

_TRAIN_FILES = (
    "config.json",
    "versions.json",
    "buffer.npz",
    "surrogate",
    "surrogate-dense",
    "policy.pt",
    "observer.npz",
    "policy.json",
    "metrics.json",
)


def _write_json(path: Path, data: Any) -> None:
    atomic_write_json(path, data, indent=2)


def save_run(result: TrainResult, directory: str | os.PathLike[str]) -> Path:
    """Write a finished run to ``directory`` (created if needed); returns the directory.

    Every file is written atomically; ``MANIFEST.json``, written last, marks the run as
    finished.
    """
    path = Path(directory)
    logs = ("progress", "events.", "checkpoint-")  # what training already wrote there
    if path.exists() and any(not p.name.startswith(logs) for p in path.iterdir()):
        raise RunFileError(f"{path} already holds files; choose an empty or new directory")
    path.mkdir(parents=True, exist_ok=True)
    config = config_to_dict(result.config)
    fmt, fmt_version = CONFIG_FORMAT
    _write_json(
        path / "config.json",
        {
            "format": fmt,
            "format_version": fmt_version,
            **config,
            "fast": result.fast,
            "seed": result.seed,
        },
    )
    fmt, fmt_version = VERSIONS_FORMAT
    packages = {name: version(name) for name in PACKAGES}
    _write_json(
        path / "versions.json",
        {"format": fmt, "format_version": fmt_version, "packages": packages},
    )
    if result.buffer is not None:
        result.buffer.save(path / "buffer.npz")
    if result.surrogate is not None:
        save_model(result.surrogate.model_, path / "surrogate")
    if result.dense_model is not None:
        save_model(result.dense_model, path / "surrogate-dense")
    state = result.model.policy.state_dict()
    atomic_write(path / "policy.pt", lambda handle: torch.save(state, handle))
    if result.observer is not None:
        result.observer.save(path / "observer.npz")
    space = result.model.observation_space
    fmt, fmt_version = POLICY_FORMAT
    _write_json(
        path / "policy.json",
        {
            "format": fmt,
            "format_version": fmt_version,
            "preset": result.config.name,
            "observation_shape": list(space.shape or ()),
            "action_shape": list(result.model.action_space.shape or ()),
            "parameters": result.parameters,
        },
    )
    fmt, fmt_version = METRICS_FORMAT
    metrics = {"format": fmt, "format_version": fmt_version, **_finite(result.metrics())}
    _write_json(path / "metrics.json", metrics)
    names = [name for name in _TRAIN_FILES if (path / name).exists()]
    artifacts.write_manifest(
        path, Manifest(result.config.name, artifacts.record_files(path, names))
    )  # last: marks a finished run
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


# -- verification ----------------------------------------------------------------------------


def _schema(name: str) -> tuple[str, int] | None:
    for pattern, schema in JSON_SCHEMAS.items():
        if fnmatch.fnmatchcase(name, pattern):
            return schema
    return None


def _hint(root: Path) -> Any:
    def hint(name: str, record: FileRecord) -> str:
        if record.stage == "train":
            return "training's files cannot be rebuilt: train the run again"
        return f"run `symctl {record.stage} {root}` to write it again"

    return hint


def _check_json(root: Path, name: str, preset: str) -> None:
    """Check one JSON file's format, version and preset against the run's."""
    schema = _schema(name)
    if schema is None:
        return
    path = root / name
    data = read_json(path, *schema)
    keys = _PRESET_KEYS.get(name)
    if keys is None:
        return
    value: Any = data
    for key in keys:
        value = value.get(key) if isinstance(value, dict) else None
    if value != preset:
        raise PresetMismatchError(
            f"{path} belongs to preset {value!r}, but the run is of preset {preset!r} (see "
            f"{MANIFEST}); was it copied from another run?",
            path,
        )


def verify_run(
    directory: str | os.PathLike[str],
    preset: str | None = None,
    only: Collection[str] | None = None,
    skip_stages: Collection[str] = (),
) -> Manifest:
    """Check a run directory against its manifest; returns the manifest.

    Parameters
    ----------
    directory : path
        A run directory written by :func:`save_run`.
    preset : str, optional
        The preset the run must be of.
    only : collection of str, optional
        Check only these files or directories (and ``config.json``); all by default.
    skip_stages : collection of str
        Do not check the files of these stages (a stage rewriting its own outputs).

    Raises
    ------
    UnfinishedRunError
        If there is no ``MANIFEST.json`` (an unfinished run, or one older than manifests).
    IncompatibleVersionError
        If the manifest or a JSON file is of another schema or version.
    MissingArtifactError
        If a listed file is missing.
    CorruptArtifactError
        If a listed file is truncated, differs from its checksum or does not parse.
    PresetMismatchError
        If a file belongs to another preset than the run (or than ``preset``).
    """
    root = Path(directory)
    manifest = artifacts.read_manifest(root)
    if preset is not None and manifest.preset != preset:
        raise PresetMismatchError(
            f"{root} is a run of preset {manifest.preset!r}, not {preset!r}", root / MANIFEST
        )
    if "config.json" not in manifest.files:
        raise CorruptArtifactError(f"{root}/{MANIFEST} does not list config.json", root / MANIFEST)
    selected = None if only is None else {"config.json", *only}
    try:
        artifacts.check_files(root, manifest, selected, skip_stages, _hint(root))
    except CorruptArtifactError as err:
        raise (_json_problem(root, err.path, manifest.preset) or err) from None
    for name, record in manifest.files.items():
        if record.stage in skip_stages or (selected is not None and not _under(name, selected)):
            continue
        _check_json(root, name, manifest.preset)
    return manifest


def _under(name: str, names: Collection[str]) -> bool:
    return any(name == n or name.startswith(n.rstrip("/") + "/") for n in names)


def _json_problem(root: Path, path: Path | None, preset: str) -> RunFileError | None:
    """Why a changed JSON file that still parses differs, if it says: version or preset."""
    if path is None or not path.is_relative_to(root):
        return None
    try:
        _check_json(root, path.relative_to(root).as_posix(), preset)
    except (IncompatibleVersionError, PresetMismatchError) as err:
        return err
    except RunFileError:  # it does not parse: the checksum error says enough
        return None
    return None


def stage_file(directory: str | os.PathLike[str], name: str, command: str) -> Path:
    """The path of a stage's output ``name``, checked against the manifest.

    Raises
    ------
    MissingStageError
        If the manifest does not list it: the stage (``symctl COMMAND``) has not run, or did
        not finish.
    MissingArtifactError, CorruptArtifactError
        If it is listed but missing, truncated or corrupt.
    """
    root = Path(directory)
    manifest = artifacts.read_manifest(root)
    path = root / name
    if name not in manifest.files:
        state = "did not finish" if path.exists() else "has not run"
        raise MissingStageError(
            f"{root} has no {name} ({command} {state}); run `symctl {command} {root}` first",
            path,
        )
    artifacts.check_files(root, manifest, [name], hint=_hint(root))
    return path


# -- reading ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoadedRun:
    """A run read back: its config, metrics, policy controller and surrogate model."""

    config: TrainConfig
    seed: int
    fast: bool
    metrics: dict[str, Any]
    controller: TrainedController
    surrogate: AESINDyC | None


@dataclass(frozen=True)
class RunInfo:
    """What a run directory says about itself: its config, seed, ``fast`` flag and metrics."""

    directory: Path
    config: TrainConfig
    seed: int
    fast: bool
    metrics: dict[str, Any]


def _without_format(data: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in data.items() if k not in ("format", "format_version")}


def read_run(directory: str | os.PathLike[str], verify: bool = True) -> RunInfo:
    """Read a finished run's config and metrics (no models are loaded).

    A config saved before one of its keys existed reads with that key's default, which is
    the behaviour of the code that trained it: a Navier--Stokes run written before
    ``[ppo] phase`` reads as ``phase = false`` and acts, as it was trained, without the phase.

    Parameters
    ----------
    directory : path
    verify : bool
        Check the whole directory against its manifest first (:func:`verify_run`).

    Raises
    ------
    RunFileError
        If the directory holds no finished run (:class:`UnfinishedRunError`), fails
        verification (a subclass naming the file), or its config does not parse.
    """
    path = Path(directory)
    if verify:
        verify_run(path)
    stored = _without_format(read_json(path / "config.json", *CONFIG_FORMAT))
    metrics = _without_format(read_json(path / "metrics.json", *METRICS_FORMAT))
    try:
        fast, seed = stored.pop("fast"), stored.pop("seed")
        if not isinstance(fast, bool) or isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"fast must be a bool and seed an int, got {fast!r} and {seed!r}")
        config = config_from_dict(stored)
    except Exception as err:  # any malformed config is a file error, whatever raised it
        raise CorruptArtifactError(
            f"{path}/config.json is not a run config: {err}", path / "config.json"
        ) from None
    return RunInfo(path, config, seed, fast, metrics)


def load_surrogate(
    directory: str | os.PathLike[str], dense: bool = False, verify: bool = True
) -> AESINDyC:
    """The run's deployed (thresholded) surrogate model, or with ``dense`` the one before.

    Raises
    ------
    RunFileError
        If the run has no such model (a model-free run has none), or it fails verification.
    """
    name = "surrogate-dense" if dense else "surrogate"
    path = Path(directory) / name
    if not path.is_dir():
        what = "dense surrogate (surrogate-dense/)" if dense else "surrogate"
        raise RunFileError(
            f"{Path(directory)} has no {what}: only Dyna runs have a latent model"
            + (", and runs written before it was saved lack the dense one" if dense else ""),
            path,
        )
    if verify:
        verify_run(directory, only=[name])
    return _load_model(path)


def _load_model(path: Path) -> AESINDyC:
    try:
        return load_model(path)
    except SurrogateFileError as err:
        raise CorruptArtifactError(str(err), path) from None


def load_buffer(directory: str | os.PathLike[str], verify: bool = True) -> TransitionBuffer:
    """The run's transition buffer (Dyna runs).

    Raises
    ------
    RunFileError
        If the run has none, or it fails verification.
    """
    path = Path(directory) / "buffer.npz"
    if not path.is_file():
        raise RunFileError(
            f"{Path(directory)} has no buffer.npz: only Dyna runs keep their data", path
        )
    if verify:
        verify_run(directory, only=["buffer.npz"])
    return TransitionBuffer.load(path)


def load_observer(directory: str | os.PathLike[str], verify: bool = True) -> Filter:
    """The filter the run's policy acts through (``[ppo] observer``, ``observer_model``).

    Raises
    ------
    RunFileError
        If the run has none, it fails verification, or it does not fit the run's env.
    """
    info = read_run(directory, verify)
    task, _ = make_task(info.config.env, **info.config.env_overrides)
    return _load_observer(info.directory, task.n_obs, task.n_actions, info.config.ppo)


def _load_observer(path: Path, n_obs: int, n_actions: int, ppo: PPOConfig) -> Filter:
    file = path / "observer.npz"
    if not file.is_file():
        raise MissingArtifactError(f"{path} has no observer.npz, which its config needs", file)
    try:
        if ppo.observer_model == "surrogate":
            latent = LatentEKF.load(file)
            widths = latent.decoder.shape[0], latent.control_map.shape[1]
            observer: Filter = latent
        else:
            linear = LinearObserver.load(file)
            widths = linear.directions.shape[1], linear.b.shape[1]
            observer = linear
    except ValueError as err:
        raise CorruptArtifactError(str(err), file) from None
    if widths != (n_obs, n_actions):
        raise CorruptArtifactError(
            f"{file} filters {widths[0]} observations and {widths[1]} actions; the run's env "
            f"has {n_obs} and {n_actions}",
            file,
        )
    return observer


def load_run(directory: str | os.PathLike[str], verify: bool = True) -> LoadedRun:
    """Read a run written by :func:`save_run` without retraining anything.

    Parameters
    ----------
    directory : path
    verify : bool
        Check the whole directory against its manifest first (:func:`verify_run`).

    Raises
    ------
    RunFileError
        If the run fails verification (a subclass naming the file), or the saved policy
        does not fit the config's PPO.
    """
    info = read_run(directory, verify)
    path, config = info.directory, info.config
    description = read_json(path / "policy.json", *POLICY_FORMAT)
    if description.get("preset") != config.name:
        raise PresetMismatchError(
            f"{path}/policy.json belongs to preset {description.get('preset')!r}, the run "
            f"to {config.name!r}",
            path / "policy.json",
        )
    task, _ = make_task(config.env, **config.env_overrides)
    rescaled = RescaleActions(PDEVecEnv(task, config.ppo.n_envs))
    observer = (
        _load_observer(path, task.n_obs, task.n_actions, config.ppo)
        if config.ppo.observer
        else None
    )
    env: VecEnv = rescaled if observer is None else ObserverVecEnv(rescaled, observer)
    if config.ppo.phase:
        env = PhaseVecEnv(env, phase_scale(task))
    shapes = [list(env.observation_space.shape or ()), list(env.action_space.shape or ())]
    if [description.get("observation_shape"), description.get("action_shape")] != shapes:
        raise CorruptArtifactError(
            f"{path}/policy.json describes other spaces than the config's env {shapes}",
            path / "policy.json",
        )
    model = make_ppo(config.ppo, env, seed=None)
    try:
        state = torch.load(path / "policy.pt", weights_only=True, map_location="cpu")
        model.policy.load_state_dict(state)
    except Exception as err:  # torch raises several types for corrupt or mismatched files
        raise CorruptArtifactError(
            f"{path}/policy.pt does not fit the config's policy: {err}", path / "policy.pt"
        ) from None
    surrogate = _load_model(path / "surrogate") if (path / "surrogate").is_dir() else None
    controller = policy_controller(model, task, config.ppo, observer)
    return LoadedRun(config, info.seed, info.fast, info.metrics, controller, surrogate)
