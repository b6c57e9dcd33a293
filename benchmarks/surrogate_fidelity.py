r"""Why the Burgers agents do not beat P: the surrogate they train on, and PPO's signal.

Run on demand, on finished run directories (the default: the observed presets' runs of
``paper_experiments.py run --out runs/projected`` and the conserved presets' of ``--out
runs/conserved`` for the surrogate, and every Burgers and NS run there and in
``runs/paper-baselines`` for the critic)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/surrogate_fidelity.py \\
        --markdown reports/ablations/surrogate-fidelity.md

Three tables.

**The surrogate against the real env.** For every observed run, with the surrogate PPO
trained on last (the dense model of its last refit, ``surrogate-dense/``) and the filter it
ended with:

- the per-step reward of 20-step episodes (the training episodes) of zero control, the P
  controller (gain 5) and the run's policy, in the surrogate env PPO trained on (sensor noise
  on) and in the real env, from the same 64 initial states (the surrogate's encoded), mean
  over the 64;
- from 64 states one zero-action step past the initial transient, the share of the spatial
  mean of the observation that is kept: by the autoencoder's round trip, by one latent step
  after it, by the whole one-step prediction, and by the real system (which conserves it);
  and the share of the mean's direction (the constant field) that the span of the persistent
  directions holds (the squared cosine, in sensor units);
- the one-step response of the mean to a uniform action on every actuator, as a share of
  the real one: of 0.1 (what P commands against a mean of 0.02), for the surrogate and for
  the run's thresholded model (``surrogate/``, the one the symbolic stage and the MPCs use),
  and of 1 for the surrogate, where its sigmoid autoencoders leave their linear range.

**PPO's critic.** SB3's ``train/explained_variance`` and ``train/value_loss`` over every
update of every run's ``progress.csv``: Burgers and NS apart, and each variant of the
critic ablation (``projection_ablation.py --variants critic --out runs/ablation``).

**The first step.** The least-squares persistence of the spatial mean of the noise-free
sensors under random actions, fitted on every transition and on those after an episode's
first step: the initial state is rough (i.i.d. per grid point), and 48 sensors' mean of it
is not the field's mean, which the first step then shows.

**The noisy mean's persistence.** What least squares and the instrumental variables of the
latent model's fit estimate for the persistence of the noisy sensors' mean from warm-ups
of 1,000 random-action steps, where the truth is 1; and, for their spread, the same two
estimates on 200 synthetic data sets of PO's sizes.

**The cost of exploring.** The real env's per-step reward of the P controller with Gaussian
noise of standard deviation 0, 0.2 and 1 (physical units, per actuator) added to its
command, over 64 episodes of 20 steps, and the spread of the episode sums: what PPO's
exploration (the paper's unit standard deviation) does to the returns its critic fits.
"""

from __future__ import annotations

import argparse
import csv
import glob
from pathlib import Path
from typing import Any

import numpy as np
import torch

from symctl.controllers import ProportionalController, ZeroController
from symctl.data import TransitionBuffer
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


