"""Numerical faults: each is detected, reported and handled without a crash or a NaN.

A diverging PDE state and a diverging surrogate rollout end the episode with the divergence
penalty and are counted; a surrogate fit whose loss turns non-finite restores its best
weights and says so; data a fit cannot use are refused before fitting. (Failed MPC solves
and an equilibrium search that finds nothing are tested in ``tests/control``.)
"""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch
from helpers import KNOWN_ARCH, LinearTask, known_surrogate, known_system_buffer, linear_model
from stable_baselines3 import PPO

from symctl.data import TransitionBuffer
from symctl.envs import PDEEnv, make_env, make_task
from symctl.envs.vec import PDEVecEnv
from symctl.errors import DataError, InitialStateError
from symctl.rl import RescaleActions
from symctl.surrogate import AESINDyC, Surrogate
from symctl.surrogate.env import SurrogateTask, surrogate_env, surrogate_vec_env

# ---- a diverging PDE state -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("preset", "state", "action"),
    [
        ("burgers-fo", 9e3 * np.sin(np.linspace(0, 2 * np.pi, 256)), np.full(8, 10.0)),
        ("ns", [99.0, -99.0, 0.0], np.array([5.0])),
    ],
)
def test_a_diverging_pde_state_ends_the_episode_with_the_penalty(preset, state, action):
    env = make_env(preset, **({"sensor_noise_std": 0.0} if preset != "ns" else {}))
    _, info = env.reset(seed=0, options={"initial_state": state})
    task, rewards = env.task, []
    for _ in range(task.episode_steps):
        before = env.state
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        if terminated:
            break
    assert terminated and info["diverged"] and not truncated
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    np.testing.assert_array_equal(info["state"], before)  # the last finite state is kept
    t = len(rewards) - 1  # the step index of the diverged step
    cost_before = float(task.reward(before[None], action[None], np.array([t]))[0])
    # every remaining step, this one included, charged at least at the last finite cost
    assert reward <= (task.episode_steps - t) * min(cost_before, *rewards[:-1], 0.0)
    assert env.n_diverged == 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step(action)


def test_vector_envs_count_divergences_and_keep_the_other_members():
    task, _ = make_task("burgers-fo", sensor_noise_std=0.0)
    venv = PDEVecEnv(task, 3)
    steep = 9e3 * np.sin(np.linspace(0, 2 * np.pi, 256))  # a shock forms and the solver blows up
    venv.set_options([{"initial_state": steep}, {}, {"initial_state": np.zeros(256)}])
    venv.reset()
    obs, rewards, dones, infos = venv.step(np.full((3, 8), 10.0))
    assert dones.tolist() == [True, False, False] and infos[0]["diverged"]
    assert not infos[0]["TimeLimit.truncated"]
    assert np.all(np.isfinite(infos[0]["terminal_observation"]))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
    assert venv.n_diverged == 1 and RescaleActions(venv).n_diverged == 1  # through wrappers


# ---- a diverging surrogate rollout -----------------------------------------------------------


def _linear_task(episode_steps: int = 20) -> LinearTask:
    """x' = 0.9 x + u, fully observed, quadratic cost (a stand-in for a real task)."""
    return LinearTask(0.9 * np.eye(2), np.ones((2, 1)), 1.0, episode_steps)


def _model(gain: float, decoder_scale: float = 1.0) -> AESINDyC:
    """Identity autoencoders and the latent map z' = gain z + u (Xi's linear terms)."""
    return linear_model(gain * np.eye(2), np.ones((2, 1)), decoder_scale)


_POOL = np.array([[0.5, -0.5], [1.0, 0.2], [-0.8, 0.9]])


