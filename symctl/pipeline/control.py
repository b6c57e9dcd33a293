"""The analysis and benchmark stages: the run's latent model as a plant, analysed and raced.

- :func:`run_plant` builds the :class:`~symctl.control.LatentPlant` of a run from the files
  the equations stage wrote (``latent_model.json`` and the surrogate it names);
- :func:`analyze_run` writes ``DIR/analysis.json``: the equilibria of the latent map at the
  reference command in the latent region the run's data covers, each with eigenvalues,
  controllability, LQR and Lyapunov data, and the closed-loop Jacobian of the run's PPO
  agent;
- :func:`benchmark_run` runs every controller on the real PDE with the evaluation protocol
  and writes ``DIR/benchmark.json`` and ``DIR/benchmark.csv``.

Each stage verifies the run against its manifest (all but its own outputs, which it
rewrites), writes its files atomically and records them in the manifest as the ``analyze``
or ``benchmark`` stage's (:func:`symctl.artifacts.recording_stage`).
"""

from __future__ import annotations

import csv
import io
import os
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from symctl.artifacts import (
    CorruptArtifactError,
    atomic_write_json,
    atomic_write_text,
    read_json,
    read_manifest,
    recording_stage,
)
from symctl.control import LatentPlant, linearise
from symctl.control.analysis import AnalysisResult, analyse, closed_loop_jacobian
from symctl.control.equilibria import latent_region
from symctl.controllers import BASELINES, make_baseline
from symctl.errors import UnknownNameError
from symctl.evaluation import SEEDS, evaluate, evaluation_task
from symctl.rl.latent_filter import LatentEKF
from symctl.rl.observer import Filter, FilteredController, ObservedController
from symctl.runs import (
    ANALYSIS_FORMAT,
    BENCHMARK_FORMAT,
    MissingStageError,
    RunFileError,
    RunInfo,
    load_buffer,
    load_observer,
    load_run,
    read_run,
    stage_file,
    verify_run,
)
from symctl.surrogate import AESINDyC, SurrogateFileError, load_model
from symctl.symbolic.latent_model import LatentModel

__all__ = [
    "BENCHMARK_HEAD",
    "CONTROLLERS",
    "MissingStageError",
    "RunPlant",
    "analyze_run",
    "benchmark_rows",
    "benchmark_run",
    "build_controller",
    "run_plant",
]

#: Every controller the benchmark knows, in the order of its table.
CONTROLLERS = (
    "ppo",
    "nmpc",
    "lmpc",
    "lqr",
    "zero",
    "p",
    "constant",
    "open-loop",
    "reference-lid",
    "baseline-ppo",
)


class ControllerUnavailable(ValueError):
    """A controller cannot be built for this model (say, LQR without a Riccati solution)."""


@dataclass(frozen=True, eq=False)
class RunPlant:
    """A run's latent plant with what it was built from."""

    info: RunInfo
    plant: LatentPlant
    surrogate: AESINDyC
    case: str
    env_overrides: dict[str, Any]
    observer: Filter | None = None  # the filter the policy acts through, if any


def _eval_overrides(info: RunInfo) -> dict[str, Any]:
    return {k: v for k, v in info.config.env_overrides.items() if k != "episode_steps"}


def run_plant(directory: str | os.PathLike[str]) -> RunPlant:
    """The latent plant of a run's exported latent model, on the run's evaluation case.

    Behind the surrogate's own filter the plant's state encoder is its decoder's inverse
    (:meth:`~symctl.control.LatentPlant.with_decoder_inverse`).

    Raises
    ------
    MissingStageError
        If ``symctl equations`` has not run (or not finished) on the directory.
    RunFileError
        If the run fails verification, or the latent model does not belong to the
        surrogate it names.
    """
    return _run_plant(directory)