def _means(model: Any, task: Any, states: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
    """Spatial means of the observation of ``states`` (four ways).

    As they are, after the autoencoder's round trip, one step on in the surrogate and one
    step on in the real system.
    """
    clean = torch.as_tensor(task.observe(states), dtype=torch.float32)
    action = torch.as_tensor(u, dtype=torch.float32)
    with torch.no_grad():
        z = model.encode(clean)
        round_trip = model.decode(z)
        predicted = model.decode(model.latent_step(z, model.encode_control(action)))
    batch = BatchedPDE(task, len(states))
    batch.reset(np.arange(len(states)), states)
    batch.step(u)
    return {
        "now": clean.numpy().mean(1),
        "round_trip": round_trip.numpy().mean(1),
        "surrogate": predicted.numpy().mean(1),
        "real": task.observe(batch.states).mean(1),
    }


def _direction_share(observer: Any) -> float:
    """Squared cosine between the constant field and the span of the filter's directions."""
    span, _ = np.linalg.qr((observer.directions * observer.scale).T)  # in sensor units
    constant = np.ones(span.shape[0]) / np.sqrt(span.shape[0])
    return float(np.sum((span.T @ constant) ** 2))


def fidelity(directory: str) -> dict[str, Any]:
    """The first table's measures for one run directory."""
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
    still = _means(dense, task, states, zero)
    small, large = (_means(dense, task, states, zero + a) for a in (0.1, 1.0))
    clear = np.abs(still["now"]) > np.median(np.abs(still["now"]))  # a mean to speak of

    def kept(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.median(a[clear] / b[clear]))

    out["kept"] = {
        "round_trip": kept(still["round_trip"], still["now"]),
        "latent_step": kept(still["surrogate"], still["round_trip"]),
        "surrogate": kept(still["surrogate"], still["now"]),
        "real": kept(still["real"], still["now"]),
    }
    assert run.surrogate is not None and hasattr(run.controller, "observer")  # observed runs
    out["direction_share"] = _direction_share(run.controller.observer)

    def response(pushed: dict[str, np.ndarray], model: dict[str, np.ndarray]) -> float:
        return float(
            np.mean(pushed["surrogate"] - model["surrogate"])
            / np.mean(pushed["real"] - still["real"])
        )

    out["response"] = (response(small, still), response(large, still))
    sparse = [_means(run.surrogate, task, states, u) for u in (zero, zero + 0.1)]
    out["sparse_response"] = response(sparse[1], sparse[0])
    return out


def fidelity_table(results: list[dict[str, Any]]) -> list[str]:
    """The markdown table of :func:`fidelity` results."""
    lines = [
        "| run | zero: surrogate / real | P: surrogate / real | policy: surrogate / real "
        "| mean kept in one step: round trip, latent step, surrogate / real "
        "| constant field in the directions' span "
        "| response to a uniform action of 0.1: surrogate, thresholded model "
        "| response to a uniform action of 1 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        cells = [f"{r[k][0]:.1f} / {r[k][1]:.1f}" for k in ("zero", "p", "policy")]
        k = r["kept"]
        kept = f"{k['round_trip']:.2f}, {k['latent_step']:.2f}, {k['surrogate']:.2f} / "
        kept += f"{k['real']:.2f}"
        response = f"{r['response'][0]:.2f}, {r['sparse_response']:.2f} | {r['response'][1]:.2f}"
        name = "/".join(Path(r["run"]).parts[-2:])
        lines.append(
            f"| {name} | {' | '.join(cells)} | {kept} | {r['direction_share']:.2f} | {response} |"
        )
    return lines


def critic_table(groups: dict[str, list[str]]) -> list[str]:
    """Explained variance and value loss over every PPO update of each group's runs.

    ``groups`` maps a row's name to the glob patterns of its run directories.
    """
    lines = [
        "| runs | number | PPO updates | explained variance: range, mean | final explained "
        "variance: range | value loss: range |",
        "|---|---|---|---|---|---|",
    ]
    for name, patterns in groups.items():
        paths = sorted({p for pattern in patterns for p in glob.glob(f"{pattern}/progress.csv")})
        ev: list[float] = []
        loss: list[float] = []
        final: list[float] = []
        for path in paths:
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if r.get("train/explained_variance")]
            ev += [float(r["train/explained_variance"]) for r in rows]
            loss += [float(r["train/value_loss"]) for r in rows]
            final.append(float(rows[-1]["train/explained_variance"]))
        if not paths:
            continue
        lines.append(
            f"| {name} | {len(paths)} | {len(ev)} | {min(ev):.2f} to {max(ev):.2f}, "
            f"{np.mean(ev):.3f} | {min(final):.2f} to {max(final):.2f} | "
            f"{min(loss):.2g} to {max(loss):.2g} |"
        )
    return lines


CRITIC_GROUPS = {  # the paper's and the projected presets' runs, and the critic ablation's
    "Burgers (runs/projected, runs/paper-baselines)": [
        "runs/projected/burgers-*/seed-*",
        "runs/paper-baselines/burgers-*/seed-*",
    ],
    "Navier-Stokes (runs/projected, runs/paper-baselines)": [
        "runs/projected/ns-*/seed-*",
        "runs/paper-baselines/ns-*/seed-*",
    ],
    **{
        f"critic ablation: {variant}": [f"runs/ablation/{variant}/seed-*"]
        for variant in ("po-k5-observed-std02",)
    },
    "the conserved presets (runs/conserved)": ["runs/conserved/burgers-*-k5-conserved/seed-*"],
}


def exploration_table() -> list[str]:
    """P with Gaussian command noise on the real env (the third table)."""
    lines = [
        "| case | noise std | per-step reward | std of the episode sums |",
        "|---|---|---|---|",
    ]
    for case in ("burgers-fo", "burgers-po"):
        task = make_task(case)[0]
        p = ProportionalController.for_task(task, 5.0)
        for std in (0.0, 0.2, 1.0):
            env, rng = PDEVecEnv(task, N), np.random.default_rng(0)
            env.seed(1000)
            obs, sums = env.reset(), np.zeros(N)
            for _ in range(STEPS):
                command = p.act(obs) + std * rng.standard_normal((N, task.n_actions))
                obs, reward, _, _ = env.step(command)
                sums += reward
            lines.append(f"| {case} | {std} | {sums.mean() / STEPS:.1f} | {sums.std():.0f} |")
    return lines


def _persistence(means: np.ndarray, actions: np.ndarray, first: int) -> float:
    """``a`` of the least-squares ``m' = a m + b u + c`` on the steps from ``first`` on."""
    rows = np.c_[means[first:-1].ravel(), actions[first:].reshape(-1, actions.shape[-1])]
    rows = np.c_[rows, np.ones(len(rows))]
    return float(np.linalg.lstsq(rows, means[first + 1 :].ravel(), rcond=None)[0][0])


def first_step_table() -> list[str]:
    """Least-squares persistence of the noise-free sensor mean, with and without first steps.

    200 episodes of 20 random-action steps (uniform on [-1, 1]) from the task's initial
    states; the model ``m' = a m + b u + c`` of the spatial mean of the noise-free sensors,
    fitted on every transition, and on those after an episode's first step.
    """
    lines = [
        "| case | sensors | persistence, all transitions | without each episode's first |",
        "|---|---|---|---|",
    ]
    for case in ("burgers-fo", "burgers-po"):
        task = make_task(case)[0]
        batch, rng = BatchedPDE(task, 200), np.random.default_rng(0)
        batch.seed(list(range(200)))
        batch.reset()
        means, actions = [task.observe(batch.states).mean(1)], []
        for _ in range(STEPS):
            actions.append(rng.uniform(-1, 1, (200, task.n_actions)))
            batch.step(actions[-1])
            means.append(task.observe(batch.states).mean(1))
        m, u = np.array(means), np.array(actions)
        fits = [_persistence(m, u, first) for first in (0, 1)]
        lines.append(f"| {case} | {task.n_obs} | {fits[0]:.3f} | {fits[1]:.3f} |")
    return lines


def _warmup(task: Any, seed: int) -> TransitionBuffer:
    """1,000 random-action real steps (50 episodes of 20, uniform on [-1, 1]), a warm-up."""
    from symctl.rl.train import _collect

    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0)
    env = PDEVecEnv(task, 50)
    env.seed(seed)
    _collect(
        env, STEPS, lambda obs, _: rng.uniform(-1, 1, (len(obs), task.n_actions)), buffer, True
    )
    return buffer


