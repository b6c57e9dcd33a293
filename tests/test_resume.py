"""A Dyna run killed with SIGKILL resumes from its last checkpoint and ends where an
uninterrupted run ends."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import ABLATION_STEPS, ablation_step, timeless

from symctl.config import PRESETS, config_to_dict
from symctl.rl import train
from symctl.rl.checkpoint import CheckpointError, latest_checkpoint

# ``symctl`` that stops itself (SIGSTOP) once its first checkpoint is complete, so that the
# test kills it there and nowhere else, however loaded the machine is
_STOPS_AT_THE_FIRST_CHECKPOINT = """
import os, signal, sys
import symctl.rl._run as run

write = run.write_checkpoint

def write_then_stop(directory, done, *args, **kwargs):
    path = write(directory, done, *args, **kwargs)
    if done == 1:
        os.kill(os.getpid(), signal.SIGSTOP)
    return path

run.write_checkpoint = write_then_stop
from symctl.cli import main
sys.exit(main(sys.argv[1:]))
"""
TIMEOUT_S = 600


def _symctl(log: Path, *args: str, stop_at_first_checkpoint: bool = False) -> subprocess.Popen:
    """``symctl args`` in a new process; its stderr goes to the file ``log``, never a pipe."""
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    code = ["-c", _STOPS_AT_THE_FIRST_CHECKPOINT] if stop_at_first_checkpoint else ["-m"]
    command = [sys.executable, *code, *([] if stop_at_first_checkpoint else ["symctl.cli"])]
    with log.open("w") as stderr:
        return subprocess.Popen(
            [*command, *args], env=env, stdout=subprocess.DEVNULL, stderr=stderr, text=True
        )


def _finished(process: subprocess.Popen, log: Path) -> None:
    assert process.wait(timeout=TIMEOUT_S) == 0, log.read_text()


@pytest.mark.slow
@pytest.mark.parametrize(
    "preset",
    [
        "burgers-po-k5-paper",
        "burgers-po-baseline",
        "burgers-po-k5",  # killed before its last refit, the fit of the whole buffer
        "burgers-po-baseline-projected",  # (ablation steps: TOML files)
        "burgers-po-k5-observed",
    ],
)
def test_a_killed_run_resumes_to_the_uninterrupted_result(preset, tmp_path):
    config = PRESETS[preset] if preset in PRESETS else ablation_step(preset)
    source = preset if preset in PRESETS else str(ABLATION_STEPS / f"{preset}.toml")
    args = ["train", source, "--fast", "--seed", "5"]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    done = _symctl(tmp_path / "whole.log", *args, "--out", str(whole))
    victim = _symctl(
        tmp_path / "killed.log", *args, "--out", str(killed), stop_at_first_checkpoint=True
    )
    _, status = os.waitpid(victim.pid, os.WUNTRACED)  # returns once it stopped (or ended)
    assert os.WIFSTOPPED(status), (tmp_path / "killed.log").read_text()
    assert (killed / "checkpoint-00001" / "state.json").is_file()
    victim.send_signal(signal.SIGKILL)
    victim.wait(timeout=TIMEOUT_S)
    assert not (killed / "metrics.json").exists()  # killed mid-way: no finished run
    _finished(done, tmp_path / "whole.log")
    resumed = _symctl(tmp_path / "resumed.log", *args, "--out", str(killed), "--resume")
    _finished(resumed, tmp_path / "resumed.log")
    a = json.loads((whole / "metrics.json").read_text())
    b = json.loads((killed / "metrics.json").read_text())
    assert timeless(a) == timeless(b)
    names = ["policy.pt"]
    if config.method == "dyna":
        names += ["surrogate/surrogate.pt", "surrogate-dense/surrogate.pt"]
    if config.ppo.observer:
        with np.load(whole / "observer.npz") as x, np.load(killed / "observer.npz") as y:
            assert x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)
    for name in names:
        x = torch.load(whole / name, weights_only=True)
        y = torch.load(killed / name, weights_only=True)
        assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x), name
    assert not list(killed.glob("checkpoint-*"))  # removed once the run is saved
    assert (killed / "progress.before-resume-1.csv").is_file()  # the first part's log kept


def test_resume_refuses_another_run_and_a_directory_without_checkpoints(tmp_path):
    config = PRESETS["burgers-po-k5-paper"]
    train(config, seed=1, fast=True, log_dir=tmp_path)
    with pytest.raises(CheckpointError, match=r"differs in seed\)"):
        latest_checkpoint(Path(tmp_path), config.fast(), 2, True)
    with pytest.raises(CheckpointError, match="differs in name, env, eval_case, surrogate.arch"):
        latest_checkpoint(Path(tmp_path), PRESETS["burgers-fo-k5-paper"].fast(), 1, True)
    # a checkpoint written before a config key existed resumes (the key takes its default) ...
    state_file = tmp_path / "checkpoint-00002" / "state.json"
    state = json.loads(state_file.read_text())
    del state["config"]["ppo"]["observer_floor"], state["config"]["surrogate"]["fresh_last_refit"]
    state["config"]["ppo"]["reward_scale"] = 1.0  # ... and one a key since retired, left off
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
    finished = tmp_path / "finished"  # a run whose checkpoints are gone: its log is kept
    finished.mkdir()
    (finished / "progress.csv").write_text("time/iterations\n1\n")
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        train(config, seed=1, fast=True, log_dir=finished, resume=True)
    assert sorted(p.name for p in finished.iterdir()) == ["progress.csv"]
    assert (finished / "progress.csv").read_text() == "time/iterations\n1\n"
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
