"""Speed of the surrogate: one refit, and batched surrogate rollouts (a benchmark, not a test).

Run: ``.venv/bin/python benchmarks/surrogate.py [--markdown FILE]``.

1. One refit: 100 epochs on 2600 Burgers FO transitions (130 random-action episodes of 20
   steps from the real env), for the paper's minibatch of 64 and for larger minibatches with
   the learning rate scaled by the square root of the batch ratio. Each row reports the wall
   time and the validation loss and held-out one-step error it reaches, so a faster setting
   is only faster if it learns as well.
2. Rollout throughput: env-steps per second of the surrogate ``VecEnv`` (Burgers PO sizes) at
   256 parallel envs, through SB3's ``VecEnv`` API, beside the real batched env.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from symctl.data import TransitionBuffer
from symctl.envs import make_task, make_vec_env
from symctl.envs.vec import PDEVecEnv
from symctl.surrogate import Surrogate
from symctl.surrogate.env import surrogate_vec_env


def burgers_buffer(
    n_episodes: int = 130, preset: str = "burgers-fo", seed: int = 0, noise: float = 0.5
) -> TransitionBuffer:
    """Random-action episodes (actions U[-1, 1], the paper's warm-up) of the real env."""
    venv = make_vec_env(preset, n_episodes, sensor_noise_std=noise)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    observations, actions = [obs], []
    for _ in range(venv.task.episode_steps):
        a = rng.uniform(-1, 1, (n_episodes, venv.task.n_actions))
        obs, *_ = venv.step(a)
        observations.append(obs)
        actions.append(a)
    observations, actions = np.stack(observations, 1), np.stack(actions, 1)
    buffer = TransitionBuffer(venv.task.n_obs, venv.task.n_actions, capacity=10**6)
    for o, a in zip(observations, actions, strict=True):
        buffer.add_episode(o, a)
    return buffer


def refit_rows(buffer: TransitionBuffer, batches: tuple[int, ...], label: str) -> list[str]:
    rows = []
    for batch in batches:
        for threads in (1, 2):
            lr = 1e-3 * (batch / 64) ** 0.5
            s = Surrogate("burgers-fo", batch_size=batch, lr=lr, seed=0, num_threads=threads)
            r = s.fit(buffer).result_
            rows.append(
                f"| {label} | {batch} | {lr:.2g} | {threads} | {r.wall_time_s:.2f} s | "
                f"{r.validation['total']:.4g} | {r.validation['prediction']:.4g} | "
                f"{r.one_step_error:.4f} |"
            )
            print(rows[-1], flush=True)
    return rows


def throughput(venv, n_steps: int = 200) -> float:
    venv.reset()
    actions = np.zeros((venv.num_envs, venv.action_space.shape[0]))
    venv.step(actions)
    times = []
    for _ in range(5):
        tic = time.perf_counter()
        for _ in range(n_steps // 5):
            venv.step(actions)
        times.append((time.perf_counter() - tic) / (n_steps // 5))
    return venv.num_envs / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--batches", default="64,512,2080")
    args = parser.parse_args()
    batches = tuple(int(b) for b in args.batches.split(","))
    lines = [
        "One refit, 100 epochs on 2600 Burgers FO transitions (80/20 split by episode), with the",
        "paper's sensor noise (std 0.5: the loss floor is the noise) and without it:",
        "",
        "| data | minibatch | lr | threads | wall time | val. loss | val. prediction | "
        "one-step error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, noise in (("noisy", 0.5), ("noise-free", 0.0)):
        lines += refit_rows(burgers_buffer(noise=noise), batches, label)
    po = burgers_buffer(preset="burgers-po", n_episodes=64)
    model = Surrogate("burgers-po", epochs=5).fit(po).model_
    task, _ = make_task("burgers-po")
    pool = po.observations[po.steps == 0]
    surrogate = throughput(surrogate_vec_env(model, task, pool, num_envs=256))
    real = throughput(PDEVecEnv(task, 256), n_steps=20)
    lines += [
        "",
        "Batched rollouts at 256 parallel envs (SB3 `VecEnv.step`, Burgers PO sizes):",
        "",
        "| env | env-steps per second |",
        "|---|---|",
        f"| surrogate | {surrogate:,.0f} |",
        f"| real Burgers PO | {real:,.0f} |",
    ]
    print("\n".join(lines[-6:]))
    if args.markdown:
        args.markdown.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
