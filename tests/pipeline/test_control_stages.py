"""The analysis and benchmark stages on real (fast) runs, through the command line."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest
from helpers import copy_run

from symctl.cli import BENCHMARK_CONTROLLERS, main
from symctl.config import load_config
from symctl.pipeline.control import CONTROLLERS
from symctl.rl import train
from symctl.runs import save_run

OUTPUT_ERROR = "burgers-fo-nu001-k5"  # the recommended preset of the case


def test_stages_say_which_command_to_run_first(po_run, po_baseline_run, tmp_path, capsys):
    run = copy_run(po_run, tmp_path)
    assert main(["analyze", str(run)]) == 2
    assert f"run `symctl equations {run}` first" in capsys.readouterr().err
    assert main(["equations", str(run)]) == 0
    assert main(["benchmark", str(run), "--seeds", "42"]) == 2
    assert f"run `symctl analyze {run}` first" in capsys.readouterr().err
    assert main(["analyze", str(po_baseline_run)]) == 2
    assert "model-free run" in capsys.readouterr().err


@pytest.mark.slow
def test_analyze_then_benchmark_every_controller(po_run, po_baseline_run, tmp_path, capsys):
    assert BENCHMARK_CONTROLLERS == CONTROLLERS
    run = copy_run(po_run, tmp_path)
    assert main(["equations", str(run)]) == 0
    assert main(["analyze", str(run)]) == 0
    analysis = json.loads((run / "analysis.json").read_text())
    assert analysis["equilibria"] or analysis["fallback"]["reason"]
    for e in analysis["equilibria"]:
        assert e["stable"] == (e["spectral_radius"] < 1)
        assert 0 <= e["ctrb_rank"] <= 2 and 0 <= e["obsv_rank"] <= 2
    loop = analysis["ppo_closed_loop"]
    radius = max(np.hypot(re, im) for re, im in loop["eigenvalues"])
    assert loop["spectral_radius"] == pytest.approx(radius)
    assert loop["stable"] == (radius < 1)
    names = "ppo,nmpc,lmpc,lqr,zero,p,baseline-ppo"
    args = ["benchmark", str(run), "--controllers", names, "--seeds", "42,123", "--horizon", "5"]
    assert main([*args, "--baseline", str(po_baseline_run)]) == 0
    printed = capsys.readouterr().out
    data = json.loads((run / "benchmark.json").read_text())
    assert list(data["controllers"]) == names.split(",")
    assert data["env"] == "burgers-po" and data["seeds"] == [42, 123] and data["horizon"] == 5
    for name, entry in data["controllers"].items():
        assert name in printed
        if "unavailable" in entry:  # only a linear controller may lack a Riccati solution
            assert name in ("lmpc", "lqr") and "stabilisable" in entry["unavailable"]
            continue
        assert set(entry["cases"]) == {"nominal", "bell"}
        for case in entry["cases"].values():
            assert set(case["windows"]) == {"train", "extrapolation"}
        assert entry["latency_ms"]["median"] > 0 and entry["failures"] >= 0
    rows = list(csv.DictReader((run / "benchmark.csv").open()))
    assert {r["controller"] for r in rows} <= set(names.split(","))
    assert main(["benchmark", str(run), "--controllers", "baseline-ppo", "--seeds", "42"]) == 2
    assert "--baseline" in capsys.readouterr().err
    assert main(["benchmark", str(run), "--controllers", "nmcp", "--seeds", "42"]) == 2
    assert "did you mean 'nmpc'" in capsys.readouterr().err


def test_the_model_based_controllers_of_an_actuated_learned_model_beat_zero(tmp_path):
    """nu = 0.01 FO, the output-error fit on 400 random-action steps (the fast budget
    otherwise): NMPC, LMPC and LQR behind the run's filter each beat zero control on the
    real PDE. Measured (seeds 42, 123): train -31.2 (NMPC, LMPC), -31.5 (LQR) against zero's
    -59.2; extrapolation -17.4, -17.4, -13.9 against -19.4."""
    fast = load_config(OUTPUT_ERROR).fast()
    config = replace(fast, warmup_steps=400, surrogate=replace(fast.surrogate, epochs=200))
    run = tmp_path / "run"
    save_run(train(config, seed=0), run)
    for stage in ("equations", "analyze"):
        assert main([stage, str(run)]) == 0
    names = "nmpc,lmpc,lqr,zero"
    args = ["benchmark", str(run), "--controllers", names, "--seeds", "42,123", "--horizon", "5"]
    assert main(args) == 0
    scores = {
        name: entry["cases"]["nominal"]["windows"]
        for name, entry in json.loads((run / "benchmark.json").read_text())["controllers"].items()
    }
    zero = scores.pop("zero")
    for name, windows in scores.items():  # rewards are negative costs
        assert windows["train"]["per_step_mean"] > 0.7 * zero["train"]["per_step_mean"], name
        assert (
            windows["extrapolation"]["per_step_mean"]
            > 0.97 * zero["extrapolation"]["per_step_mean"]
        ), name


def test_navier_stokes_benchmark_has_its_baselines(ns_pipeline, tmp_path):
    run = copy_run(ns_pipeline, tmp_path)
    args = ["benchmark", str(run), "--controllers", "ppo,lqr,constant,open-loop"]
    assert main([*args, "--seeds", "42", "--horizon", "3"]) == 0
    data = json.loads((run / "benchmark.json").read_text())
    assert data["env"] == "ns" and list(data["controllers"]) == [
        "ppo",
        "lqr",
        "constant",
        "open-loop",
    ]
    for name in ("ppo", "constant", "open-loop"):
        assert set(data["controllers"][name]["cases"]) == {"nominal"}
        assert set(data["controllers"][name]["cases"]["nominal"]["windows"]) == {"episode"}


def test_an_unavailable_controller_prints_and_reports_its_reason():
    from symctl.cli import format_benchmark
    from symctl.pipeline.control import benchmark_rows

    window = {"per_step_mean": -1.0, "per_step_std": 0.1, "sum_mean": -20.0, "sum_std": 2.0}
    data = {
        "controllers": {
            "lqr": {"unavailable": "lqr: no discrete LQR solution"},
            "zero": {
                "cases": {
                    "nominal": {"windows": {"episode": window}, "diverged": 0, "seeds": [42]}
                },
                "failures": 0,
                "latency_ms": {"median": 0.001, "p95": 0.002},
            },
        }
    }
    rows = benchmark_rows(data)
    assert rows[0][3] == "unavailable: lqr: no discrete LQR solution" and len(rows) == 2
    table = format_benchmark(data)
    assert "unavailable: lqr" in table and "-1 ± 0.1" in table
