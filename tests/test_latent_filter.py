"""The extended Kalman filter on the surrogate's own latent model (``symctl.rl.latent_filter``)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from helpers import real_warmup

from symctl.envs import make_task
from symctl.errors import DivergenceError, UnknownNameError
from symctl.rl.latent_filter import LatentEKF, latent_ekf
from symctl.surrogate import Architecture, Surrogate


@pytest.fixture(scope="module")
def fitted():
    """Linear and energy-preserving quadratic models of 3 latent states fitted to Burgers."""
    task, _ = make_task("burgers-po", nu=0.01)
    buffer = real_warmup(task, 200)
    models = {}
    for degree in (1, 2):
        arch = Architecture(
            task.n_obs, task.n_actions, 3, 2, 3, 2, "identity", degree, 1,
            conserved_mean=True, energy_preserving=degree == 2,
        )  # fmt: skip
        surrogate = Surrogate(arch, init="instrumental", method="output-error", epochs=100, lr=1e-2)
        models[degree] = surrogate.fit(buffer).model_
    return task, buffer, models


def _simulate(model, task, n=8, steps=30, seed=0):
    """The model's own trajectories decoded, with the task's sensor noise, and the truth."""
    rng = np.random.default_rng(seed)
    m = copy.deepcopy(model).double()
    z = torch.as_tensor(rng.normal(0, 0.3, (n, m.architecture.n_latent_state)))
    states, actions = [z], []
    with torch.no_grad():
        for _ in range(steps):
            u = torch.as_tensor(rng.uniform(-1, 1, (n, task.n_actions)))
            z = m.latent_step(z, m.encode_control(u))
            states.append(z)
            actions.append(u)
        clean = torch.stack([m.decode(s) for s in states], 1).numpy()
    noisy = clean + task.observation_noise_std * rng.standard_normal(clean.shape)
    return torch.stack(states, 1).numpy(), clean, noisy, torch.stack(actions, 1).numpy()


def test_the_latent_map_and_its_jacobian_are_the_model_s(fitted):
    task, buffer, models = fitted
    model = models[2]
    ekf = latent_ekf(model, buffer, task.observation_noise_std)
    rng = np.random.default_rng(1)
    z, u = rng.normal(size=(5, 3)), rng.uniform(-1, 1, (5, task.n_actions))
    m = copy.deepcopy(model).double()
    zt, ut = torch.as_tensor(z), torch.as_tensor(u)
    with torch.no_grad():
        expected = m.latent_step(zt, m.encode_control(ut)).numpy()
    nxt, jacobian = ekf.step(z, u)
    assert np.allclose(nxt, expected, rtol=1e-12, atol=1e-12)
    for b in range(5):  # autograd's Jacobian of the model itself
        exact = torch.autograd.functional.jacobian(
            lambda v, b=b: m.latent_step(v[None], m.encode_control(ut[b : b + 1]))[0], zt[b]
        )
        assert np.allclose(jacobian[b], exact.numpy(), rtol=1e-10, atol=1e-12)
    assert np.abs(ekf.coefficients[(ekf.exponents[:, :3].sum(1) == 2)]).max() > 0  # nonlinear
    assert model.xi.dtype == torch.float32  # the model is left as it was


def test_on_a_linear_model_it_is_the_textbook_kalman_filter(fitted):
    """Every step against the n_obs-dimensional textbook recursion K = P H'(H P H' + R)^-1."""
    task, buffer, models = fitted
    ekf = latent_ekf(models[1], buffer, task.observation_noise_std)
    _, _, noisy, actions = _simulate(models[1], task, n=3, steps=10)
    h, offset, r = ekf.decoder, ekf.decoder_offset, np.diag(ekf.noise_var)
    a = ekf.step(np.zeros((1, 3)), np.zeros((1, task.n_actions)))[1][0]
    z, p = np.tile(ekf.z0, (3, 1)), np.tile(ekf.p0, (3, 1, 1))
    state = None
    for t in range(noisy.shape[1]):
        if t:  # predict with the model
            z = ekf.step(z, actions[:, t - 1])[0]
            p = a @ p @ a.T + ekf.q
            state = ekf.advance(state, actions[:, t - 1], noisy[:, t])
        else:
            state = ekf.start(noisy[:, 0])
        for b in range(3):
            gain = p[b] @ h.T @ np.linalg.inv(h @ p[b] @ h.T + r)
            z[b] = z[b] + gain @ (noisy[b, t] - h @ z[b] - offset)
            p[b] = (np.eye(3) - gain @ h) @ p[b]
        assert np.allclose(state[0], z, rtol=1e-8, atol=1e-10)
        assert np.allclose(state[1], p, rtol=1e-8, atol=1e-12)


def test_it_averages_the_sensor_noise_on_the_model_s_own_trajectories(fitted):
    """On data the model generates, the filtered state is far closer than one reading."""
    task, buffer, models = fitted
    for model in models.values():
        ekf = latent_ekf(model, buffer, task.observation_noise_std, process_noise=0.0)
        truth, _, noisy, actions = _simulate(model, task, n=16, steps=30, seed=2)
        state = ekf.start(noisy[:, 0])
        filtered = [state[0]]
        for t in range(1, noisy.shape[1]):
            state = ekf.advance(state, actions[:, t - 1], noisy[:, t])
            filtered.append(state[0])
        late = slice(10, None)
        error = np.mean((np.stack(filtered, 1) - truth)[:, late] ** 2)
        reading = ekf.measure(noisy[:, late].reshape(-1, task.n_obs))
        single = np.mean((reading - truth[:, late].reshape(-1, 3)) ** 2)
        assert error < 0.2 * single, (error, single)


def test_it_is_saved_and_loaded_without_pickle_and_refuses_what_it_is_not(fitted, tmp_path):
    task, buffer, models = fitted
    ekf = latent_ekf(models[2], buffer, task.observation_noise_std)
    ekf.save(tmp_path / "filter.npz")
    loaded = LatentEKF.load(tmp_path / "filter.npz")
    _, _, noisy, actions = _simulate(models[2], task, n=2, steps=3)
    one, two = ekf.start(noisy[:, 0]), loaded.start(noisy[:, 0])
    assert all(np.array_equal(x, y) for x, y in zip(one, two, strict=True))
    other = tmp_path / "other.npz"
    np.savez(other, kind=np.asarray("something else"), z0=np.zeros(3))
    with pytest.raises(ValueError, match="not a latent filter: it lacks"):
        LatentEKF.load(other)
    with np.load(tmp_path / "filter.npz") as data:  # every array, another kind
        np.savez(other, **{**{k: data[k] for k in data.files}, "kind": np.asarray("linear")})
    with pytest.raises(ValueError, match="its kind is not 'latent-ekf'"):
        LatentEKF.load(other)
    (tmp_path / "objects.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a latent filter"):
        LatentEKF.load(tmp_path / "objects.npz")


def test_bad_models_inputs_and_divergence_are_reported(fitted):
    task, buffer, models = fitted
    sigmoid = Architecture(task.n_obs, task.n_actions, 2, 2, 4, 4, "sigmoid", 1, 1)
    with pytest.raises(ValueError, match="identity"):
        latent_ekf(Surrogate(sigmoid, epochs=1).fit(buffer).model_, buffer, 0.5)
    with pytest.raises(ValueError, match="noise_std must be > 0"):
        latent_ekf(models[1], buffer, 0.0)
    ekf = latent_ekf(models[2], buffer, task.observation_noise_std)
    state = ekf.start(buffer.observations[:2])
    with pytest.raises(ValueError, match="actions of shape"):
        ekf.advance(state, np.zeros((2, 1)), buffer.observations[:2])
    with pytest.raises(ValueError, match="non-finite"):
        ekf.advance(state, np.zeros((2, task.n_actions)), np.full((2, task.n_obs), np.nan))
    arrays = {f.name: getattr(ekf, f.name) for f in dataclasses.fields(ekf)}
    blown = LatentEKF(**{**arrays, "coefficients": ekf.coefficients * 1e300})
    with pytest.raises(DivergenceError, match="not finite"):
        blown.advance(
            (state[0] + 10.0, state[1]), np.ones((2, task.n_actions)), buffer.observations[:2]
        )


def test_a_run_filtered_by_its_own_surrogate_trains_saves_reloads_and_is_analysed(tmp_path):
    """``[ppo] observer_model = "surrogate"``: one model for PPO's env, the filter and the MPCs."""
    from dataclasses import replace

    from helpers import reloads_the_same

    from symctl.config import PRESETS
    from symctl.pipeline.control import analyze_run, run_plant
    from symctl.pipeline.equations import export_equations
    from symctl.rl import train
    from symctl.rl.observer import ObservedController
    from symctl.runs import load_surrogate

    base = PRESETS["burgers-po-nu001-k5"]
    ppo = replace(base.ppo, projection=0, observer_model="surrogate")
    surrogate = replace(base.surrogate, state_degree=2, energy_preserving=True)
    config = replace(base, ppo=ppo, surrogate=surrogate)
    result = train(config, seed=0, fast=True)
    assert isinstance(result.observer, LatentEKF)
    deployed = result.surrogate.model_
    assert np.array_equal(
        result.observer.coefficients, deployed.coefficients.detach().double().numpy()
    )
    run = reloads_the_same(result, tmp_path / "run", "burgers-po-nu001")
    assert isinstance(run.controller, ObservedController)
    assert isinstance(run.controller.observer, LatentEKF)
    saved = load_surrogate(tmp_path / "run").coefficients.detach().double().numpy()
    assert np.array_equal(run.controller.observer.coefficients, saved)
    export_equations(tmp_path / "run")
    loop = analyze_run(tmp_path / "run", n_starts=4)["ppo_closed_loop"]
    assert loop["with_observer"] and np.shape(loop["jacobian"]) == (8, 8)  # 4 latent, 4 filter
    # the latent controllers act on the filter's estimate itself, not on its re-encoding
    rp = run_plant(tmp_path / "run")
    z = rp.observer.z0 + np.random.default_rng(0).normal(0, 0.5, 4)
    np.testing.assert_allclose(rp.plant.encode(rp.observer.reconstruct(z[None])[0]), z, atol=1e-9)


def test_the_surrogate_filter_s_config_is_checked():
    from dataclasses import replace

    from symctl.config import PRESETS, ConfigError

    base = PRESETS["burgers-po-nu001-k5"]
    with pytest.raises(ConfigError, match="projection = 0"):
        replace(base.ppo, observer_model="surrogate")  # the preset's projection is 4
    with pytest.raises(UnknownNameError, match="observer_model 'kalman'; known: linear"):
        replace(base.ppo, observer_model="kalman")
    ppo = replace(base.ppo, projection=0, observer_model="surrogate")
    with pytest.raises(ConfigError, match='activation = "identity"'):
        replace(base, ppo=ppo, surrogate=replace(base.surrogate, activation="tanh"))
