"""Dyna-style PPO on the AE+SINDy-C surrogate (paper Algorithm 1) and the model-free baseline.

:func:`train_dyna` reads as the paper's algorithm: random-action real steps warm up the
buffer and the surrogate is fitted; then, per collection, PPO updates ``k_dyn - 1`` times on
the batched surrogate env, the current deterministic policy collects real data, and the
surrogate is refit (by default from the last model, a warm start). PPO only ever trains on
the surrogate ``VecEnv``; real data comes through ``policy.predict``.
:func:`train_model_free` trains the same PPO on the real env alone. Every real env-step
taken for training is counted (a batched step of B members counts B) and is the x-axis of
the learning curve; evaluation runs on separate envs. With ``[ppo] observer`` the policy
acts, in the surrogate env and on the real one, through a Kalman filter of the
observations (:mod:`symctl.rl.observer`) that is refitted with the surrogate.
"""

from __future__ import annotations

import copy
import importlib.util
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure

from symctl.config import TrainConfig, config_to_dict
from symctl.data import TransitionBuffer
from symctl.envs import PDETask, make_task
from symctl.envs.vec import PDEVecEnv
from symctl.errors import ConfigError
from symctl.evaluation import SEEDS, evaluate, evaluation_task
from symctl.rl.checkpoint import (
    Checkpoint,
    generator_state,
    global_rng_states,
    latest_checkpoint,
    set_generator_state,
    set_global_rng_states,
    write_checkpoint,
)
from symctl.rl.observer import LinearObserver, ObservedController, ObserverVecEnv, fit_observer
from symctl.rl.policy import (
    PolicyController,
    make_ppo,
    parameter_counts,
    persistent_projection,
    set_projection,
)
from symctl.rl.wrappers import InteractionCounter, RescaleActions
from symctl.surrogate import (
    ARCHITECTURES,
    AESINDyC,
    Architecture,
    LossWeights,
    Surrogate,
    load_model,
    threshold,
)
from symctl.surrogate.env import initial_observations, surrogate_vec_env

__all__ = ["TrainResult", "make_surrogate", "train", "train_dyna", "train_model_free"]

Progress = Callable[[dict[str, Any]], None]


@dataclass
class TrainResult:
    """A finished training run: the models, the data and what was measured."""

    config: TrainConfig
    seed: int
    fast: bool
    model: PPO
    controller: PolicyController | ObservedController
    fom_interactions: int
    wall_time_s: float
    curve: list[dict[str, Any]]
    final: dict[str, Any]
    parameters: dict[str, int]
    surrogate: Surrogate | None = None
    dense_model: AESINDyC | None = None  # the surrogate's model before the final threshold
    buffer: TransitionBuffer | None = None
    fits: list[dict[str, Any]] = field(default_factory=list)
    threshold: dict[str, Any] | None = None
    faults: dict[str, Any] = field(default_factory=dict)
    observer: LinearObserver | None = None  # the filter the policy acts through, if any

    def metrics(self) -> dict[str, Any]:
        """The ``metrics.json`` of the run (the window schema of ``symctl evaluate``)."""
        return {
            "preset": self.config.name,
            "seed": self.seed,
            "fast": self.fast,
            "method": self.config.method,
            "fom_interactions": self.fom_interactions,
            "wall_time_s": self.wall_time_s,
            "final": self.final,
            "curve": self.curve,
            "parameters": self.parameters,
            "surrogate_fits": self.fits,
            "threshold": self.threshold,
            "faults": self.faults,
        }