def _run_plant(directory: str | os.PathLike[str], stage: str | None = None) -> RunPlant:
    """:func:`run_plant`, verifying everything but the outputs of ``stage``."""
    verify_run(directory, skip_stages=() if stage is None else (stage,))
    info = read_run(directory, verify=False)
    if info.config.method != "dyna":
        raise RunFileError(f"{info.directory} is a model-free run: it has no latent model")
    path = stage_file(info.directory, "latent_model.json", "equations")
    try:
        latent = LatentModel.from_json(path.read_bytes())
    except ValueError as err:
        raise CorruptArtifactError(f"{path}: {err}", path) from None
    name = str(latent.provenance.get("surrogate", "surrogate"))
    if f"{name}/surrogate.json" not in read_manifest(info.directory).files:
        raise RunFileError(f"{path} names a surrogate {name!r} the run does not hold", path)
    try:
        surrogate = load_model(info.directory / name)
    except SurrogateFileError as err:
        raise CorruptArtifactError(str(err), info.directory / name) from None
    edited = latent.provenance.get("mode") == "edited"  # a user's model on these encoders
    own = None if edited else LatentModel.from_model(surrogate)
    if own is not None and not np.array_equal(own.coefficients, latent.coefficients):
        raise RunFileError(
            f"{path} does not match the surrogate it names; rerun `symctl equations "
            f"{info.directory}`"
        )
    surrogate = surrogate.double()
    overrides = _eval_overrides(info)
    task = evaluation_task(info.config.eval_case, **overrides)
    plant = LatentPlant.from_surrogate(surrogate, task, latent)
    observer = load_observer(info.directory, verify=False) if info.config.ppo.observer else None
    if isinstance(observer, LatentEKF):  # its estimate is the model's state: act on it
        plant = plant.with_decoder_inverse()
    return RunPlant(info, plant, surrogate, info.config.eval_case, overrides, observer)


def _region(rp: RunPlant, margin: float = 0.1) -> Any:
    """The box of the encoded observations of the run's buffer, widened by ``margin``."""
    buffer = load_buffer(rp.info.directory, verify=False)  # verified by run_plant
    obs = torch.tensor(np.array(buffer.observations), dtype=torch.float64)
    with torch.no_grad():
        z = rp.surrogate.encode(obs).numpy()
    return latent_region(z, margin)


def analyze_run(directory: str | os.PathLike[str], n_starts: int = 64, seed: int = 0) -> dict:
    """Analyse the run's latent model and write ``DIR/analysis.json``; returns its content."""
    rp = _run_plant(directory, "analyze")
    result: AnalysisResult = analyse(rp.plant, region=_region(rp), n_starts=n_starts, seed=seed)
    point = result.linearisation
    controller = load_run(rp.info.directory, verify=False).controller
    # a policy behind a filter acts on the filter's estimate: linearise the two together
    observer = rp.observer
    policy, residual = controller, None
    if isinstance(controller, ObservedController):  # (a residual one: the feedback apart)
        policy, residual = controller.policy, controller.residual

    def ppo(observation: np.ndarray) -> np.ndarray:
        return np.asarray(policy.predict(observation[None])[0][0], np.float64)

    # PPO's float32 network: the default step is the cube root of float32's epsilon
    ppo_loop = closed_loop_jacobian(
        rp.plant, ppo, point.z, step=5e-3, observer=observer, feedback=residual
    )
    data = {
        "format": ANALYSIS_FORMAT[0],
        "format_version": ANALYSIS_FORMAT[1],
        "run": rp.info.directory.name,
        "preset": rp.info.config.name,
        "latent_model": {
            k: rp.plant.latent.provenance.get(k) for k in ("mode", "threshold", "surrogate")
        },
        "active_terms": rp.plant.latent.active_terms,
        **result.to_dict(),
        "ppo_closed_loop": {
            "at": "linearisation point",
            "with_observer": observer is not None,
            **ppo_loop.to_dict(),
        },
    }
    with recording_stage(rp.info.directory, "analyze", lambda: ["analysis.json"]):
        atomic_write_json(rp.info.directory / "analysis.json", data)
    return data


class _Timed:
    """A controller whose ``predict`` calls are timed per member (one control step each)."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.times: list[float] = []

    def predict(
        self,
        observation: NDArray[np.float64],
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float64], Any]:
        """The wrapped controller's ``predict``, timed."""
        tic = time.perf_counter()
        out = self.controller.predict(observation, state, episode_start, deterministic)
        members = max(len(np.atleast_2d(observation)), 1)
        self.times.append((time.perf_counter() - tic) / members)
        return out


