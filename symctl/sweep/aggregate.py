"""Mean ± std over training seeds of a sweep's runs: ``aggregate.json``, ``.md`` and a figure.

Runs are grouped by their directory minus the ``seed-S`` level (``burgers-fo-k5-paper/k10/seed-2``
joins ``burgers-fo-k5-paper/k10``), so any tree of run directories aggregates, a sweep's or one of
``symctl train`` runs laid out as ``PRESET/seed-S``. An aggregated window has the schema of
``symctl evaluate``'s (:class:`symctl.evaluation.WindowStats`), its spreads over the training
seeds: ``per_step_mean`` and ``sum_mean`` are means over the runs of theirs, ``per_step_std``
and ``sum_std`` the standard deviations (``ddof = 0``) of the same.
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from symctl.sweep.engines import SWEEP_FILE, _atomic_write_json

__all__ = [
    "RESULT_COLUMNS",
    "aggregate",
    "format_stat",
    "markdown_tables",
    "plot_sample_efficiency",
    "result_cells",
    "window_stats",
    "write_aggregate",
]

FORMAT, FORMAT_VERSION = "symctl-sweep-aggregate", 1
_SEED_DIR = re.compile(r"seed-\d+")

#: The header of :func:`result_cells` (the paper-experiments report's columns).
RESULT_COLUMNS = (
    "seeds",
    "real steps",
    "train (NS: episode)",
    "extrapolation",
    "bell train",
    "bell extrapolation",
    "diverged",
    "wall time",
)


def _values(items: Sequence[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in items])


def _spread(values: Sequence[Any]) -> dict[str, float]:
    x = _values(values)
    return {"mean": float(np.mean(x)), "std": float(np.std(x)), "max": float(np.max(x))}


def window_stats(windows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One window over several runs, in the window schema (see the module docstring).

    Parameters
    ----------
    windows : sequence of dict
        One window (``per_step_mean``, ``sum_mean``, ``steps``, ...) per run.
    """
    per_step = _values([w["per_step_mean"] for w in windows])
    sums = _values([w["sum_mean"] for w in windows])
    return {
        "per_step_mean": float(np.mean(per_step)),
        "per_step_std": float(np.std(per_step)),
        "sum_mean": float(np.mean(sums)),
        "sum_std": float(np.std(sums)),
        "steps": windows[0]["steps"],
    }


def _windows(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``{"windows", "diverged", "n_runs"}`` of evaluation results (``windows`` dicts)."""
    names = list(results[0]["windows"])
    return {
        "windows": {n: window_stats([r["windows"][n] for r in results]) for n in names},
        "diverged": int(sum(r["diverged"] for r in results)),
        "n_runs": len(results),
    }


def _curve(curves: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """The learning curves' mean and std over runs at each evaluation (the shortest's)."""
    length = min(len(c) for c in curves)
    names = list(curves[0][0]["windows"]) if length else []
    stats: dict[str, Any] = {}
    for name in names:
        y = np.array(
            [
                _values([c[k]["windows"][name]["per_step_mean"] for k in range(length)])
                for c in curves
            ]
        )
        stats[name] = {"mean": y.mean(axis=0).tolist(), "std": y.std(axis=0).tolist()}
    return {
        "fom_interactions": [curves[0][k]["fom_interactions"] for k in range(length)],
        "windows": stats,
    }


def _benchmark(tables: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per controller and case, the windows over the runs where the controller ran."""
    names = list(dict.fromkeys(n for t in tables for n in t["controllers"]))
    result: dict[str, Any] = {}
    for name in names:
        ran = [t["controllers"][name] for t in tables if "cases" in t["controllers"].get(name, {})]
        if not ran:
            continue
        cases = list(ran[0]["cases"])
        result[name] = {
            "n_runs": len(ran),
            "cases": {c: _windows([r["cases"][c] for r in ran if c in r["cases"]]) for c in cases},
        }
    return result


def _key(out: Path, directory: Path) -> str:
    rel = directory.relative_to(out)
    if _SEED_DIR.fullmatch(rel.name):
        rel = rel.parent
    return rel.as_posix()


def _finished_runs(out: Path, fast: bool | None) -> tuple[list[Any], list[dict[str, str]]]:
    from symctl.runs import RunFileError, read_run

    runs, skipped = [], []
    for metrics in sorted(out.rglob("metrics.json")):
        directory = metrics.parent
        try:
            info = read_run(directory)
        except RunFileError as err:  # unfinished, failed or corrupt: not aggregated
            skipped.append({"run": directory.relative_to(out).as_posix(), "reason": str(err)})
            continue
        if fast is None or info.fast == fast:
            runs.append(info)
    return runs, skipped


def _costs(out: Path) -> dict[str, Any]:
    try:
        return json.loads((out / SWEEP_FILE).read_text()).get("points", {})
    except (OSError, ValueError, AttributeError):
        return {}