class _Run:
    """What both loops share: the counted real env, the evaluation and the records."""

    def __init__(
        self,
        config: TrainConfig,
        seed: int,
        fast: bool,
        log_dir: Path | None,
        progress: Progress | None,
        resume: bool = False,
    ) -> None:
        self.config, self.seed, self.fast, self.progress = config, seed, fast, progress
        self.log_dir = log_dir
        if resume and log_dir is None:
            raise ValueError("resume needs the run directory (log_dir) holding the checkpoints")
        if resume and log_dir is not None and (log_dir / "progress.csv").exists():
            # SB3's CSV logger truncates the file it opens: keep the earlier part
            parts = sorted(log_dir.glob("progress.before-resume-*.csv"))
            (log_dir / "progress.csv").rename(
                log_dir / f"progress.before-resume-{len(parts) + 1}.csv"
            )
        self.streams = np.random.SeedSequence(seed)  # independent streams per env and pool
        self.tic = time.perf_counter()
        self.task: PDETask = make_task(config.env, **config.env_overrides)[0]
        overrides = {k: v for k, v in config.env_overrides.items() if k != "episode_steps"}
        self.eval_task = evaluation_task(config.eval_case, **overrides)
        self.bell = f"{config.eval_case}-bell" if config.env.startswith("burgers") else None
        self.bell_task = evaluation_task(self.bell, **overrides) if self.bell else None
        self.eval_seeds = SEEDS[:1] if fast else SEEDS
        self.real_envs: list[InteractionCounter] = []
        self.curve: list[dict[str, Any]] = []
        self.surrogate_divergences: list[int] = []  # per Dyna collection
        self.faults: dict[str, Any] = {}
        self.observer: LinearObserver | None = None  # with [ppo] observer, once fitted
        self.logger = None
        if log_dir is not None:
            formats = ["csv"] + (["tensorboard"] if importlib.util.find_spec("tensorboard") else [])
            self.logger = configure(str(log_dir), formats)

    def latest_checkpoint(self) -> Checkpoint:
        assert self.log_dir is not None  # checked in __init__
        return latest_checkpoint(self.log_dir, self.config, self.seed, self.fast)

    def _state(self, model: PPO, generators: list[np.random.Generator]) -> dict[str, Any]:
        """What both loops checkpoint: the run's position, SB3's counters, the generators."""
        return {
            "config": config_to_dict(self.config),
            "seed": self.seed,
            "fast": self.fast,
            "elapsed_s": time.perf_counter() - self.tic,
            "streams_spawned": self.streams.n_children_spawned,
            "counts": [env.count for env in self.real_envs],
            "divergences": [_diverged(env) for env in self.real_envs],
            "surrogate_divergences": self.surrogate_divergences,
            "curve": self.curve,
            "sb3": {
                "num_timesteps": model.num_timesteps,
                "n_updates": model._n_updates,
                "episode_num": model._episode_num,
            },
            "rng": {**global_rng_states(), "envs": [generator_state(g) for g in generators]},
        }

    def _restore(self, saved: Checkpoint, model: PPO, env: InteractionCounter) -> dict[str, Any]:
        state = saved.state
        self.tic = time.perf_counter() - state["elapsed_s"]
        self.streams = np.random.SeedSequence(
            self.seed, n_children_spawned=state["streams_spawned"]
        )
        for counted, count, diverged in zip(
            self.real_envs, state["counts"], state["divergences"], strict=True
        ):
            counted.count = count
            counted.venv._batch.n_diverged = diverged  # type: ignore[attr-defined]
        self.surrogate_divergences = list(state["surrogate_divergences"])
        self.curve = list(state["curve"])
        model.policy.load_state_dict(saved.ppo["policy"])
        model.policy.optimizer.load_state_dict(saved.ppo["optimizer"])
        model.num_timesteps = state["sb3"]["num_timesteps"]
        model._n_updates = state["sb3"]["n_updates"]
        model._episode_num = state["sb3"]["episode_num"]
        for generator, value in zip(_generators(env), state["rng"]["envs"], strict=True):
            set_generator_state(generator, value)
        env.venv._reset_seeds()  # its seeds were consumed by its first reset
        set_global_rng_states(state["rng"])
        torch.set_rng_state(saved.ppo["torch_rng"])
        return state

    def checkpoint(
        self,
        done: int,
        buffer: TransitionBuffer,
        surrogate: Surrogate,
        model: PPO,
        fits: list[dict[str, Any]],
        collector: InteractionCounter,
        rng: np.random.Generator,
    ) -> None:
        """Write a Dyna run's state after ``done`` collections (no run directory: nothing)."""
        if self.log_dir is None:
            return
        state = self._state(model, _generators(collector))
        state.update(fits=fits, n_fits=surrogate.n_fits_, warmup_actions=generator_state(rng))
        write_checkpoint(self.log_dir, done, state, model, buffer, surrogate.model_)

    def restore(
        self,
        saved: Checkpoint,
        model: PPO,
        collector: InteractionCounter,
        rng: np.random.Generator,
    ) -> int:
        """Put a Dyna run in the checkpoint's state; returns the collections done."""
        state = self._restore(saved, model, collector)
        set_generator_state(rng, state["warmup_actions"])
        return int(state["done"])

    def checkpoint_model_free(self, done: int, model: PPO, env: InteractionCounter) -> None:
        """Write a model-free run's state after ``done`` PPO updates, its env included."""
        if self.log_dir is None:
            return
        batch = env.venv._batch  # type: ignore[attr-defined]
        arrays = {
            "states": batch.states,
            "t": batch.t,
            "worst": batch.worst,
            "is_reset": batch._is_reset,
            "last_obs": np.asarray(model._last_obs),
            "last_episode_starts": np.asarray(model._last_episode_starts),
        }
        state = self._state(model, _generators(env))
        write_checkpoint(self.log_dir, done, state, model, arrays=arrays)

    def restore_model_free(self, saved: Checkpoint, model: PPO, env: InteractionCounter) -> int:
        """Put a model-free run in the checkpoint's state; returns the PPO updates done."""
        state = self._restore(saved, model, env)
        arrays = saved.arrays()
        batch = env.venv._batch  # type: ignore[attr-defined]
        batch.states[...] = arrays["states"]
        batch.t[...] = arrays["t"]
        batch.worst[...] = arrays["worst"]
        batch._is_reset[...] = arrays["is_reset"]
        model._last_obs = arrays["last_obs"]
        model._last_episode_starts = arrays["last_episode_starts"]
        return int(state["done"])

    @property
    def interactions(self) -> int:
        """Real env-steps taken for training so far."""
        return sum(env.count for env in self.real_envs)

    def next_seed(self) -> int:
        """A base seed from a fresh child stream of the run's seed (members take base + i)."""
        return int(self.streams.spawn(1)[0].generate_state(1)[0])

    def real_env(self, n_envs: int) -> InteractionCounter:
        """A counted real ``VecEnv`` (physical actions), seeded apart from everything else."""
        env = InteractionCounter(PDEVecEnv(self.task, n_envs))
        env.seed(self.next_seed())
        self.real_envs.append(env)
        return env

    def controller(self, model: PPO) -> PolicyController | ObservedController:
        """The policy in physical units, behind the observer when the run has one."""
        policy = PolicyController(model, self.task.action_low, self.task.action_high)
        return policy if self.observer is None else ObservedController(policy, self.observer)

    def evaluate(self, model: PPO, case: str | None = None, task: PDETask | None = None) -> dict:
        case, task = (case, task) if case else (self.config.eval_case, self.eval_task)
        result = evaluate(self.controller(model), case, self.eval_seeds, task=task)
        return result.to_dict()

    def record(self, model: PPO, **extra: Any) -> None:
        """Evaluate the policy on the real env and add a point to the curve."""
        result = self.evaluate(model)
        point = {
            "fom_interactions": self.interactions,
            "windows": result["windows"],
            "diverged": result["diverged"],
            **extra,
        }
        self.curve.append(point)
        if self.logger is not None:
            self.logger.record("symctl/fom_interactions", self.interactions)
            for window, stats in result["windows"].items():
                self.logger.record(f"symctl/eval_{window}_per_step", stats["per_step_mean"])
            self.logger.dump(self.interactions)  # the x-axis: real interactions
        if self.progress is not None:
            self.progress({"stage": "evaluation", **point})

    def finish(self, model: PPO, **extra: Any) -> TrainResult:
        if not self.curve or self.curve[-1]["fom_interactions"] != self.interactions:
            self.record(model)
        final = {"windows": self.curve[-1]["windows"], "diverged": self.curve[-1]["diverged"]}
        fits = extra.get("fits", [])
        self.faults = {
            "real_divergences": sum(_diverged(env) for env in self.real_envs),
            "surrogate_divergences": self.surrogate_divergences,
            "fit_divergences": [i for i, fit in enumerate(fits) if fit.get("diverged")],
            "evaluation_divergences": sum(int(point["diverged"]) for point in self.curve),
        }
        if self.bell:
            final["bell"] = self.evaluate(model, self.bell, self.bell_task)
        return TrainResult(
            config=self.config,
            seed=self.seed,
            fast=self.fast,
            model=model,
            controller=self.controller(model),
            fom_interactions=self.interactions,
            wall_time_s=time.perf_counter() - self.tic,
            curve=self.curve,
            final=final,
            parameters=parameter_counts(model),
            faults=self.faults,
            observer=self.observer,
            **extra,
        )


