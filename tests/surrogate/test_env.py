"""The surrogate env: the real task's MDP on the latent model."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from helpers import LinearTask, linear_model

from symctl.envs import PDEEnv, make_task
from symctl.envs.vec import PDEVecEnv
from symctl.rl.wrappers import PhaseVecEnv
from symctl.surrogate import AESINDyC
from symctl.surrogate.env import (
    SurrogateTask,
    initial_observations,
    surrogate_env,
    surrogate_vec_env,
)

A = np.array([[0.9, 0.1, 0.0], [-0.1, 0.8, 0.1], [0.0, 0.2, 0.7]])
B = np.array([[1.0], [0.0], [0.5]])


def linear_task(episode_steps=10) -> LinearTask:
    return LinearTask(A, B, 2.0, episode_steps)


def perfect_model() -> AESINDyC:
    """Identity autoencoders and the latent map z' = A z + B u: the linear system exactly."""
    return linear_model(A, B)


def test_a_perfect_model_earns_the_real_rewards():
    task = linear_task()
    real = PDEEnv(task)
    pool = np.random.default_rng(0).uniform(-1, 1, (8, 3))
    surrogate = surrogate_env(perfect_model(), task, pool)
    x0 = np.array([0.5, -0.3, 0.8])
    real.reset(seed=0, options={"initial_state": x0})
    surrogate.reset(seed=0, options={"initial_state": x0})  # the latent state is x itself
    actions = np.random.default_rng(1).uniform(-2, 2, (10, 1))
    for a in actions:
        o1, r1, term1, trunc1, _ = real.step(a)
        o2, r2, term2, trunc2, _ = surrogate.step(a)
        np.testing.assert_allclose(o2, o1, rtol=1e-5, atol=1e-6)
        assert r2 == pytest.approx(r1, rel=1e-5)
        assert (term1, trunc1) == (term2, trunc2)
    assert trunc2  # the same episode length


def test_the_surrogate_adds_the_sensor_noise_it_is_given_and_not_to_the_reward():
    task = linear_task(episode_steps=2000)
    pool = np.random.default_rng(0).uniform(-1, 1, (8, 3))
    x0 = np.array([0.5, -0.3, 0.8])
    envs = [surrogate_env(perfect_model(), task, pool, observation_noise_std=s) for s in (0, 0.3)]
    for env in envs:
        env.reset(seed=0, options={"initial_state": x0})
    errors = []
    for a in np.random.default_rng(1).uniform(-2, 2, (2000, 1)):
        (clean, r_clean, *_), (noisy, r_noisy, *_) = (env.step(a) for env in envs)
        assert r_noisy == r_clean  # the same latent state and the same reward
        errors.append(noisy - clean)
    errors = np.array(errors)
    assert np.abs(errors.mean(0)).max() < 0.03 and np.abs(errors.std(0) - 0.3).max() < 0.02
    burgers = make_task("burgers-fo")[0]
    clean = initial_observations(burgers, 4, seed=0, noisy=False)
    noisy = initial_observations(burgers, 4, seed=0)
    assert np.all(np.abs(clean) <= 1) and 0.45 < (noisy - clean).std() < 0.55  # same states
    with pytest.raises(ValueError, match="observation_noise_std"):
        SurrogateTask(perfect_model(), task, pool, observation_noise_std=-1.0)


def test_spaces_and_episode_length_are_the_real_envs(burgers_po_model):
    model, task = burgers_po_model
    pool = initial_observations(task, 16, seed=0)
    np.testing.assert_array_equal(pool, initial_observations(task, 16, seed=0))
    first, _ = PDEEnv(task).reset(seed=3)
    np.testing.assert_array_equal(pool[3], first)  # member i is the env seeded seed + i
    venv = surrogate_vec_env(model, task, pool, num_envs=8)
    real = PDEVecEnv(task, 8)
    assert venv.observation_space == real.observation_space
    assert venv.action_space == real.action_space
    obs = venv.reset()
    assert obs.shape == (8, 48)
    for k in range(task.episode_steps):
        obs, rewards, dones, infos = venv.step(np.zeros((8, 8)))
        assert np.all(np.isfinite(rewards)) and dones.all() == (k == task.episode_steps - 1)
    longer = surrogate_vec_env(model, task, pool, num_envs=2, episode_steps=3 * task.episode_steps)
    longer.reset()
    ends = [longer.step(np.zeros((2, 8)))[2].all() for _ in range(3 * task.episode_steps)]
    assert ends == [False] * (3 * task.episode_steps - 1) + [True]
    for bad in (0, True):
        with pytest.raises(ValueError, match="episode_steps must be a positive integer"):
            SurrogateTask(model, task, pool, episode_steps=bad)


def test_the_phase_counts_the_surrogates_own_steps_on_the_real_scale():
    task = linear_task(episode_steps=8)
    task.phase_steps = 8  # a time-varying stand-in: the policy's phase over 8 steps
    pool = np.random.default_rng(0).uniform(-1, 1, (8, 3))
    plain, env = (surrogate_vec_env(perfect_model(), task, pool, 2, episode_steps=3) for _ in "ab")
    timed = PhaseVecEnv(env, task.phase_steps)  # as the Dyna loop wraps PPO's env
    plain.seed(4)
    timed.seed(4)
    obs, seen = plain.reset(), timed.reset()
    np.testing.assert_array_equal(seen, np.c_[obs, np.zeros(2)])
    for t in range(1, 8):  # episodes of 3 surrogate steps, the phase on the real task's scale
        action = np.full((2, 1), 0.1 * t)
        obs, _, dones, infos = plain.step(action)
        seen, _, _, infos_too = timed.step(action)
        assert dones.all() == (t % 3 == 0)
        np.testing.assert_array_equal(seen, np.c_[obs, np.full(2, (t % 3) / 8)])
        for info, mine in zip(infos, infos_too, strict=True):
            if "terminal_observation" in info:
                np.testing.assert_array_equal(
                    mine["terminal_observation"], np.r_[info["terminal_observation"], 3 / 8]
                )
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="steps must be a positive integer"):
            PhaseVecEnv(plain, bad)


def test_check_env_passes(burgers_po_model):
    model, task = burgers_po_model
    pool = np.random.default_rng(0).uniform(-1, 1, (4, task.n_obs))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space")
        warnings.filterwarnings("ignore", message=".*A Box observation space (minimum|maximum)")
        check_env(surrogate_env(model, task, pool), skip_render_check=True)


def test_a_prediction_that_leaves_the_bound_ends_the_episode():
    model = perfect_model()
    with torch.no_grad():
        model.xi[:3] *= 50.0  # a violently unstable latent map
    task = linear_task()
    env = surrogate_env(model, task, np.ones((1, 3)), bound_factor=10.0)
    env.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1))
        if terminated:
            break
    assert terminated and info["diverged"] and not truncated
    assert np.isfinite(reward) and np.all(np.isfinite(obs))


def test_mismatched_models_and_pools_are_rejected():
    task = linear_task()
    with pytest.raises(ValueError, match="maps 3 observations"):
        SurrogateTask(perfect_model(), make_task("burgers-po")[0], np.zeros((1, 48)))
    with pytest.raises(ValueError, match="shape"):
        SurrogateTask(perfect_model(), task, np.zeros((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        SurrogateTask(perfect_model(), task, np.full((2, 3), np.nan))


@pytest.fixture(scope="module")
def burgers_po_model():
    """An untrained model of the paper's Burgers PO sizes and its real task."""
    torch.manual_seed(0)
    task, _ = make_task("burgers-po")
    return AESINDyC("burgers-po"), task
