r"""How far the surrogate a Dyna agent trains on is from the real Burgers env.

Run on demand, on finished run directories (the default: the observed presets' runs of
``paper_experiments.py run --out runs/projected``)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/surrogate_fidelity.py \\
        --runs 'runs/projected/burgers-*-k5-observed/seed-*' \\
        --markdown reports/surrogate-fidelity.md

For every run, with the surrogate PPO trained on last (the dense model of its last refit,
``surrogate-dense/``) and the filter it ended with:

- the per-step reward of 20-step episodes (the training episodes) of zero control, the P
  controller (gain 5) and the run's policy, in the surrogate env PPO trained on (sensor noise
  on) and in the real env, from the same 64 initial states (the surrogate's encoded), mean
  over the 64;
- the spatial mean of the observation one control step after a state (64 states after one
  zero-action step past the initial transient) under zero action and under a uniform action
  of 1 on every actuator: the share of the mean the surrogate keeps where the real system
  keeps all of it (the mean is conserved at zero action), and the surrogate's response to
  the uniform action as a share of the real one, and the same for the run's thresholded
  model (``surrogate/``, the one the symbolic stage and the MPCs use).
"""

from __future__ import annotations

import argparse
import glob
from pathlib import Path
from typing import Any

import numpy as np
import torch

from symctl.controllers import ProportionalController, ZeroController
from symctl.envs import make_task
from symctl.envs._base import BatchedPDE
from symctl.envs.vec import PDEVecEnv
from symctl.runs import load_run, load_surrogate
from symctl.surrogate.env import surrogate_vec_env

N, STEPS = 64, 20


def _episode_reward(env: Any, controller: Any, initial: np.ndarray) -> float:
    """Per-step reward of one batch of ``STEPS``-step episodes from states ``initial``."""
    env.seed(0)  # the sensor noise: member i seeded 0 + i
    env.set_options([{"initial_state": x} for x in initial])
    obs, state, starts, rewards = env.reset(), None, np.ones(N, bool), []
    for _ in range(STEPS):
        action, state = controller.predict(obs, state, starts)
        obs, reward, starts, _ = env.step(np.asarray(action))
        rewards.append(reward)
    return float(np.mean(rewards))


def _one_step_means(model: Any, task: Any, states: np.ndarray, u: np.ndarray) -> tuple:
    """Spatial means of the observation after one step from ``states``: surrogate and real."""
    clean = task.observe(states)
    with torch.no_grad():
        predicted = model.predict(
            torch.as_tensor(clean, dtype=torch.float32), torch.as_tensor(u, dtype=torch.float32)
        ).numpy()
    batch = BatchedPDE(task, len(states))
    batch.reset(np.arange(len(states)), states)
    batch.step(u)
    return predicted.mean(1), task.observe(batch.states).mean(1), clean.mean(1)


def fidelity(directory: str) -> dict[str, Any]:
    """The measures of the module docstring for one run directory."""
    run = load_run(directory, verify=False)
    dense = load_surrogate(directory, dense=True, verify=False)  # what PPO trained on
    config = run.config
    task = make_task(config.env, **config.env_overrides)[0]
    batch = BatchedPDE(task, N)
    batch.seed(list(range(1000, 1000 + N)))
    batch.reset()
    initial = batch.states.copy()
    first = task.observe(initial)  # the surrogate's episodes start from their encodings
    controllers = {
        "zero": ZeroController(task.n_actions),
        "p": ProportionalController.for_task(task, 5.0),
        "policy": run.controller,
    }
    out: dict[str, Any] = {"run": directory, "preset": config.name}
    for name, controller in controllers.items():
        noise = task.observation_noise_std
        surrogate = surrogate_vec_env(dense, task, first, N, observation_noise_std=noise)
        out[name] = (
            _episode_reward(surrogate, controller, first),
            _episode_reward(PDEVecEnv(task, N), controller, initial),
        )
    batch.step(np.zeros((N, task.n_actions)))  # past the initial transient
    states = batch.states.copy()
    zero = np.zeros((N, task.n_actions))
    kept_s, kept_r, before = _one_step_means(dense, task, states, zero)
    pushed_s, pushed_r, _ = _one_step_means(dense, task, states, np.ones_like(zero))
    assert run.surrogate is not None  # a Dyna run
    sparse = [_one_step_means(run.surrogate, task, states, u)[0] for u in (zero, zero + 1)]
    big = np.abs(before) > np.quantile(np.abs(before), 0.5)  # the half with a clear mean
    kept = [float(np.median(k[big] / before[big])) for k in (kept_s, kept_r)]
    out["mean_kept"] = tuple(kept)
    real_response = np.mean(pushed_r - kept_r)
    out["uniform_response"] = float(np.mean(pushed_s - kept_s) / real_response)
    out["sparse_response"] = float(np.mean(sparse[1] - sparse[0]) / real_response)
    return out


def table(results: list[dict[str, Any]]) -> list[str]:
    """The markdown table of :func:`fidelity` results."""
    lines = [
        "| run | zero: surrogate / real | P: surrogate / real | policy: surrogate / real "
        "| mean kept in one step: surrogate / real | response to a uniform action: "
        "surrogate, thresholded model |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        cells = [f"{r[k][0]:.1f} / {r[k][1]:.1f}" for k in ("zero", "p", "policy")]
        kept = f"{r['mean_kept'][0]:.2f} / {r['mean_kept'][1]:.2f}"
        name = "/".join(Path(r["run"]).parts[-2:])
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {kept} | {r['uniform_response']:.2f}, {r['sparse_response']:.2f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default="runs/projected/burgers-*-k5-observed/seed-*")
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    directories = sorted(glob.glob(args.runs))
    if not directories:
        raise SystemExit(f"no run directories match {args.runs!r}")
    lines = table([fidelity(d) for d in directories])
    print("\n".join(lines))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