@pytest.mark.parametrize(
    ("gain", "decoder_scale", "bound_factor", "why"),
    [
        (50.0, 1.0, 10.0, "leaves the bound"),
        (1e30, 1.0, 1e30, "overflows float32 to inf"),
        (1.5, 3.0, 10.0, "decodes beyond the observation bound inside the latent bound"),
        (1.5, 1e37, 1e39, "decodes to inf (float32) inside both bounds"),
    ],
)
def test_a_diverging_surrogate_rollout_ends_the_episode_without_nan(
    gain, decoder_scale, bound_factor, why
):
    model = _model(gain, decoder_scale)
    venv = surrogate_vec_env(model, _linear_task(), _POOL, num_envs=3, bound_factor=bound_factor)
    venv.seed(0)
    obs = venv.reset()
    ended = np.zeros(3, dtype=bool)
    for _ in range(20):
        obs, rewards, dones, infos = venv.step(np.full((3, 1), 1.0))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards)), why
        for i in np.flatnonzero(dones):
            assert infos[i]["diverged"] and not infos[i]["TimeLimit.truncated"], why
            assert np.all(np.isfinite(infos[i]["terminal_observation"]))
        ended |= dones
        if ended.all():
            break
    assert ended.all() and venv.n_diverged >= 3, why


def test_ppo_trains_on_a_diverging_surrogate_and_the_divergences_are_counted():
    venv = surrogate_vec_env(_model(1e30), _linear_task(), _POOL, num_envs=4)
    env = RescaleActions(venv)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(64)
    assert env.n_diverged >= 4
    params = torch.cat([p.detach().flatten() for p in model.policy.parameters()])
    assert torch.isfinite(params).all()


def test_a_broken_surrogate_is_refused_before_an_episode():
    broken = _model(1.0)
    with torch.no_grad():
        broken.state_ae.encoder[0].weight.fill_(np.nan)
    with pytest.raises(InitialStateError, match="non-finite latent states"):
        SurrogateTask(broken, _linear_task(), _POOL)
    overflowing = _model(1.0, decoder_scale=1e38)  # decodes |z| >= 3.4 to inf
    with pytest.raises(InitialStateError, match="decodes"):
        SurrogateTask(overflowing, _linear_task(), _POOL * 10)
    env = surrogate_env(_model(1.0), _linear_task(), _POOL, bound_factor=2.0)
    with pytest.raises(InitialStateError, match="beyond the surrogate's bound"):
        env.reset(options={"initial_state": [5.0, 0.0]})
    with pytest.raises(ValueError, match="bound_factor"):
        SurrogateTask(_model(1.0), _linear_task(), _POOL, bound_factor=0.0)


# ---- a surrogate fit whose loss becomes non-finite ------------------------------------------


def _surrogate(**kwargs) -> Surrogate:
    return known_surrogate(**({"epochs": 4} | kwargs))


@pytest.fixture(scope="module")
def data() -> TransitionBuffer:
    return known_system_buffer(12, seed=0)


def _finite_weights(surrogate: Surrogate) -> bool:
    return all(torch.isfinite(v).all() for v in surrogate.model_.state_dict().values())


def _assert_reported(surrogate: Surrogate) -> None:
    result = surrogate.result_
    assert result.diverged and result.diverged_epoch is not None
    assert _finite_weights(surrogate)
    assert np.isfinite(result.one_step_error)
    assert result.rollout_error is None or not np.isnan(result.rollout_error)  # inf: blew up
    json.dumps(asdict(result))
    prediction = surrogate.predict(np.zeros((2, 64)), np.zeros((2, 2)))
    assert np.all(np.isfinite(prediction))


def test_a_huge_learning_rate_restores_the_starting_weights(data, caplog):
    s = _surrogate(lr=1e3).fit(data)
    _assert_reported(s)
    assert s.result_.best_epoch == -1 and s.result_.diverged_epoch == 0
    assert s.result_.validation == {} and "non-finite" in caplog.text
    with torch.random.fork_rng():
        torch.manual_seed(0)
        initial = AESINDyC(KNOWN_ARCH)
    assert torch.equal(s.model_.xi, initial.xi)  # the seeded initial weights, untouched