def _diverged(env: Any) -> int:
    """Episodes of a wrapped ``PDEVecEnv`` that ended in a divergence."""
    return int(env.venv.n_diverged)


def _generators(env: InteractionCounter) -> list[np.random.Generator]:
    """The random generators of a counted real env's members (initial states, noise)."""
    return env.venv._batch.rngs  # type: ignore[attr-defined]


def _restored_data(
    saved: Checkpoint, config: TrainConfig, seed: int
) -> tuple[TransitionBuffer, Surrogate, list[dict[str, Any]]]:
    buffer = TransitionBuffer.load(saved.directory / "buffer.npz")
    model = load_model(saved.directory / "surrogate")
    surrogate = make_surrogate(config, seed).warm_start(model, n_fits=saved.state["n_fits"])
    return buffer, surrogate, list(saved.state["fits"])


def _collect(
    env: InteractionCounter,
    steps_per_env: int,
    act: Callable,
    buffer: TransitionBuffer,
    warmup: bool,
) -> None:
    """Run every member of ``env`` for ``steps_per_env`` steps and store whole episodes.

    ``act(obs, starts)`` answers the actions; ``starts`` marks the members whose episode
    begins with ``obs``.
    """
    obs = np.asarray(env.reset())
    episodes: list[tuple[list, list]] = [([o], []) for o in obs]
    starts = np.ones(len(obs), dtype=bool)
    for _ in range(steps_per_env):
        action = act(obs, starts)
        next_obs, _, dones, infos = env.step(action)
        obs, starts = np.asarray(next_obs), np.asarray(dones, dtype=bool)
        for i, (observations, actions) in enumerate(episodes):
            if not infos[i]["diverged"]:  # a diverged step has no finite next state to keep
                actions.append(action[i])
                observations.append(infos[i]["terminal_observation"] if dones[i] else obs[i])
            if dones[i]:
                if actions:
                    buffer.add_episode(np.array(observations), np.array(actions), warmup=warmup)
                episodes[i] = ([obs[i]], [])
    for observations, actions in episodes:
        if actions:
            buffer.add_episode(np.array(observations), np.array(actions), warmup=warmup)


