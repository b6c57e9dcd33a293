"""The critic that reads the surrogate's state (``[ppo] privileged_critic``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import real_warmup, reloads_the_same

from symctl.config import PRESETS, ConfigError, config_from_dict
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.rl import RescaleActions, make_ppo, train
from symctl.rl.observer import ObservedController, ObserverVecEnv, fit_observer
from symctl.rl.privileged import PrivilegedCriticPolicy, PrivilegedStateVecEnv

PRIVILEGED = {"preset": "burgers-po-k5-observed", "ppo": {"privileged_critic": True}}


def test_the_env_appends_the_true_state_also_at_episode_ends():
    task = make_task("burgers-po", episode_steps=3)[0]
    observer = fit_observer(real_warmup(task, 400), 2, task.observation_noise_std)
    base = PDEVecEnv(task, 2)
    env = PrivilegedStateVecEnv(ObserverVecEnv(RescaleActions(base), observer), 256)
    plain = ObserverVecEnv(RescaleActions(PDEVecEnv(task, 2)), observer)
    env.seed(2)
    plain.seed(2)
    obs, seen = env.reset(), plain.reset()
    assert obs.shape == (2, 2 + 256) and env.observation_space.shape == (258,)
    np.testing.assert_array_equal(obs[:, :2], seen)
    np.testing.assert_allclose(obs[:, 2:], [info["state"] for info in base.reset_infos], rtol=1e-6)
    actions = np.full((2, 8), 0.2)
    for step in range(4):
        obs, _, dones, infos = env.step(actions)
        seen, _, _, plain_infos = plain.step(actions)
        np.testing.assert_array_equal(obs[:, :2], seen)
        if step == 2:  # the terminal observation carries the terminal state, obs the new one
            terminal = infos[0]["terminal_observation"]
            np.testing.assert_array_equal(terminal[:2], plain_infos[0]["terminal_observation"])
            np.testing.assert_allclose(terminal[2:], infos[0]["state"], rtol=1e-6)
            np.testing.assert_allclose(obs[0, 2:], base.reset_infos[0]["state"], rtol=1e-6)
            assert dones.all()
        else:
            np.testing.assert_allclose(obs[:, 2:], [i["state"] for i in infos], rtol=1e-6)
    with pytest.raises(ValueError, match=r"states have shape \(256,\), not \(3,\)"):
        PrivilegedStateVecEnv(
            ObserverVecEnv(RescaleActions(PDEVecEnv(task, 2)), observer), 3
        ).reset()


def test_the_actor_does_not_read_the_state_and_the_critic_does():
    config = config_from_dict(PRIVILEGED).ppo
    task = make_task("burgers-po")[0]
    observer = fit_observer(real_warmup(task, 400), 2, task.observation_noise_std)
    env = PrivilegedStateVecEnv(ObserverVecEnv(RescaleActions(PDEVecEnv(task, 16)), observer), 4)
    model = make_ppo(config, env, seed=0)
    assert isinstance(model.policy, PrivilegedCriticPolicy) and model.policy.n_privileged == 4
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(3, 6)), dtype=torch.float32)
    other = obs.clone()
    other[:, 2:] += 5.0  # another state behind the same estimates
    with torch.no_grad():
        mean = model.policy.get_distribution(obs).distribution.mean
        np.testing.assert_array_equal(mean, model.policy.get_distribution(other).distribution.mean)
        assert not torch.allclose(
            model.policy.predict_values(obs), model.policy.predict_values(other)
        )
    hidden = config.hidden  # the actor's layer reads 2 inputs, the critic's 6
    assert model.policy.mlp_extractor.policy_net[0].weight.shape == (hidden, 2)
    assert model.policy.mlp_extractor.value_net[0].weight.shape == (hidden, 6)


def test_a_privileged_run_trains_saves_reloads_and_evaluates_the_same(tmp_path):
    result = train(config_from_dict(PRIVILEGED), seed=0, fast=True)
    assert isinstance(result.controller, ObservedController)
    assert isinstance(result.model.policy, PrivilegedCriticPolicy)
    run = reloads_the_same(result, tmp_path / "run", "burgers-po")
    assert isinstance(run.controller.policy.model.policy, PrivilegedCriticPolicy)  # reloaded


def test_the_privileged_critic_needs_the_observer():
    with pytest.raises(ConfigError, match="privileged_critic = true .* needs observer = true"):
        config_from_dict({"preset": "burgers-po-k5-projected", "ppo": {"privileged_critic": True}})
    assert not PRESETS["burgers-po-k5-observed"].ppo.privileged_critic
