"""Sweeps: the spec and its points, the local and Ray engines, restarts, failures, aggregates."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from helpers import timeless

from symctl.errors import UnknownNameError
from symctl.rl import train
from symctl.runs import read_run
from symctl.sweep import (
    SweepSpec,
    SweepSpecError,
    SweepSpecTypeError,
    aggregate,
    format_stat,
    load_spec,
    points,
    run_sweep,
    window_stats,
    write_aggregate,
)

SPEC = {"presets": ["burgers-po-k5-paper"], "seeds": [0, 1], "fast": True, "pipeline": False}
NAMES = ["burgers-po-k5-paper/seed-0", "burgers-po-k5-paper/seed-1"]


def _final(directory):
    return timeless(read_run(directory).metrics["final"])


def _numbers(group):
    """What a sweep computes (not what a clock or the process measured)."""
    return {k: group[k] for k in ("final", "curve", "fom_interactions", "seeds", "runs")}


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return out, run_sweep(SweepSpec(**SPEC), out, max_parallel=2)


# -- the spec --------------------------------------------------------------------------------


def test_points_name_only_the_varied_grids_and_set_every_grid(tmp_path):
    spec = SweepSpec(
        presets=["burgers-fo-k5-paper", "burgers-fo-baseline"],
        seeds=[2, 3],
        k_dyn=[5, 10],
        architecture=["burgers-fo"],
        threshold=[0.15, 0.01],
    )
    found = {p.name: p for p in points(spec)}
    assert list(found) == [
        *(
            f"burgers-fo-k5-paper/k{k}-t{t}/seed-{s}"
            for k in (5, 10)
            for t in ("0.15", "0.01")
            for s in (2, 3)
        ),
        "burgers-fo-baseline/seed-2",  # the grids vary Dyna presets only
        "burgers-fo-baseline/seed-3",
    ]
    point = found["burgers-fo-k5-paper/k10-t0.01/seed-3"]
    assert point.seed == 3 and point.pipeline and not point.fast
    assert point.config.ppo_updates_per_collection == 9
    assert point.config.surrogate.threshold == 0.01
    assert point.params == {"k_dyn": 10, "architecture": "burgers-fo", "threshold": 0.01}
    assert point.config.n_collections == 11  # the preset's budget is kept
    assert not found["burgers-fo-baseline/seed-2"].pipeline  # model-free points only train
    assert found["burgers-fo-baseline/seed-2"].params == {}


def test_load_spec_reads_toml_and_resolves_config_paths_against_the_file(tmp_path):
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "slow.toml").write_text(
        'preset = "burgers-po-k5-paper"\nn_collections = 3\n'
    )
    path = tmp_path / "sweep.toml"
    path.write_text('presets = ["configs/slow.toml"]\nseeds = [0]\nfast = true\npipeline = false\n')
    (point,) = points(load_spec(path))
    assert point.name == "slow/seed-0" and point.config.n_collections == 3
    assert point.fast and not point.pipeline


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        ('presets = ["burgers-po-k5-paper"]\nseed = [0]', SweepSpecError, "did you mean 'seeds'"),
        (
            'presets = ["burgers-po-k5-paper"]\nseeds = [0]\nthreshhold = [0.1]',
            SweepSpecError,
            "did you mean 'threshold'",
        ),
        ('presets = ["burgers-po-k5-paper"]\nseeds = "0"', SweepSpecTypeError, "list of integers"),
        (
            'presets = ["burgers-po-k5-paper"]\nseeds = [true]',
            SweepSpecTypeError,
            "list of integers",
        ),
        (
            'presets = ["burgers-po-k5-paper"]\nseeds = [0]\nk_dyn = [5.5]',
            SweepSpecTypeError,
            "k_dyn",
        ),
        (
            'presets = ["burgers-po-k5-paper"]\nseeds = [0]\nfast = "yes"',
            SweepSpecTypeError,
            "fast",
        ),
        (
            'presets = "burgers-po-k5-paper"\nseeds = [0]',
            SweepSpecTypeError,
            "presets must be a list",
        ),
        ('presets = ["burgers-po-k5-paper"]\nseeds = [0, 0]', SweepSpecError, "repeats"),
        ('presets = ["burgers-po-k5-paper"]\nseeds = [-1]', SweepSpecError, ">= 0"),
        ('presets = ["burgers-po-k5-paper"]\nseeds = [0]\nk_dyn = [0]', SweepSpecError, ">= 1"),
        (
            'presets = ["burgers-po-k5-paper"]\nseeds = [0]\narchitecture = ["ns-lat9"]',
            SweepSpecError,
            "did you mean 'ns-lat8'",
        ),
        ('presets = ["burgers-po-k5-paper"]', SweepSpecError, "no 'seeds'"),
        ('presets = ["burgers-po-k5-paper"]\nseeds = [0', SweepSpecError, "not a valid TOML"),
    ],
)
def test_spec_errors_are_typed_and_say_what_to_fix(tmp_path, text, error, match):
    path = tmp_path / "sweep.toml"
    path.write_text(text + "\n")
    with pytest.raises(error, match=match):
        load_spec(path)


def test_spec_errors_of_combinations(tmp_path):
    assert issubclass(SweepSpecTypeError, TypeError) and issubclass(SweepSpecError, ValueError)
    with pytest.raises(UnknownNameError, match="did you mean 'burgers-po-k5'"):
        points(SweepSpec(presets=["burgers-po-k6"], seeds=[0]))
    with pytest.raises(SweepSpecError, match="Dyna presets only"):
        points(SweepSpec(presets=["burgers-po-baseline"], seeds=[0], k_dyn=[5, 10]))
    with pytest.raises(SweepSpecError, match="is for 882 observations"):
        points(SweepSpec(presets=["burgers-po-k5-paper"], seeds=[0], architecture=["ns-lat8"]))
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "same.toml").write_text('preset = "burgers-po-k5-paper"\n')
    twins = [str(tmp_path / d / "same.toml") for d in ("a", "b")]
    with pytest.raises(SweepSpecError, match="share the directory 'same/seed-0'"):
        points(SweepSpec(presets=twins, seeds=[0]))
    spec = SweepSpec(**SPEC)
    with pytest.raises(UnknownNameError, match="sweep engine"):
        run_sweep(spec, tmp_path / "out", engine="dask")
    with pytest.raises(ValueError, match="ray engine"):
        run_sweep(spec, tmp_path / "out", resources={"num_cpus": 2})


def test_the_core_imports_without_ray():
    code = "import sys, symctl.sweep, symctl.cli; assert 'ray' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


# -- engines ---------------------------------------------------------------------------------


def test_local_sweep_writes_one_run_directory_per_point(local_sweep):
    out, result = local_sweep
    assert [(r.name, r.status) for r in result.results] == [(n, "done") for n in NAMES]
    record = json.loads((out / "sweep.json").read_text())
    assert record["spec"]["presets"] == ["burgers-po-k5-paper"] and record["finished"]
    for seed, name in enumerate(NAMES):
        info = read_run(out / name)  # an ordinary, finished run directory
        assert info.seed == seed and info.fast and info.config.name == "burgers-po-k5-paper"
        entry = record["points"][name]
        assert entry["status"] == "done" and entry["error"] is None
        assert entry["cpu_s"] > 0 and entry["peak_rss_mb"] > 50  # torch alone is more
    finals = [read_run(out / n).metrics["final"] for n in NAMES]
    assert finals[0] != finals[1]  # two seeds, two runs


def test_restart_skips_finished_points_and_leaves_their_files_untouched(local_sweep):
    out, first = local_sweep
    files = [p for p in out.rglob("*") if p.is_file() and p.name != "sweep.json"]
    before = {p: p.stat().st_mtime_ns for p in files}
    seen = []
    result = run_sweep(
        SweepSpec(**SPEC), out, max_parallel=2, progress=lambda r, i, n: seen.append((r, i, n))
    )
    assert [r.status for r in result.results] == ["skipped", "skipped"]
    assert [(r.name, i, n) for r, i, n in seen] == [(NAMES[0], 1, 2), (NAMES[1], 2, 2)]
    assert {p: p.stat().st_mtime_ns for p in files} == before
    assert sorted(p for p in out.rglob("*") if p.is_file() and p.name != "sweep.json") == sorted(
        files
    )
    record = json.loads((out / "sweep.json").read_text())["points"]
    for earlier in first.results:  # the cost measured when the point ran is kept
        assert record[earlier.name]["status"] == "skipped"
        assert record[earlier.name]["cpu_s"] == earlier.cpu_s


@pytest.mark.slow
def test_ray_engine_gives_bitwise_the_local_numbers(local_sweep, tmp_path):
    import ray  # the dev extra installs it: this test is never skipped

    out, _ = local_sweep
    # address="local": a new instance of its own. Without an address ray.init attaches to the
    # latest cluster started on this machine with `ray start`, such as the CLI test's, which
    # may be up on the other test worker with a token this process does not hold.
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    try:
        result = run_sweep(SweepSpec(**SPEC), tmp_path, engine="ray")
        assert ray.is_initialized()  # an instance run_sweep did not start stays up
    finally:
        ray.shutdown()
    assert [(r.name, r.status) for r in result.results] == [(n, "done") for n in NAMES]
    assert all(r.cpu_s and r.peak_rss_mb for r in result.results)
    for name in NAMES:
        assert _final(tmp_path / name) == _final(out / name)
    local, remote = aggregate(out), aggregate(tmp_path)
    assert list(local["groups"]) == list(remote["groups"]) == ["burgers-po-k5-paper"]
    assert _numbers(remote["groups"]["burgers-po-k5-paper"]) == _numbers(
        local["groups"]["burgers-po-k5-paper"]
    )


@pytest.mark.slow
def test_a_failing_point_is_recorded_a_crashed_one_redone_and_the_pipeline_run(tmp_path):
    bad = tmp_path / "bad-nu.toml"  # a valid config whose env fails when it is built
    bad.write_text('preset = "burgers-po-k5-paper"\n\n[env_overrides]\nnu = -1.0\n')
    out = tmp_path / "sweep"
    run = out / "burgers-po-k5-paper" / "seed-0"  # a point left half-written by a crash
    run.mkdir(parents=True)
    (run / "config.json").write_text('{"format": "symctl-run-con')
    spec = SweepSpec(presets=["burgers-po-k5-paper", str(bad)], seeds=[0], fast=True, pipeline=True)
    result = run_sweep(spec, out, max_parallel=2)
    statuses = {r.name: r.status for r in result.results}
    assert statuses == {"burgers-po-k5-paper/seed-0": "done", "bad-nu/seed-0": "failed"}, result
    entry = json.loads((out / "sweep.json").read_text())["points"]["bad-nu/seed-0"]
    assert entry["status"] == "failed" and entry["error"]["type"] == "ValueError"
    assert "nu" in entry["error"]["message"] and "Traceback" in entry["error"]["traceback"]
    assert [r.name for r in result.failed] == ["bad-nu/seed-0"]
    # the crashed point was removed and redone, through the whole pipeline
    assert read_run(run).seed == 0
    assert (run / "report" / "report.md").is_file() and (run / "benchmark.json").is_file()
    data = write_aggregate(out)
    assert list(data["groups"]) == ["burgers-po-k5-paper"]  # the failed point is not in it
    benchmark = json.loads((run / "benchmark.json").read_text())["controllers"]
    group = data["groups"]["burgers-po-k5-paper"]
    assert "ppo" in group["benchmark"]
    for name, entry in group["benchmark"].items():
        window = entry["cases"]["nominal"]["windows"]["train"]
        expected = benchmark[name]["cases"]["nominal"]["windows"]["train"]["per_step_mean"]
        assert window["per_step_mean"] == expected and window["per_step_std"] == 0  # one seed
    table = (out / "aggregate.md").read_text()
    assert "## burgers-po-k5-paper" in table and "| (preset) | ppo |" in table
    assert (out / "sample-efficiency.png").read_bytes()[:4] == b"\x89PNG"


def test_an_interrupted_point_resumes_from_its_checkpoint(local_sweep, tmp_path):
    out, _ = local_sweep
    spec = SweepSpec(**{**SPEC, "seeds": [1]})
    (point,) = points(spec)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in a worker, so that the numbers are the same
    try:  # checkpoints and logs, never saved: a run killed before save_run
        train(point.config, point.seed, point.fast, log_dir=tmp_path / point.name)
    finally:
        torch.set_num_threads(threads)
    (result,) = run_sweep(spec, tmp_path, max_parallel=1).results
    assert result.status == "done" and result.resumed
    assert not list((tmp_path / point.name).glob("checkpoint-*"))
    assert _final(tmp_path / point.name) == _final(out / point.name)


# -- aggregate -------------------------------------------------------------------------------


def test_window_stats_are_the_mean_and_std_over_runs():
    windows = [  # the stds over evaluation seeds do not enter: the spread is over runs
        {"per_step_mean": m, "per_step_std": 9.0, "sum_mean": s, "sum_std": 9.0, "steps": 20}
        for m, s in ((-1.0, -20.0), (-3.0, -60.0))
    ]
    assert window_stats(windows) == {
        "per_step_mean": -2.0,
        "per_step_std": 1.0,
        "sum_mean": -40.0,
        "sum_std": 20.0,
        "steps": 20,
    }
    assert format_stat(-2.0, 1.0, 2) == "-2 ± 1"
    assert format_stat(-2.0, 0.0, 1) == "-2" and format_stat(None, None, 0) == "—"


def test_aggregate_groups_seeds_and_writes_the_tables_and_figure(local_sweep):
    out, _ = local_sweep
    data = write_aggregate(out)
    assert json.loads((out / "aggregate.json").read_text()) == data
    group = data["groups"]["burgers-po-k5-paper"]
    assert group["seeds"] == [0, 1] and group["runs"] == NAMES
    assert group["k_dyn"] == 2  # what the runs trained with: --fast caps the PPO updates at 1
    metrics = [read_run(out / n).metrics for n in NAMES]
    for window, stats in group["final"]["windows"].items():
        per_step = [m["final"]["windows"][window]["per_step_mean"] for m in metrics]
        assert stats["per_step_mean"] == np.mean(per_step)
        assert stats["per_step_std"] == np.std(per_step)
    curve = group["curve"]
    assert curve["fom_interactions"] == [p["fom_interactions"] for p in metrics[0]["curve"]]
    assert set(group["cost"]) == {"cpu_s", "peak_rss_mb", "wall_s"}
    assert group["benchmark"] is None  # train-only points
    table = (out / "aggregate.md").read_text()
    assert "## burgers-po-k5-paper" in table and "| (preset) | 2 | 40 |" in table
    assert (out / "sample-efficiency.png").read_bytes()[:4] == b"\x89PNG"
    assert aggregate(out, fast=False)["groups"] == {}
