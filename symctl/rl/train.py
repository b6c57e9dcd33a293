"""Dyna-style PPO on the AE+SINDy-C surrogate (paper Algorithm 1) and the model-free baseline.

:func:`train_dyna` reads as the paper's algorithm: random-action real steps warm up the
buffer and the surrogate is fitted; then, per collection, PPO updates ``k_dyn - 1`` times on
the batched surrogate env, the current deterministic policy collects real data, and the
surrogate is refit (by default from the last model, a warm start; with ``[surrogate]
fresh_last_refit`` the refit after the last collection is a fit of the whole buffer from the
initialisation). PPO only ever trains on the surrogate ``VecEnv``; real data comes through
``policy.predict``. The surrogate is thresholded once after the last PPO update (the paper's
order), or, with ``[surrogate] threshold_every_refit``, at every refit, and then PPO's last
updates run on the last refit's sparse model, so that the model PPO trained on last is the
one that is deployed. :func:`train_model_free` trains the same PPO on the real env alone.
Every real env-step taken for training is counted (a batched step of B members counts B) and
is the x-axis of the learning curve; evaluation runs on separate envs. With ``[ppo]
observer`` the policy acts, in the surrogate env and on the real one, through a Kalman
filter of the observations (:mod:`symctl.rl.observer`) that is refitted with the surrogate;
with ``[ppo] feedback_gain`` the policy's actions are residuals on the P controller
(:mod:`symctl.rl.wrappers`), with ``[ppo] phase`` (Navier--Stokes) actor and critic also
read the phase ``t / T`` of the episode (:class:`~symctl.rl.wrappers.PhaseVecEnv` on PPO's
env, :class:`~symctl.rl.wrappers.PhaseController` on the real one; the buffer and the
surrogate never see it). What both loops share (seeds, counted envs, evaluation curve,
checkpoints) is ``_Run``, in ``_run``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from symctl.config import PPOConfig, TrainConfig
from symctl.data import TransitionBuffer
from symctl.envs import BurgersTask, PDETask, make_task
from symctl.errors import ConfigError
from symctl.rl._run import Progress, TrainResult, _diverged, _Run
from symctl.rl.checkpoint import Checkpoint
from symctl.rl.latent_filter import latent_ekf
from symctl.rl.observer import ObserverVecEnv, TrainedController, fit_observer
from symctl.rl.policy import make_ppo, persistent_projection, set_projection
from symctl.rl.wrappers import (
    FeedbackVecEnv,
    InteractionCounter,
    PhaseVecEnv,
    RescaleActions,
    phase_scale,
    residual_for,
)
from symctl.surrogate import (
    ARCHITECTURES,
    Architecture,
    LossWeights,
    Surrogate,
    load_model,
    threshold,
)
from symctl.surrogate.env import SurrogateSolver, initial_observations, surrogate_vec_env

__all__ = ["TrainResult", "make_surrogate", "train", "train_dyna", "train_model_free"]


LastThreshold = tuple[Any, int, dict[str, Any]]  # dense model, its fit count, the record


def _restored_data(
    saved: Checkpoint, config: TrainConfig, seed: int
) -> tuple[TransitionBuffer, Surrogate, list[dict[str, Any]], LastThreshold | None]:
    buffer = TransitionBuffer.load(saved.directory / "buffer.npz")
    model = load_model(saved.directory / "surrogate")
    surrogate = make_surrogate(config, seed).warm_start(model, n_fits=saved.state["n_fits"])
    last = saved.state.get("last_threshold")
    if last is not None:
        dense = load_model(saved.directory / "surrogate-dense")
        last = (dense, int(last["dense_fits"]), dict(last["record"]))
    return buffer, surrogate, list(saved.state["fits"]), last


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


def _acting(controller: TrainedController) -> Callable:
    """``act(obs, starts)`` of a controller, its ``predict`` state carried between steps."""
    state: Any = None

    def act(obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        nonlocal state
        action, state = controller.predict(obs, state, starts)
        return np.asarray(action)

    return act


def _policy_env(env: Any, task: PDETask, ppo: PPOConfig) -> RescaleActions:
    """``env`` as PPO acts on it.

    Actions in ``[-1, 1]``; residuals on the fixed feedback where the policy is residual
    (``[ppo] feedback_gain``).
    """
    residual = residual_for(task, ppo.feedback_gain)
    return RescaleActions(env if residual is None else FeedbackVecEnv(env, residual))


def _with_phase(env: VecEnv, task: PDETask, ppo: PPOConfig) -> VecEnv:
    """``env`` with the phase appended to its observations where ``[ppo] phase`` asks."""
    return PhaseVecEnv(env, phase_scale(task)) if ppo.phase else env


def _check_projection(config: TrainConfig, task: PDETask) -> None:
    if config.ppo.projection > task.n_obs:
        raise ConfigError(
            f"[ppo] projection ({config.ppo.projection}) must not exceed the observation "
            f"width of env {config.env!r} ({task.n_obs})"
        )


def _set_projection(model: PPO, buffer: TransitionBuffer, config: TrainConfig) -> None:
    """Fill the policy's projection from the persistent directions of the buffer's data."""
    directions = persistent_projection(
        buffer.observations, buffer.next_observations, config.ppo.projection, config.conserved_mean
    )
    set_projection(model, *directions)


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
    arch = Architecture(
        **{
            **asdict(arch),
            "activation": s.activation,
            "conserved_mean": config.conserved_mean,
            "state_degree": s.state_degree or arch.state_degree,
            "energy_preserving": s.energy_preserving,
        }
    )
    weights = LossWeights(s.reconstruction, s.sparsity, s.consistency, s.multistep, s.horizon)
    # the sensors' mean is the conserved field mean only where they see every grid point
    hold_mean = (
        arch.conserved_mean
        and s.fit == "output-error"
        and arch.activation == "identity"
        and _observes_every_grid_point(config)
    )
    return Surrogate(
        arch,
        weights,
        lr=s.lr,
        batch_size=s.batch_size,
        epochs=s.epochs,
        seed=seed,
        init=s.init,
        warm_start_refits=s.warm_start,
        method=s.fit,
        refit_epochs=s.refit_epochs or None,
        hold_mean=hold_mean,
    )


def _observes_every_grid_point(config: TrainConfig) -> bool:
    """Whether the config's env is Burgers with a sensor at every grid point (FO)."""
    task, _ = make_task(config.env, **config.env_overrides)
    return isinstance(task, BurgersTask) and task.full_field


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

    def surrogate_env(surrogate: Surrogate) -> VecEnv:
        """A fresh surrogate env of the (re)fitted model (and observer), as they are now."""
        env = _policy_env(
            surrogate_vec_env(
                surrogate.model_,
                task,
                pool,
                ppo.n_envs,
                observation_noise_std=noise,
            ),
            task,
            ppo,
        )
        shown: VecEnv = env if run.observer is None else ObserverVecEnv(env, run.observer)
        return _with_phase(shown, task, ppo)

    def fit_filter() -> None:
        """(Re)fit the policy's filter.

        The linear observer to the buffer (its directions: the warm-up's, never dropped), or
        the extended Kalman filter of the surrogate as it now is.
        """
        sensors = task.observation_noise_std
        if ppo.observer and ppo.observer_model == "surrogate":
            run.observer = latent_ekf(surrogate.model_, buffer, sensors)
        elif ppo.observer:
            run.observer = fit_observer(
                buffer, ppo.projection, sensors, ppo.observer_floor, config.conserved_mean
            )

    n, steps = _members(config.warmup_steps, task.episode_steps)
    warmup = run.real_env(n)
    saved = run.latest_checkpoint() if resume else None
    last: LastThreshold | None = None  # the last refit's thresholding (threshold_every_refit)
    if saved is None:
        _collect(warmup, steps, _random_actions(config, task.n_actions, rng), buffer, warmup=True)
        surrogate = make_surrogate(config, seed).fit(buffer)
        fits = [asdict(surrogate.result_)]
    else:  # the buffer and surrogate of the last completed collection
        buffer, surrogate, fits, last = _restored_data(saved, config, seed)
    fit_filter()
    env = surrogate_env(surrogate)
    model = make_ppo(ppo, env, seed)  # SB3 seeds the policy (and the env) with `seed`
    if ppo.projection and not ppo.observer and saved is None:  # (resumed: it has its own)
        _set_projection(model, buffer, config)
    if run.logger is not None:
        model.set_logger(run.logger)
    n, steps = _members(config.steps_per_collection, task.episode_steps)
    collector = run.real_env(n)
    start = 0 if saved is None else run.restore(saved, model, collector, rng)
    every_refit = config.surrogate.threshold_every_refit
    fresh_at = config.n_collections - 1 if config.surrogate.fresh_last_refit else None

    def thresholded() -> LastThreshold:
        """The dense model, its fit count and the record of thresholding it (mask frozen)."""
        dense, fits_so_far = copy.deepcopy(surrogate.model_), surrogate.n_fits_
        s = config.surrogate
        result = threshold(surrogate, buffer, s.threshold, s.threshold_rounds)
        return dense, fits_so_far, result.to_dict()

    for collection in range(start, config.n_collections):
        if collection:  # the refit moved the encoder: a fresh surrogate env
            env = surrogate_env(surrogate)
            model.set_env(env)
        env.seed(run.next_seed())  # its own stream (PPO's constructor seeded it with `seed`)
        model.learn(config.ppo_updates_per_collection * ppo.n_samples, reset_num_timesteps=False)
        _collect(collector, steps, _acting(run.controller(model)), buffer, warmup=False)
        surrogate.fit(buffer, warm=False if collection == fresh_at else None)
        fits.append(asdict(surrogate.result_))
        if every_refit:
            last = thresholded()
        fit_filter()  # after the thresholding: a surrogate filter runs the sparse model
        run.surrogate_divergences.append(_diverged(env))  # episodes PPO saw blow up
        if (collection + 1) % config.eval_every == 0:
            run.record(model, surrogate_loss=surrogate.result_.validation.get("total"))
        run.checkpoint(collection + 1, buffer, surrogate, model, fits, collector, rng, last)
    ppo_mask = None
    if every_refit:
        # the last refit was thresholded already (a run resumed from its last checkpoint reads
        # that thresholding back); PPO's last updates run on that sparse model (no real steps:
        # the budget is unchanged), so the model it trained on last is the one the equations,
        # the MPCs and the analysis use, and the final evaluation is of the policy after them
        dense, dense_fits, record = last if last is not None else thresholded()
        env = surrogate_env(surrogate)
        model.set_env(env)
        env.seed(run.next_seed())
        model.learn(config.ppo_updates_per_collection * ppo.n_samples, reset_num_timesteps=False)
        run.surrogate_divergences.append(_diverged(env))
        ppo_mask = _mask_of(env)
        run.record(model, after_final_updates=True)
    else:
        dense, dense_fits, record = thresholded()
        if ppo.observer_model == "surrogate":  # the deployed filter runs the deployed model
            fit_filter()
    return run.finish(
        model,
        surrogate=surrogate,
        dense_model=dense,
        buffer=buffer,
        fits=fits,
        threshold={**record, "dense_fits": dense_fits, "ppo_trained_on_mask": ppo_mask},
    )


def _mask_of(env: VecEnv) -> list[list[int]]:
    """The 0/1 mask of the surrogate model that the (wrapped) surrogate env steps."""
    inner: Any = env
    while not isinstance(getattr(getattr(inner, "task", None), "solver", None), SurrogateSolver):
        inner = inner.venv
    return inner.task.solver.model.mask.numpy().astype(int).tolist()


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
    model = make_ppo(ppo, _with_phase(_policy_env(env, run.task, ppo), run.task, ppo), seed)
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
            _set_projection(model, buffer, config)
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