def _random_actions(config: TrainConfig, n_actions: int, rng: np.random.Generator) -> Callable:
    """The warm-up's actions: uniform on ``[warmup_low, warmup_high]`` per actuator."""

    def act(obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        return rng.uniform(config.warmup_low, config.warmup_high, (len(obs), n_actions))

    return act


def _acting(controller: PolicyController | ObservedController) -> Callable:
    """``act(obs, starts)`` of a controller, its ``predict`` state carried between steps."""
    state: Any = None

    def act(obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        nonlocal state
        action, state = controller.predict(obs, state, starts)
        return np.asarray(action)

    return act


def _check_projection(config: TrainConfig, task: PDETask) -> None:
    if config.ppo.projection > task.n_obs:
        raise ConfigError(
            f"[ppo] projection ({config.ppo.projection}) must not exceed the observation "
            f"width of env {config.env!r} ({task.n_obs})"
        )


def _set_projection(model: PPO, buffer: TransitionBuffer, k: int) -> None:
    """Fill the policy's projection from the persistent directions of the buffer's data."""
    set_projection(model, *persistent_projection(buffer.observations, buffer.next_observations, k))


def _members(steps: int, episode_steps: int) -> tuple[int, int]:
    """Members and steps per member of a collection of ``steps`` real steps (whole episodes)."""
    if steps % episode_steps:
        raise ValueError(
            f"collections must be whole episodes: {steps} real steps with {episode_steps}-step "
            "episodes"
        )
    return steps // episode_steps, episode_steps


def make_surrogate(config: TrainConfig, seed: int) -> Surrogate:
    """The unfitted :class:`~symctl.surrogate.Surrogate` of a config's surrogate settings."""
    s = config.surrogate
    arch = ARCHITECTURES[s.architecture]
    arch = Architecture(**{**asdict(arch), "activation": s.activation})
    weights = LossWeights(s.reconstruction, s.sparsity, s.consistency, s.multistep, s.horizon)
    return Surrogate(
        arch,
        weights,
        lr=s.lr,
        batch_size=s.batch_size,
        epochs=s.epochs,
        seed=seed,
        renormalise=s.renormalise,
        init=s.init,
        warm_start_refits=s.warm_start,
    )


def train_dyna(
    config: TrainConfig,
    seed: int = 0,
    fast: bool = False,
    log_dir: Path | None = None,
    progress: Progress | None = None,
    resume: bool = False,
) -> TrainResult:
    """Dyna-style PPO on the AE+SINDy-C surrogate (see the module docstring).

    With a ``log_dir`` a checkpoint is written there after every collection
    (:mod:`symctl.rl.checkpoint`); ``resume`` continues from the latest one.
    """
    run = _Run(config, seed, fast, log_dir, progress, resume)
    task, ppo = run.task, config.ppo
    _check_projection(config, task)
    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(task.n_obs, task.n_actions, config.surrogate.buffer_capacity)
    # fresh real initial states; noise-free where the surrogate env adds the noise itself
    noisy = not config.surrogate.observation_noise
    pool = initial_observations(task, 256, seed=run.next_seed(), noisy=noisy)

    noise = task.observation_noise_std if config.surrogate.observation_noise else 0.0

    def surrogate_env(surrogate: Surrogate) -> RescaleActions | ObserverVecEnv:
        """A fresh surrogate env of the (re)fitted model (and observer), as they are now."""
        env = RescaleActions(
            surrogate_vec_env(
                surrogate.model_,
                task,
                pool,
                ppo.n_envs,
                observation_noise_std=noise,
                episode_steps=config.surrogate.episode_steps or None,
            )
        )
        return env if run.observer is None else ObserverVecEnv(env, run.observer)

    def fit_filter() -> None:
        """(Re)fit the observer to the buffer (its directions: the warm-up's, never dropped)."""
        if ppo.observer:
            sensors = task.observation_noise_std
            run.observer = fit_observer(buffer, ppo.projection, sensors, ppo.observer_floor)

    n, steps = _members(config.warmup_steps, task.episode_steps)
    warmup = run.real_env(n)
    saved = run.latest_checkpoint() if resume else None
    if saved is None:
        _collect(warmup, steps, _random_actions(config, task.n_actions, rng), buffer, warmup=True)
        surrogate = make_surrogate(config, seed).fit(buffer)
        fits = [asdict(surrogate.result_)]
    else:  # the buffer and surrogate of the last completed collection
        buffer, surrogate, fits = _restored_data(saved, config, seed)
    fit_filter()
    env = surrogate_env(surrogate)
    model = make_ppo(ppo, env, seed)  # SB3 seeds the policy (and the env) with `seed`
    if ppo.projection and not ppo.observer and saved is None:  # (resumed: it has its own)
        _set_projection(model, buffer, ppo.projection)
    if run.logger is not None:
        model.set_logger(run.logger)
    n, steps = _members(config.steps_per_collection, task.episode_steps)
    collector = run.real_env(n)
    start = 0 if saved is None else run.restore(saved, model, collector, rng)
    for collection in range(start, config.n_collections):
        if collection:  # the refit moved the encoder: a fresh surrogate env
            env = surrogate_env(surrogate)
            model.set_env(env)
        env.seed(run.next_seed())  # its own stream (PPO's constructor seeded it with `seed`)
        model.learn(config.ppo_updates_per_collection * ppo.n_samples, reset_num_timesteps=False)
        _collect(collector, steps, _acting(run.controller(model)), buffer, warmup=False)
        surrogate.fit(buffer)
        fit_filter()
        fits.append(asdict(surrogate.result_))
        if config.surrogate.threshold_every_refit:
            threshold(
                surrogate, buffer, config.surrogate.threshold, config.surrogate.threshold_rounds
            )
        run.surrogate_divergences.append(_diverged(env))  # episodes PPO saw blow up
        if (collection + 1) % config.eval_every == 0:
            run.record(model, surrogate_loss=surrogate.result_.validation.get("total"))
        run.checkpoint(collection + 1, buffer, surrogate, model, fits, collector, rng)
    dense, dense_fits = copy.deepcopy(surrogate.model_), surrogate.n_fits_
    sparse = threshold(
        surrogate, buffer, config.surrogate.threshold, config.surrogate.threshold_rounds
    )
    return run.finish(
        model,
        surrogate=surrogate,
        dense_model=dense,
        buffer=buffer,
        fits=fits,
        threshold={**sparse.to_dict(), "dense_fits": dense_fits},
    )


def train_model_free(
    config: TrainConfig,
    seed: int = 0,
    fast: bool = False,
    log_dir: Path | None = None,
    progress: Progress | None = None,
    resume: bool = False,
) -> TrainResult:
    """The same PPO on the real env only (the paper's baseline).

    With a ``log_dir`` a checkpoint is written after every evaluation; ``resume`` continues
    from the latest one.
    """
    run = _Run(config, seed, fast, log_dir, progress, resume)
    ppo = config.ppo
    _check_projection(config, run.task)
    env = run.real_env(ppo.n_envs)
    model = make_ppo(ppo, RescaleActions(env), seed)
    env.seed(run.next_seed())  # PPO's constructor seeded it with `seed`; keep it apart
    if run.logger is not None:
        model.set_logger(run.logger)
    if ppo.projection:  # random-action steps for the projection, counted as training steps
        n, steps = _members(config.warmup_steps, run.task.episode_steps)
        warmup = run.real_env(n)  # built on resume too: the checkpoint restores its count
        if not resume:  # (a resumed policy has its projection)
            buffer = TransitionBuffer(run.task.n_obs, run.task.n_actions, capacity=0)
            act = _random_actions(config, run.task.n_actions, np.random.default_rng(seed))
            _collect(warmup, steps, act, buffer, warmup=True)
            _set_projection(model, buffer, ppo.projection)
    done = 0 if not resume else run.restore_model_free(run.latest_checkpoint(), model, env)
    while done < config.baseline_updates:
        chunk = min(config.eval_every, config.baseline_updates - done)
        model.learn(chunk * ppo.n_samples, reset_num_timesteps=False)
        done += chunk
        run.record(model)
        run.checkpoint_model_free(done, model, env)
    return run.finish(model)


def train(
    config: TrainConfig,
    seed: int = 0,
    fast: bool = False,
    log_dir: Path | None = None,
    progress: Progress | None = None,
    resume: bool = False,
) -> TrainResult:
    """Train a config by its method (``--fast``: :meth:`TrainConfig.fast`, a cut budget).

    ``resume`` continues the run from the latest checkpoint in ``log_dir``.
    """
    if fast:
        config = config.fast()
    loop = train_dyna if config.method == "dyna" else train_model_free
    return loop(config, seed, fast, log_dir, progress, resume)
