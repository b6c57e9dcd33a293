"""The bookkeeping both training loops share (:class:`_Run`) and what they return.

A run owns its seed streams, the counted real envs, the evaluation curve, the checkpoints
(:mod:`symctl.rl.checkpoint`) and SB3's logger; :meth:`_Run.finish` turns it into a
:class:`TrainResult`.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from symctl.rl.observer import Filter, TrainedController, policy_controller
from symctl.rl.policy import parameter_counts
from symctl.rl.wrappers import InteractionCounter
from symctl.surrogate import AESINDyC, Surrogate

__all__ = ["Progress", "TrainResult"]

Progress = Callable[[dict[str, Any]], None]


@dataclass
class TrainResult:
    """A finished training run: the models, the data and what was measured."""

    config: TrainConfig
    seed: int
    fast: bool
    model: PPO
    controller: TrainedController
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
    observer: Filter | None = None  # the filter the policy acts through, if any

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
        self._resume_from: Checkpoint | None = None
        if resume and log_dir is not None:  # refused here, before any file is touched
            self._resume_from = latest_checkpoint(log_dir, config, seed, fast)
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
        # per Dyna collection (and the final round of PPO updates with threshold_every_refit)
        self.surrogate_divergences: list[int] = []
        self.faults: dict[str, Any] = {}
        self.observer: Filter | None = None  # with [ppo] observer, once fitted
        self.logger = None
        if log_dir is not None:
            formats = ["csv"] + (["tensorboard"] if importlib.util.find_spec("tensorboard") else [])
            self.logger = configure(str(log_dir), formats)

    def latest_checkpoint(self) -> Checkpoint:
        """The checkpoint a resumed run continues from (found and checked at construction)."""
        if self._resume_from is None:
            raise ValueError("this run was not built to resume (resume=False)")
        return self._resume_from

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
        last_threshold: tuple[Any, int, dict[str, Any]] | None = None,
    ) -> None:
        """Write a Dyna run's state after ``done`` collections (no run directory: nothing).

        ``last_threshold``: the last refit's dense model, its fit count and the record of its
        thresholding (``threshold_every_refit``), which the run's end needs.
        """
        if self.log_dir is None:
            return
        state = self._state(model, _generators(collector))
        state.update(fits=fits, n_fits=surrogate.n_fits_, warmup_actions=generator_state(rng))
        dense = None
        if last_threshold is not None:
            dense, dense_fits, record = last_threshold
            state.update(last_threshold={"dense_fits": dense_fits, "record": record})
        write_checkpoint(
            self.log_dir, done, state, model, buffer, surrogate.model_, dense_model=dense
        )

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

    def controller(self, model: PPO) -> TrainedController:
        """The policy as it acts on the real env (:func:`~symctl.rl.observer.policy_controller`)."""
        return policy_controller(model, self.task, self.config.ppo, self.observer)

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