def build_controller(
    name: str, rp: RunPlant, horizon: int, baseline: Path | None, task: Any
) -> Any:
    """The controller ``name`` of :data:`CONTROLLERS` for a run's plant on ``task``.

    Where the run's policy acts through an observer (``[ppo] observer``), the model-based
    controllers act on the observer's reconstruction of the observation too
    (:class:`~symctl.rl.observer.FilteredController`); where that observer is the surrogate's
    own filter, the run's plant encodes the reconstruction by the decoder's inverse
    (:meth:`~symctl.control.LatentPlant.with_decoder_inverse`), so they act on the filter's
    latent estimate itself.

    Raises
    ------
    ControllerUnavailable
        If a linear controller has no Riccati solution at the linearisation point.
    """
    from symctl.control.linear import LinearMPC, LQRController
    from symctl.control.nmpc import LatentNMPC

    if name == "ppo":
        return load_run(rp.info.directory, verify=False).controller  # run_plant verified it
    if name == "baseline-ppo":
        if baseline is None:
            raise ValueError("controller baseline-ppo needs --baseline DIR (a model-free run)")
        return load_run(baseline).controller
    if name not in ("nmpc", "lmpc", "lqr"):
        return make_baseline(name, task)
    if name == "nmpc":
        model_based: Any = LatentNMPC(rp.plant, horizon=horizon)
    else:
        point = _linearisation_point(rp)
        lin = linearise(rp.plant, point["z"], point["u"])
        try:
            if name == "lmpc":
                model_based = LinearMPC(rp.plant, lin, horizon=horizon)
            else:
                with warnings.catch_warnings():  # the residual is in benchmark.json instead
                    warnings.simplefilter("ignore", UserWarning)
                    model_based = LQRController(rp.plant, lin)
        except ValueError as err:  # no Riccati solution: (A, B) not stabilisable
            raise ControllerUnavailable(f"{name}: {err}") from None
    if rp.observer is None:
        return model_based
    return FilteredController(model_based, rp.observer)


def _linearisation_point(rp: RunPlant) -> dict[str, Any]:
    """The point of analysis.json (the nearest equilibrium, else the fallback)."""
    path = stage_file(rp.info.directory, "analysis.json", "analyze")
    data = read_json(path, *ANALYSIS_FORMAT)
    try:
        point = data["equilibria"][0] if data["equilibria"] else data["fallback"]
        point = {k: point[k] for k in ("z", "u", "residual")}
    except (KeyError, IndexError, TypeError) as err:
        raise CorruptArtifactError(f"{path} has no linearisation point: {err!r}", path) from None
    return {
        "z": np.asarray(point["z"], np.float64),
        "u": np.asarray(point["u"], np.float64),
        "residual": point["residual"],
        "source": "nearest equilibrium" if data["equilibria"] else "fallback (no equilibrium)",
    }


def default_controllers(rp: RunPlant, baseline: Path | None = None) -> tuple[str, ...]:
    """The controllers of a run's benchmark: model-based, PPO and the env's baselines."""
    family = "ns" if rp.case.startswith("ns") else "burgers"
    names = ["ppo", "nmpc", "lmpc", "lqr", *BASELINES[family]]
    return tuple(names + (["baseline-ppo"] if baseline is not None else []))


def benchmark_run(
    directory: str | os.PathLike[str],
    controllers: Sequence[str] | None = None,
    seeds: Sequence[int] = SEEDS,
    horizon: int = 20,
    baseline: str | os.PathLike[str] | None = None,
    protocol: str = "corrected",
) -> dict[str, Any]:
    """Run each controller on the real PDE and write ``DIR/benchmark.json`` and ``.csv``.

    Burgers runs are also scored on the out-of-distribution ``bell`` case. Returns the
    content of ``benchmark.json``.
    """
    rp = _run_plant(directory, "benchmark")
    baseline_dir = None if baseline is None else Path(baseline)
    names = tuple(controllers) if controllers else default_controllers(rp, baseline_dir)
    for name in names:
        if name not in CONTROLLERS:
            raise UnknownNameError("controller", name, CONTROLLERS)
    cases = {"nominal": rp.case}
    if not rp.case.startswith("ns"):
        cases["bell"] = f"{rp.case}-bell"
    tasks = {key: evaluation_task(case, **rp.env_overrides) for key, case in cases.items()}
    table: dict[str, Any] = {}
    for name in names:
        entry: dict[str, Any] = {"cases": {}, "failures": 0, "diverged": 0}
        times: list[float] = []
        for key, case in cases.items():
            try:
                built = build_controller(name, rp, horizon, baseline_dir, tasks[key])
            except ControllerUnavailable as err:  # say why, and race the others
                entry = {"unavailable": str(err)}
                break
            controller = _Timed(built)
            result = evaluate(controller, case, seeds, protocol, name, task=tasks[key])
            entry["cases"][key] = result.to_dict()
            entry["diverged"] += result.diverged
            entry["failures"] += int(getattr(controller.controller, "n_failures", 0))
            times += controller.times
        if "unavailable" in entry:
            table[name] = entry
            continue
        ms = 1e3 * np.asarray(times)
        entry["latency_ms"] = {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95))}
        table[name] = entry
    data = {
        "format": BENCHMARK_FORMAT[0],
        "format_version": BENCHMARK_FORMAT[1],
        "run": rp.info.directory.name,
        "preset": rp.info.config.name,
        "env": rp.case,
        "protocol": protocol,
        "seeds": [int(s) for s in seeds],
        "horizon": horizon,
        "latent_model": {
            k: rp.plant.latent.provenance.get(k) for k in ("mode", "threshold", "surrogate")
        },
        "model_based_filtered": rp.info.config.ppo.observer,  # FilteredController
        "controllers": table,
    }
    if {"lmpc", "lqr"} & set(names):
        point = _linearisation_point(rp)
        data["linearisation"] = {
            "z": point["z"].tolist(),
            "u": point["u"].tolist(),
            "residual": point["residual"],
            "source": point["source"],
        }
    out = rp.info.directory
    with recording_stage(out, "benchmark", lambda: ["benchmark.json", "benchmark.csv"]):
        atomic_write_json(out / "benchmark.json", _finite(data))
        atomic_write_text(out / "benchmark.csv", _csv(data))
    return data


