"""A Dyna run killed with SIGKILL resumes from its last checkpoint and ends where an
uninterrupted run ends."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from symctl.config import PRESETS, config_to_dict
from symctl.rl import train
from symctl.rl.checkpoint import CheckpointError, latest_checkpoint


def _symctl(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "symctl.cli", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _comparable(data):
    """metrics.json without what a clock measures."""
    if isinstance(data, dict):
        clock = ("wall_time_s", "predict_time_s")
        return {k: _comparable(v) for k, v in data.items() if k not in clock}
    if isinstance(data, list):
        return [_comparable(v) for v in data]
    return data


@pytest.mark.parametrize(
    "preset",
    [
        "burgers-po-k5",
        "burgers-po-baseline",
        "burgers-po-k5-projected",
        "burgers-po-baseline-projected",
        "burgers-po-k5-observed",
    ],
)
def test_a_killed_run_resumes_to_the_uninterrupted_result(preset, tmp_path):
    args = ["train", preset, "--fast", "--seed", "5"]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    done = _symctl(*args, "--out", str(whole))
    victim = _symctl(*args, "--out", str(killed))
    marker = killed / "checkpoint-00001" / "state.json"
    deadline = time.monotonic() + 300
    while not marker.exists():
        assert victim.poll() is None, f"the run ended before its first checkpoint: {victim.stderr}"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    alive = victim.poll() is None
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    assert alive, "the run finished before it could be killed; the test proves nothing"
    assert not (killed / "metrics.json").exists()  # killed mid-way: no finished run
    assert done.wait() == 0, done.stderr.read() if done.stderr else ""
    resumed = _symctl(*args, "--out", str(killed), "--resume")
    assert resumed.wait() == 0, resumed.stderr.read() if resumed.stderr else ""
    a = json.loads((whole / "metrics.json").read_text())
    b = json.loads((killed / "metrics.json").read_text())
    assert _comparable(a) == _comparable(b)
    names = ["policy.pt"]
    if PRESETS[preset].method == "dyna":
        names += ["surrogate/surrogate.pt", "surrogate-dense/surrogate.pt"]
    if PRESETS[preset].ppo.observer:
        with np.load(whole / "observer.npz") as x, np.load(killed / "observer.npz") as y:
            assert x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)
    for name in names:
        x = torch.load(whole / name, weights_only=True)
        y = torch.load(killed / name, weights_only=True)
        assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x), name
    assert not list(killed.glob("checkpoint-*"))  # removed once the run is saved
    assert (killed / "progress.before-resume-1.csv").is_file()  # the first part's log kept


def test_resume_refuses_another_run_and_a_directory_without_checkpoints(tmp_path):
    config = PRESETS["burgers-po-k5"]
    train(config, seed=1, fast=True, log_dir=tmp_path)
    with pytest.raises(CheckpointError, match=r"differs in seed\)"):
        latest_checkpoint(Path(tmp_path), config.fast(), 2, True)
    with pytest.raises(CheckpointError, match="differs in name, env, eval_case, surrogate.arch"):
        latest_checkpoint(Path(tmp_path), PRESETS["burgers-fo-k5"].fast(), 1, True)
    # a checkpoint written before a config key existed resumes (the key takes its default) ...
    state_file = tmp_path / "checkpoint-00002" / "state.json"
    state = json.loads(state_file.read_text())
    del state["config"]["ppo"]["observer_floor"], state["config"]["surrogate"]["episode_steps"]
    state_file.write_text(json.dumps(state))
    assert latest_checkpoint(Path(tmp_path), config.fast(), 1, True).state["done"] == 2
    # ... and a changed value is named
    state["config"]["ppo"]["learning_rate"] *= 2
    state_file.write_text(json.dumps(state))
    with pytest.raises(CheckpointError, match=r"differs in ppo.learning_rate\)"):
        latest_checkpoint(Path(tmp_path), config.fast(), 1, True)
    state["config"]["ppo"]["no_such_key"] = 1
    state_file.write_text(json.dumps(state))
    with pytest.raises(CheckpointError, match="not one this version reads"):
        latest_checkpoint(Path(tmp_path), config.fast(), 1, True)
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        train(config, seed=1, fast=True, log_dir=tmp_path / "empty", resume=True)
    (tmp_path / "checkpoint-00002" / "state.json").unlink()  # interrupted while writing
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        latest_checkpoint(Path(tmp_path), config.fast(), 1, True)


def test_a_checkpoint_keeps_infinite_errors(tmp_path):
    """A fit whose rollout diverged has an infinite rollout error; checkpoints keep it."""
    from symctl.rl.checkpoint import write_checkpoint

    config = PRESETS["burgers-po-baseline"].fast()
    model = train(config, seed=0).model
    state = {"config": config_to_dict(config), "seed": 0, "fast": True}
    state["fits"] = [{"rollout_error": float("inf"), "one_step_error": 1.0}]
    write_checkpoint(tmp_path, 3, state, model)
    saved = latest_checkpoint(tmp_path, config, 0, True)
    assert saved.state["fits"][0]["rollout_error"] == float("inf") and saved.state["done"] == 3