def _group(out: Path, runs: Sequence[Any], costs: Mapping[str, Any]) -> dict[str, Any]:
    config = runs[0].config
    if any(r.config != config for r in runs):
        warnings.warn(
            f"{_key(out, runs[0].directory)} holds runs of different configs; aggregating "
            "them as one",
            stacklevel=3,
        )
    dyna = config.method == "dyna"
    metrics = [r.metrics for r in runs]
    names = [r.directory.relative_to(out).as_posix() for r in runs]
    bell = [m["final"]["bell"] for m in metrics if m["final"].get("bell")]
    group: dict[str, Any] = {
        "preset": config.name,
        "method": config.method,
        "env": config.env,
        "eval_case": config.eval_case,
        "env_overrides": {k: v for k, v in config.env_overrides.items() if k != "episode_steps"},
        "k_dyn": config.ppo_updates_per_collection + 1 if dyna else None,
        "architecture": config.surrogate.architecture if dyna else None,
        "threshold": config.surrogate.threshold if dyna else None,
        "fast": runs[0].fast,
        "seeds": [r.seed for r in runs],
        "runs": names,
        "n_runs": len(runs),
        "fom_interactions": metrics[0]["fom_interactions"],
        "final": {
            **_windows([m["final"] for m in metrics]),
            "bell": _windows(bell) if bell else None,
        },
        "curve": _curve([m["curve"] for m in metrics]),
        "wall_time_s": _spread([m["wall_time_s"] for m in metrics]),
    }
    measured = [costs[n] for n in names if costs.get(n, {}).get("cpu_s") is not None]
    if measured:
        group["cost"] = {
            key: _spread([c[key] for c in measured]) for key in ("cpu_s", "peak_rss_mb", "wall_s")
        }
    tables = [
        json.loads((r.directory / "benchmark.json").read_text())
        for r in runs
        if (r.directory / "benchmark.json").is_file()
    ]
    group["benchmark"] = _benchmark(tables) if len(tables) == len(runs) else None
    return group