def noisy_persistence_table() -> list[str]:
    """The persistence of the noisy sensors' mean, as the fits estimate it from a warm-up.

    Three warm-ups of 1,000 random-action steps; ``m' = a m + b u + c`` on the mean of the
    noisy sensors, by least squares and by the instrumental variables of the latent model's
    fit (the previous step's mean and actions, the current actions, 1). The mean itself is
    conserved: ``a = 1``.
    """
    from symctl.surrogate.init import instrumental_fit

    lines = [
        "| case | warm-up seed | least squares | instrumental variables |",
        "|---|---|---|---|",
    ]
    for case in ("burgers-fo", "burgers-po"):
        task = make_task(case)[0]
        for seed in (0, 1, 2):
            buffer = _warmup(task, seed)
            prev, rows = buffer.sequences(2).T
            obs, nxt, actions = buffer.observations, buffer.next_observations, buffer.actions
            ones = np.ones((len(rows), 1))
            regressors = np.c_[obs[rows].mean(1), actions[rows], ones]
            target = nxt[rows].mean(1, keepdims=True)
            instruments = np.c_[obs[prev].mean(1), actions[prev], actions[rows], ones]
            ols = np.linalg.lstsq(regressors, target, rcond=None)[0][0, 0]
            iv = instrumental_fit(regressors, target, instruments)[0, 0]
            lines.append(f"| {case} | {seed} | {ols:.3f} | {iv:.3f} |")
    ols, iv = _synthetic_persistence(np.random.default_rng(0), trials=200)
    lines.append(
        f"| synthetic (PO's sizes) | median of 200, std | {np.median(ols):.3f}, {np.std(ols):.3f} "
        f"| {np.median(iv):.3f}, {np.std(iv):.3f} |"
    )
    return lines