def test_a_refit_that_diverges_keeps_the_weights_it_started_from(data):
    s = _surrogate().fit(data)
    assert not s.result_.diverged and s.result_.diverged_epoch is None
    before = {k: v.clone() for k, v in s.model_.state_dict().items()}
    s.lr = 1e4
    s.fit(data)
    _assert_reported(s)
    after = s.model_.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_a_loss_that_turns_non_finite_mid_fit_restores_the_best_epoch(data):
    def corrupt(entry):  # an optimiser step that blows the weights up after epoch 2
        if entry["epoch"] == 2:
            with torch.no_grad():
                s.model_.xi.mul_(1e38).mul_(1e38)

    s = _surrogate(epochs=6)
    s.fit(data, callback=corrupt)
    _assert_reported(s)
    result = s.result_
    assert result.diverged_epoch == 3 and 0 <= result.best_epoch <= 2 and result.epochs == 4
    assert result.validation == s.history_[result.best_epoch]["validation"]


def _scaled(buffer: TransitionBuffer, factor: float) -> TransitionBuffer:
    out = TransitionBuffer(buffer.n_obs, buffer.n_actions, capacity=len(buffer))
    for e in np.unique(buffer.episode_ids):
        rows = np.flatnonzero(buffer.episode_ids == e)
        obs = np.vstack([buffer.observations[rows], buffer.next_observations[rows[-1:]]])
        out.add_episode(factor * obs, buffer.actions[rows])
    return out


def test_a_refit_on_data_of_a_huge_scale_is_reported_not_propagated(data):
    s = _surrogate().fit(data)
    before = s.model_.xi.clone()
    s.fit(_scaled(data, 1e25))  # squares overflow float32: the loss is inf
    _assert_reported(s)
    assert torch.equal(s.model_.xi, before)


# ---- data a fit cannot use -------------------------------------------------------------------


def test_empty_or_unusable_data_are_refused_before_fitting(data):
    with pytest.raises(DataError, match="buffer holds 0"):
        _surrogate().fit(TransitionBuffer(64, 2))
    with pytest.raises(DataError, match="width 8"):
        _surrogate().fit(TransitionBuffer(8, 2))
    with pytest.raises(DataError, match="not finite in float32"):
        _surrogate().fit(_scaled(data, 1e39))  # finite in float64, inf in float32

    class _Corrupt(TransitionBuffer):  # a buffer whose data went bad after they were added
        @property
        def next_observations(self):
            bad = super().next_observations.copy()
            bad[3, 5] = np.nan
            return bad

    corrupt = _Corrupt(64, 2)
    for e in np.unique(data.episode_ids)[:3]:
        rows = np.flatnonzero(data.episode_ids == e)
        corrupt.add_episode(
            np.vstack([data.observations[rows], data.next_observations[rows[-1:]]]),
            data.actions[rows],
        )
    with pytest.raises(DataError, match=r"next_observations are not finite .*\[3, 5\]"):
        _surrogate().fit(corrupt)
    s = _surrogate(epochs=1).fit(data)
    with pytest.raises(ValueError, match="finite"):
        s.predict(np.full((1, 64), np.nan), np.zeros((1, 2)))


def test_an_env_built_on_the_surrogate_of_a_diverged_fit_runs(data):
    s = _surrogate(lr=1e3).fit(data)
    assert s.result_.diverged
    task = _known_task()
    env = PDEEnv(SurrogateTask(s.model_, task, data.observations[:8]))
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(np.ones(2))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)


def _known_task() -> LinearTask:
    """The widths of the known system (64 observations, 2 actions) for a surrogate env."""
    task = LinearTask(0.9 * np.eye(64), np.ones((64, 2)), 1.0, episode_steps=5)
    task.action_low, task.action_high = -np.ones(2), np.ones(2)
    return task
