"""The predictive initialisation (``Surrogate(init="predictive")``) on noisy data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from symctl.data import TransitionBuffer
from symctl.errors import UnknownNameError
from symctl.surrogate import Architecture, Autoencoder, LossWeights, Surrogate
from symctl.surrogate.init import (
    init_linear,
    instrumental_fit,
    persistent_directions,
)

N_OBS, N_U = 256, 8
ARCH = Architecture(N_OBS, N_U, 2, 2, hidden_state=8, hidden_control=4)


def noisy_mean_buffer(n_episodes: int = 10, steps: int = 20, seed: int = 0) -> TransitionBuffer:
    """A conserved field mean moved by the mean action, observed with noise 0.5 per sensor.

    As on Burgers with nu = 1: a white initial state, then only the mean survives; it moves
    by 0.05 per unit of mean action. The signal is about 1% of the observations' variance.
    """
    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(N_OBS, N_U, capacity=10_000)
    for _ in range(n_episodes):
        field = rng.uniform(-1, 1, N_OBS)
        actions = rng.uniform(-1, 1, (steps, N_U))
        states = [field]
        for a in actions:
            states.append(np.full(N_OBS, states[-1].mean() + 0.05 * a.mean()))
        buffer.add_episode(
            np.array(states) + 0.5 * rng.standard_normal((steps + 1, N_OBS)), actions
        )
    return buffer


def test_the_linear_initialisation_is_the_projection_onto_the_directions():
    torch.manual_seed(0)
    ae = Autoencoder(16, 6, 2)
    v = np.linalg.qr(np.random.default_rng(0).standard_normal((16, 2)))[0].T
    init_linear(ae, v)
    x = 0.1 * torch.randn(50, 16)
    z = ae.encode(x)
    assert torch.allclose(z, x @ torch.as_tensor(v, dtype=torch.float32).T, atol=5e-3)
    projection = torch.as_tensor(v.T @ v, dtype=torch.float32)
    assert torch.allclose(ae(x), x @ projection, atol=5e-3)


def test_the_persistent_directions_find_the_mean_where_pca_finds_noise():
    buffer = noisy_mean_buffer()
    x, xn = buffer.observations, buffer.next_observations
    mean_mode = np.ones(N_OBS) / np.sqrt(N_OBS)
    top_pc = np.linalg.svd(x - x.mean(0), full_matrices=False)[2][0]
    assert abs(persistent_directions(x, xn, 1)[0] @ mean_mode) > 0.6
    assert abs(top_pc @ mean_mode) < 0.4


def test_the_instrumental_fit_is_not_biased_by_sensor_noise():
    # a random walk s(t+1) = s(t) + 0.3 u(t) seen through noise of its own size
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, 20_001)
    s = np.concatenate([[0.0], np.cumsum(0.3 * u[:-1])])
    s -= np.convolve(s, np.ones(50) / 50, mode="same")  # keep its variance bounded
    z = s + s.std() * rng.standard_normal(len(s))
    regressors, targets = np.c_[z[1:-1], u[1:-1]], z[2:, None]
    least_squares = instrumental_fit(regressors, targets, regressors)[0, 0]
    instrumental = instrumental_fit(regressors, targets, np.c_[z[:-2], u[:-2], u[1:-1]])[0, 0]
    assert least_squares < 0.7  # attenuated towards 0 (errors in variables)
    assert abs(instrumental - 1.0) < 0.1


def test_the_predictive_initialisation_sees_the_actuators_and_survives_thresholding():
    from symctl.surrogate import threshold

    buffer = noisy_mean_buffer(40)
    x = buffer.observations[buffer.steps > 0][:100]
    ones, zeros = np.ones((len(x), N_U)), np.zeros((len(x), N_U))
    response = {}
    for init in ("random", "predictive"):
        surrogate = Surrogate(ARCH, LossWeights(sparsity=1e-2), epochs=20, seed=0, init=init)
        surrogate.fit(buffer)
        response[init] = (surrogate.predict(x, ones) - surrogate.predict(x, zeros)).mean()
    assert abs(response["random"]) < 0.005  # blind to the actuators
    assert 0.02 < response["predictive"] < 0.08  # the real response is 0.05
    threshold(surrogate, buffer, 0.15, rounds=2)
    control_rows = np.asarray(surrogate.model_.library.exponents)[:, 2:].sum(1) == 1
    assert surrogate.model_.mask.numpy()[control_rows].any()  # a control term is kept


def test_an_unknown_initialisation_is_refused():
    with pytest.raises(UnknownNameError):
        Surrogate(ARCH, init="pca")


def test_the_instrumental_initialisation_keeps_the_conserved_mean():
    buffer = noisy_mean_buffer(40)
    ratio = {}
    for init in ("predictive", "instrumental"):
        model = Surrogate(ARCH, LossWeights(sparsity=1e-2), epochs=1, seed=0, init=init)
        model = model.fit(buffer).model_
        x = torch.stack([torch.zeros(N_OBS), torch.full((N_OBS,), 0.1)])
        with torch.no_grad():
            z = model.encode(x)
            z_next = model.latent_step(z, model.encode_control(torch.zeros(2, N_U)))
        ratio[init] = float((z_next[1] - z_next[0]).norm() / (z[1] - z[0]).norm())
    assert abs(ratio["instrumental"] - 1) < 0.15  # the mean is conserved
    assert ratio["predictive"] < ratio["instrumental"]  # least squares: attenuated


def test_without_gradient_steps_each_refit_re_estimates_the_model_on_the_whole_buffer():
    from symctl.surrogate import threshold

    def surrogate() -> Surrogate:
        return Surrogate(ARCH, epochs=0, seed=0, init="instrumental", warm_start_refits=False)

    small, grown = noisy_mean_buffer(10), noisy_mean_buffer(20)  # the same first 10 episodes
    s = surrogate().fit(small)
    assert s.result_.epochs == 0 and np.isfinite(s.result_.validation["total"])
    first = s.model_.xi.detach().clone()
    s.fit(grown)
    refit = s.model_.xi.detach()
    assert not torch.equal(refit, first)  # re-estimated on more data ...
    assert torch.equal(refit, surrogate().fit(grown).model_.xi.detach())  # ... from scratch
    result = threshold(s, grown, 0.15, rounds=2)  # the threshold's refits keep the mask
    assert not result.mask.all()
    assert np.all(s.model_.coefficients.detach().numpy()[~result.mask] == 0)
    with pytest.raises(ValueError, match="data-driven init"):
        Surrogate(ARCH, epochs=0, warm_start_refits=False)
    with pytest.raises(ValueError, match="never changes the model"):
        Surrogate(ARCH, epochs=0, init="instrumental")


def closed_loop_buffer(n_warmup: int, n_policy: int, gain: float = 10.0) -> TransitionBuffer:
    """``n_warmup`` random-action episodes, then ``n_policy`` of ``u = -gain (noisy mean)``."""
    rng = np.random.default_rng(2)
    random_episodes = noisy_mean_buffer(n_warmup, seed=2)
    buffer = TransitionBuffer(N_OBS, N_U, capacity=10_000)
    for start in range(0, len(random_episodes), 20):
        rows = slice(start, start + 20)
        obs = random_episodes.observations[rows]
        last = random_episodes.next_observations[rows][-1:]
        buffer.add_episode(np.r_[obs, last], random_episodes.actions[rows], warmup=True)
    for _ in range(n_policy):
        mean, observations, actions = rng.uniform(-1, 1, N_OBS).mean(), [], []
        for _ in range(20):
            observations.append(mean + 0.5 * rng.standard_normal(N_OBS))
            actions.append(np.full(N_U, -gain * observations[-1].mean()))
            mean += 0.05 * actions[-1].mean()
        observations.append(mean + 0.5 * rng.standard_normal(N_OBS))
        buffer.add_episode(np.array(observations), np.array(actions))
    return buffer


def test_the_instrumental_initialisation_holds_on_closed_loop_data():
    # on a policy's data the action depends on the noisy observation: it is no instrument
    buffer = closed_loop_buffer(40, 60)
    kept, response = {}, {}
    for init in ("predictive", "instrumental"):
        model = Surrogate(ARCH, epochs=0, seed=0, init=init, warm_start_refits=False)
        model = model.fit(buffer).model_
        x = torch.stack([torch.zeros(N_OBS), torch.full((N_OBS,), 0.1)])
        with torch.no_grad():
            z = model.encode(x)
            u = model.encode_control(torch.stack([torch.zeros(N_U), torch.ones(N_U)]))
            z_next = model.latent_step(z, u[:1].expand(2, -1))
            moved = model.latent_step(z[:1], u[1:]) - model.latent_step(z[:1], u[:1])
            response[init] = float(model.decode(z[:1] + moved).mean() - model.decode(z[:1]).mean())
        kept[init] = float((z_next[1] - z_next[0]).norm() / (z[1] - z[0]).norm())
    assert abs(kept["instrumental"] - 1) < 0.05  # the mean is conserved
    assert kept["predictive"] < 0.8  # least squares: attenuated
    assert 0.015 < response["instrumental"] < 0.08  # the real response to u = 1 is 0.05
