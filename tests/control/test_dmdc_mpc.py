"""The DMDc + linear MPC peer: exact on a known linear system, better than zero on Burgers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from symctl.control.dmdc import (
    dmdc_observer,
    dmdc_plant,
    fit_dmdc_mpc,
    random_action_buffer,
    tune_rank,
)
from symctl.controllers import ZeroController
from symctl.data import TransitionBuffer
from symctl.envs.registration import make_task
from symctl.errors import DataError
from symctl.evaluation import CASES, evaluate, evaluation_task
from symctl.surrogate import DMDc

R, N_OBS, N_U = 3, 20, 2


@pytest.fixture(scope="module")
def known():
    """Noise-free episodes of ``x' = F x + G u`` seen through ``y = C x`` (C of rank R)."""
    rng = np.random.default_rng(0)
    f = rng.standard_normal((R, R))
    f *= 0.9 / np.max(np.abs(np.linalg.eigvals(f)))
    g, c = rng.standard_normal((R, N_U)), rng.standard_normal((N_OBS, R))
    buffer = TransitionBuffer(N_OBS, N_U)
    for _ in range(6):
        x, states = rng.standard_normal(R), []
        actions = rng.uniform(-1, 1, (20, N_U))
        for u in actions:
            states.append(x)
            x = f @ x + g @ u
        buffer.add_episode(np.array([*states, x]) @ c.T, actions)
    return SimpleNamespace(f=f, g=g, c=c, buffer=buffer)


def _toy_task(n_obs: int = N_OBS, noise: float = 0.0) -> SimpleNamespace:
    """What dmdc_plant reads of a task: bounds, weights, sensors and noise."""
    return SimpleNamespace(
        action_low=-np.ones(N_U),
        action_high=np.ones(N_U),
        q_weight=1.0,
        r_weight=0.01,
        state_shape=(n_obs,),
        n_obs=n_obs,
        n_actions=N_U,
        observation_noise_std=noise,
    )


def test_the_uncentred_predictor_reproduces_a_known_linear_system(known):
    model = DMDc.from_buffer(known.buffer, R, affine=False, centre=False)
    assert np.array_equal(model.mean, np.zeros(N_OBS)) and np.array_equal(model.c, np.zeros(R))
    # the fitted model is the true one in the POD coordinates: T F T^-1 with T = Phi^T C
    t = model.basis.T @ known.c
    assert np.allclose(model.A, t @ known.f @ np.linalg.inv(t), atol=1e-10)
    assert np.allclose(model.B, t @ known.g, atol=1e-10)
    # as a plant: the linear latent model, its CasADi step and the encoder agree with it
    plant = dmdc_plant(model, _toy_task())
    assert plant.latent.active_terms == np.count_nonzero(np.c_[model.A, model.B])
    rng = np.random.default_rng(3)
    y, u = known.buffer.observations[:5], rng.uniform(-1, 1, (5, N_U))
    z = np.stack([plant.encode(row) for row in y])
    assert np.allclose(z, model.encode(y), atol=1e-12)
    stepped = np.stack(
        [np.asarray(plant.step()(zi, ui)).ravel() for zi, ui in zip(z, u, strict=True)]
    )
    assert np.allclose(stepped, model.step(z, u), atol=1e-12)
    assert np.allclose(plant.latent.step(z, u), model.step(z, u), atol=1e-12)
    exact = model.decode(model.step(model.encode(y), known.buffer.actions[:5]))
    assert np.allclose(exact, known.buffer.next_observations[:5], atol=1e-9)


def test_a_centred_or_offset_model_is_refused_as_a_plant(known):
    with pytest.raises(ValueError, match="centre=False, affine=False"):
        dmdc_plant(DMDc.from_buffer(known.buffer, R), _toy_task())
    with pytest.raises(ValueError, match="sensor noise"):
        dmdc_observer(DMDc.from_buffer(known.buffer, R, centre=False), known.buffer, 0.0)


@pytest.fixture(scope="module")
def burgers_data():
    task, _ = make_task("burgers-fo")
    return random_action_buffer(task, steps=400, seed=0)


def test_random_action_data_are_whole_episodes_of_the_warmup_range(burgers_data):
    assert len(burgers_data) == burgers_data.n_warmup == 400
    assert np.count_nonzero(burgers_data.steps == 0) == 20  # 20 whole episodes of 20 steps
    assert -1 <= burgers_data.actions.min() < -0.9 and 0.9 < burgers_data.actions.max() <= 1
    again = random_action_buffer(make_task("burgers-fo")[0], steps=400, seed=0)
    assert np.array_equal(again.observations, burgers_data.observations)  # seeded
    other = random_action_buffer(make_task("burgers-fo")[0], steps=400, seed=1)
    assert not np.array_equal(other.observations, burgers_data.observations)


def test_the_peer_beats_zero_control_on_burgers(burgers_data):
    task = evaluation_task("burgers-fo")
    peer = fit_dmdc_mpc(task, burgers_data, rank=2)
    assert peer.observer is not None  # noisy sensors: behind its Kalman filter
    scored = evaluate(peer, "burgers-fo", "dev", task=task)
    zero = evaluate(ZeroController(task.n_actions), "burgers-fo", "dev", task=task)
    for window, (start, stop) in CASES["burgers-fo"].windows.items():
        cost = -scored.rewards[:, start:stop].mean()
        zero_cost = -zero.rewards[:, start:stop].mean()
        assert cost < 0.5 * zero_cost, (window, cost, zero_cost)  # at most half zero's cost
    assert peer.n_failures == 0


def test_bad_peer_input_is_refused(burgers_data):
    with pytest.raises(DataError, match="the task needs"):
        fit_dmdc_mpc(evaluation_task("burgers-po"), burgers_data, rank=2)
    with pytest.raises(ValueError, match="positive integers"):
        tune_rank("burgers-fo", [burgers_data], ranks=[])
    choice = tune_rank("burgers-fo", [burgers_data], ranks=[3])
    assert (choice.rank, choice.scores, choice.real_steps) == (3, {}, 0)  # nothing to choose
    with pytest.raises(ValueError, match="positive integer"):
        random_action_buffer(make_task("burgers-fo")[0], steps=0)