def _json_ready(data: Any) -> Any:
    """``data`` with non-finite floats as None (JSON has no NaN)."""
    if isinstance(data, dict):
        return {k: _json_ready(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_json_ready(v) for v in data]
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data


def aggregate(out: str | os.PathLike[str], fast: bool | None = None) -> dict[str, Any]:
    """Group the finished runs under ``out`` by point minus seed; mean ± std over the seeds.

    Parameters
    ----------
    out : path
        A sweep directory, or any tree of run directories.
    fast : bool, optional
        Only the runs of this ``fast`` flag (``False``: the reportable ones); all by default.

    Returns
    -------
    dict
        ``{"format", "format_version", "groups": {key: group}, "skipped": [...]}``. A group
        holds the preset, its grid values (``k_dyn``, ``architecture``, ``threshold``; None
        for model-free runs), the seeds and runs, the real-step count, ``final`` (the final
        windows, ``diverged`` summed over the runs, and ``bell`` for Burgers), ``curve`` (mean
        and std of the per-step reward at each evaluation), ``wall_time_s``, ``cost`` (CPU
        seconds, peak memory and wall time of the sweep's points, where ``sweep.json`` has
        them) and ``benchmark`` (per controller and case, where every run has a
        ``benchmark.json``). Runs that do not read back are listed under ``skipped``.
    """
    root = Path(out)
    runs, skipped = _finished_runs(root, fast)
    grouped: dict[str, list[Any]] = {}
    for run in runs:
        grouped.setdefault(_key(root, run.directory), []).append(run)
    costs = _costs(root)
    groups = {key: _group(root, members, costs) for key, members in sorted(grouped.items())}
    return _json_ready(
        {"format": FORMAT, "format_version": FORMAT_VERSION, "groups": groups, "skipped": skipped}
    )


# -- tables ----------------------------------------------------------------------------------


def format_stat(mean: float | None, std: float | None, n: int) -> str:
    """``"mean ± std"`` over ``n`` runs (``"mean"`` for one, ``"—"`` for none)."""
    if n == 0 or mean is None:
        return "—"
    return f"{mean:.4g} ± {std:.2g}" if n > 1 else f"{mean:.4g}"


def _cells(result: Mapping[str, Any] | None, width: int = 2) -> list[str]:
    """The per-step cells of an aggregated result's windows, padded with ``—``."""
    if not result:
        return ["—"] * width
    cells = [
        format_stat(w["per_step_mean"], w["per_step_std"], result["n_runs"])
        for w in result["windows"].values()
    ]
    return (cells + ["—"] * width)[:width]


def result_cells(group: Mapping[str, Any]) -> list[str]:
    """A group's row under :data:`RESULT_COLUMNS`: per-step rewards mean ± std over seeds."""
    final, n = group["final"], group["n_runs"]
    wall = group["wall_time_s"]
    return [
        str(n),
        str(group["fom_interactions"]),
        *_cells(final),
        *_cells(final.get("bell")),
        str(final["diverged"]),
        f"{format_stat(wall['mean'], wall['std'], n)} s",
    ]


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _point(key: str, preset: str) -> str:
    rest = key[len(preset) :].strip("/") if key.startswith(preset) else key
    return rest or "(preset)"


def markdown_tables(data: Mapping[str, Any]) -> list[str]:
    """The lines of ``aggregate.md``: per preset, the final rewards and the benchmark."""
    presets: dict[str, list[tuple[str, Mapping[str, Any]]]] = {}
    for key, group in data["groups"].items():
        presets.setdefault(group["preset"], []).append((key, group))
    lines = [
        "# Sweep aggregate",
        "",
        "Per-step rewards, mean ± std over training seeds (train: the final policy on the "
        "evaluation case; bell: the out-of-distribution case).",
        "",
    ]
    for preset, groups in presets.items():
        lines += [f"## {preset}", "", _row(["point", *RESULT_COLUMNS])]
        lines.append(_row(["---"] * (len(RESULT_COLUMNS) + 1)))
        lines += [_row([_point(key, preset), *result_cells(g)]) for key, g in groups]
        cost = [(key, g["cost"]) for key, g in groups if g.get("cost")]
        if cost:
            lines += ["", _row(["point", "CPU s per point", "peak memory (MiB)"]), "|---|---|---|"]
            lines += [
                _row(
                    [
                        _point(key, preset),
                        format_stat(c["cpu_s"]["mean"], c["cpu_s"]["std"], 2),
                        f"{c['peak_rss_mb']['max']:.0f}",
                    ]
                )
                for key, c in cost
            ]
        bench = [(key, g) for key, g in groups if g.get("benchmark")]
        if bench:
            head = [
                "point",
                "controller",
                "nominal train (NS: episode)",
                "nominal extrapolation",
                "bell train",
                "bell extrapolation",
                "diverged",
            ]
            lines += ["", _row(head), _row(["---"] * len(head))]
            for key, g in bench:
                for name, entry in g["benchmark"].items():
                    cases = entry["cases"]
                    diverged = sum(c["diverged"] for c in cases.values())
                    cells = [*_cells(cases.get("nominal")), *_cells(cases.get("bell"))]
                    lines.append(_row([_point(key, preset), name, *cells, str(diverged)]))
        lines.append("")
    if data.get("skipped"):
        lines += ["Not aggregated (unfinished or failed):", ""]
        lines += [f"- `{s['run']}`: {s['reason']}" for s in data["skipped"]] + [""]
    return lines


# -- figure ----------------------------------------------------------------------------------


def _panel(group: Mapping[str, Any]) -> str:
    extra = "".join(f", {k} = {v}" for k, v in sorted(group["env_overrides"].items()))
    return group["eval_case"] + extra


def plot_sample_efficiency(data: Mapping[str, Any]) -> Any:
    """Reward per step against real interactions, mean and ± one std over seeds per group.

    One panel per evaluation case, its first window (train; NS: episode). Returns a
    :class:`matplotlib.figure.Figure` (no pyplot state, any backend).
    """
    from matplotlib.figure import Figure

    panels: dict[str, list[tuple[str, Mapping[str, Any]]]] = {}
    for key, group in data["groups"].items():
        if group["curve"]["fom_interactions"]:
            panels.setdefault(_panel(group), []).append((key, group))
    fig = Figure(figsize=(6.4 * max(len(panels), 1), 4.2), layout="constrained")
    axes = fig.subplots(1, max(len(panels), 1), squeeze=False)[0]
    for ax, (title, groups) in zip(axes, panels.items(), strict=False):
        ys, xs = [], []
        for i, (key, group) in enumerate(groups):
            curve = group["curve"]
            window = next(iter(curve["windows"]))
            x = np.asarray(curve["fom_interactions"], dtype=float)
            mean = _values(curve["windows"][window]["mean"])
            std = np.nan_to_num(_values(curve["windows"][window]["std"]))
            n = group["n_runs"]
            label = f"{key} ({n} seed{'s' if n > 1 else ''})"
            ax.plot(x, mean, color=f"C{i % 10}", marker="o", ms=3, label=label)
            ax.fill_between(x, mean - std, mean + std, color=f"C{i % 10}", alpha=0.2, lw=0)
            ys.append(mean)
            xs.append(x)
        for set_scale, values in ((ax.set_yscale, ys), (ax.set_xscale, xs)):
            size = np.abs(np.concatenate(values))
            size = size[np.isfinite(size) & (size > 0)]
            if len(size) and size.max() / size.min() > 100:  # over 2 decades
                set_scale("symlog", linthresh=float(size.min()))
        ax.set(
            title=title,
            xlabel="real-env interactions (training)",
            ylabel=f"{window}-window reward per step",
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    return fig


def write_aggregate(out: str | os.PathLike[str], fast: bool | None = None) -> dict[str, Any]:
    """Write ``out/aggregate.json``, ``out/aggregate.md`` and ``out/sample-efficiency.png``.

    Returns what :func:`aggregate` returns. Raises ``FileNotFoundError`` when ``out`` holds
    no finished run.
    """
    root = Path(out)
    data = aggregate(root, fast)
    if not data["groups"]:
        raise FileNotFoundError(f"{root} holds no finished run to aggregate")
    _atomic_write_json(root / "aggregate.json", data)
    (root / "aggregate.md").write_text("\n".join(markdown_tables(data)))
    plot_sample_efficiency(data).savefig(root / "sample-efficiency.png", dpi=110)
    return data