def _finite(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_finite(v) for v in data]
    if isinstance(data, float) and not np.isfinite(data):
        return None
    return data


BENCHMARK_HEAD = [
    "controller",
    "case",
    "window",
    "per-step reward",
    "diverged",
    "solver failures",
    "latency ms, median (p95)",
]


def benchmark_rows(data: dict[str, Any]) -> list[list[str]]:
    """``benchmark.json`` as table rows under :data:`BENCHMARK_HEAD`.

    One row per controller, case and window; an unavailable controller gets one row
    saying why.
    """
    rows = []
    for name, entry in data["controllers"].items():
        if "unavailable" in entry:
            rows.append([name, "", "", f"unavailable: {entry['unavailable']}", "", "", ""])
            continue
        latency = entry["latency_ms"]
        for case, result in entry["cases"].items():
            for window, w in result["windows"].items():
                rows.append(
                    [
                        name,
                        case,
                        window,
                        f"{w['per_step_mean']:.4g} ± {w['per_step_std']:.2g}",
                        f"{result['diverged']}/{len(result['seeds'])}",
                        str(entry["failures"]),
                        f"{latency['median']:.3g} ({latency['p95']:.3g})",
                    ]
                )
    return rows


def headline_text(data: dict[str, Any]) -> str:
    """``benchmark.json`` as one plain-text table: a row per controller, a column per window.

    What ``symctl run`` prints at its end: the run's controllers side by side on the real PDE
    (per-step reward, mean ± std over the evaluation seeds; higher is better).
    """
    available = {n: e for n, e in data["controllers"].items() if "unavailable" not in e}
    columns = list(
        dict.fromkeys(
            (case, window)
            for entry in available.values()
            for case, result in entry["cases"].items()
            for window in result["windows"]
        )
    )
    head = ["controller", *(f"{case} {window}" for case, window in columns)]
    rows = []
    for name, entry in available.items():
        cells = [name]
        for case, window in columns:
            w = entry["cases"].get(case, {}).get("windows", {}).get(window)
            cells.append(
                "—" if w is None else f"{w['per_step_mean']:.4g} ± {w['per_step_std']:.2g}"
            )
        rows.append(cells)
    widths = [max(len(row[i]) for row in [head, *rows]) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        return "  ".join([first, *(c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True))])

    seeds = ", ".join(map(str, data["seeds"]))
    out = [
        f"per-step reward on the real PDE ({data.get('preset') or 'run'} on {data['env']}; "
        f"evaluation seeds {seeds}; higher is better):",
        line(head),
        *(line(row) for row in rows),
    ]
    out += [
        f"{n}: unavailable ({e['unavailable']})"
        for n, e in data["controllers"].items()
        if n not in available
    ]
    return "\n".join(out) + "\n"


def _csv(data: dict[str, Any]) -> str:
    handle = io.StringIO(newline="")
    writer = csv.writer(handle)
    writer.writerow(
        [
            "controller",
            "case",
            "window",
            "per_step_mean",
            "per_step_std",
            "sum_mean",
            "sum_std",
            "diverged",
            "failures",
            "latency_median_ms",
            "latency_p95_ms",
            "unavailable",
        ]
    )
    for name, entry in data["controllers"].items():
        if "unavailable" in entry:
            writer.writerow([name, "", "", "", "", "", "", "", "", "", "", entry["unavailable"]])
            continue
        for case, result in entry["cases"].items():
            for window, w in result["windows"].items():
                writer.writerow(
                    [
                        name,
                        case,
                        window,
                        w["per_step_mean"],
                        w["per_step_std"],
                        w["sum_mean"],
                        w["sum_std"],
                        result["diverged"],
                        entry["failures"],
                        entry["latency_ms"]["median"],
                        entry["latency_ms"]["p95"],
                        "",
                    ]
                )
    return handle.getvalue()