def _synthetic_persistence(rng: np.random.Generator, trials: int) -> tuple[list, list]:
    """The two estimates on data made to PO's sizes, ``trials`` times.

    50 episodes of 20 steps of a mean ``m' = m + 0.00625 sum(u)`` (8 actuators, ``u``
    uniform on [-1, 1]) from ``N(0, 0.036)``, seen with noise of standard deviation 0.072
    (0.5 over the root of 48 sensors).
    """
    from symctl.surrogate.init import instrumental_fit

    ols, iv = [], []
    for _ in range(trials):
        u = rng.uniform(-1, 1, (50, STEPS, 8))
        m = np.cumsum(np.c_[rng.normal(0, 0.036, 50), 0.00625 * u.sum(2)], axis=1)
        y = m + rng.normal(0, 0.072, m.shape)
        t = np.arange(1, STEPS)  # rows with a previous step
        ones = np.ones((50 * len(t), 1))
        regressors = np.c_[y[:, t].ravel(), u[:, t].reshape(-1, 8), ones]
        target = y[:, t + 1].reshape(-1, 1)
        instruments = np.c_[y[:, t - 1].ravel(), u[:, t - 1].reshape(-1, 8), regressors[:, 1:]]
        ols.append(np.linalg.lstsq(regressors, target, rcond=None)[0][0, 0])
        iv.append(instrumental_fit(regressors, target, instruments)[0, 0])
    return ols, iv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs",
        default="runs/projected/burgers-*-k5-observed/seed-*,"
        "runs/conserved/burgers-*-k5-conserved/seed-*",
        help="comma-separated globs of run directories",
    )
    parser.add_argument("--markdown", type=Path)
    args = parser.parse_args()
    directories = [d for pattern in args.runs.split(",") for d in sorted(glob.glob(pattern))]
    if not directories:
        raise SystemExit(f"no run directories match {args.runs!r}")
    sections = [
        "The surrogate against the real env (observed and conserved runs; the module docstring):",
        "\n".join(fidelity_table([fidelity(d) for d in directories])),
        "PPO's critic (every update of every run's `progress.csv`):",
        "\n".join(critic_table(CRITIC_GROUPS)),
        "The cost of exploring (P plus Gaussian command noise, real env, 64 episodes):",
        "\n".join(exploration_table()),
        "The first step of an episode (the noise-free sensor mean, least squares):",
        "\n".join(first_step_table()),
        "The persistence of the noisy sensors' mean (1,000 random-action steps; truth 1):",
        "\n".join(noisy_persistence_table()),
    ]
    text = "\n\n".join(sections) + "\n"
    print(text)
    if args.markdown:
        args.markdown.write_text(text)


if __name__ == "__main__":
    main()
