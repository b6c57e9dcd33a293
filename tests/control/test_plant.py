"""The latent plant of a fitted surrogate: encoders, references and linearisation."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import torch

from symctl.control import LatentPlant, linearise
from symctl.envs import make_task
from symctl.surrogate import AESINDyC, Architecture


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = AESINDyC(Architecture(48, 8, 2, 2, 16, 4)).double()
    with torch.no_grad():
        m.xi.normal_(0, 0.3)
    return m


def test_noisy_sensors_put_the_reference_at_the_mean_encoding(model):
    task, _ = make_task("burgers-po")  # 48 sensors, noise std 0.5
    model = copy.deepcopy(model)
    with torch.no_grad():  # data of spread 0.01: the noise drives the encoder nonlinear
        model.state_ae.scale.fill_(0.01)
    plant = LatentPlant.from_surrogate(model, task, noise_samples=4000, seed=1)
    rng = np.random.default_rng(2)
    noisy = [plant.encode(rng.normal(0, 0.5, 48)) for _ in range(4000)]
    tolerance = 5 * np.std(noisy, axis=0) / np.sqrt(len(noisy))  # both are sample means
    assert np.all(np.abs(plant.latent_reference(0) - np.mean(noisy, axis=0)) < 2 * tolerance)
    shift = np.linalg.norm(plant.latent_reference(0) - plant.encode(np.zeros(48)))
    assert shift > 0.02  # the noise-free target encodes elsewhere
    exact = LatentPlant.from_surrogate(model, make_task("burgers-po", sensor_noise_std=0.0)[0])
    np.testing.assert_array_equal(exact.latent_reference(5), plant.encode(np.zeros(48)))
    moved = plant.with_latent_reference([0.1, -0.2])
    np.testing.assert_array_equal(moved.latent_references(), [[0.1, -0.2]])
    with pytest.raises(ValueError, match="latent_ref must have shape"):
        plant.with_latent_reference(np.zeros((3, 2)))


def test_encode_and_decode_are_the_casadi_functions(model):
    plant = LatentPlant.from_surrogate(model, make_task("burgers-po")[0])
    rng = np.random.default_rng(0)
    y, z = rng.normal(0, 0.5, 48), rng.normal(0, 1, 2)
    first = plant.encode(y)
    np.testing.assert_array_equal(first, np.asarray(plant.encode_state(y)).ravel())
    np.testing.assert_array_equal(plant.decode(z), np.asarray(plant.decode_state(z)).ravel())
    plant.encode(2 * y)  # a later call does not write into an earlier result
    np.testing.assert_array_equal(first, np.asarray(plant.encode_state(y)).ravel())
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(plant)).encode(y), first)
    with pytest.raises(ValueError, match="takes 48 values; got an array of shape"):
        plant.encode(np.zeros(47))
    with pytest.raises(ValueError, match="takes 48 values"):
        plant.encode(1.0)  # not broadcast


def test_the_decoder_s_inverse_hands_the_latent_state_through_unchanged(model):
    # what a filter on the model's own state needs: its reconstruction H z + h encodes back
    # to z, where the trained encoder returns its regression of it
    torch.manual_seed(1)
    linear = AESINDyC(Architecture(48, 8, 3, 2, 16, 4, activation="identity")).double()
    with torch.no_grad():
        for ae in (linear.state_ae, linear.control_ae):
            for weight in ae.parameters():
                weight.normal_(0, 0.3)
    plant = LatentPlant.from_surrogate(linear, make_task("burgers-po")[0])
    inverse = plant.with_decoder_inverse()
    z = np.random.default_rng(3).normal(0, 1, 3)
    np.testing.assert_allclose(inverse.encode(plant.decode(z)), z, rtol=0, atol=1e-12)
    assert np.abs(plant.encode(plant.decode(z)) - z).max() > 0.1  # not already so
    np.testing.assert_allclose(inverse.decode(z), plant.decode(z), rtol=0, atol=0)
    # the reference is the inverse image of y_ref = 0, the latent point decoding nearest to it
    ref = inverse.latent_reference(0)
    jacobian = plant.decoder_jacobian(ref)
    np.testing.assert_allclose(jacobian.T @ plant.decode(ref), 0, atol=1e-12)
    with pytest.raises(ValueError, match="not affine"):
        LatentPlant.from_surrogate(model, make_task("burgers-po")[0]).with_decoder_inverse()


def test_linearisation_goes_through_the_control_encoder(model):
    task, _ = make_task("burgers-po")
    plant = LatentPlant.from_surrogate(model, task, noise_samples=0)
    lin = linearise(plant, [0.2, -0.1])
    h, u0 = 1e-6, np.zeros(8)
    step = plant.step()
    for j in range(8):
        e = np.zeros(8)
        e[j] = h
        plus, minus = step([0.2, -0.1], u0 + e).full(), step([0.2, -0.1], u0 - e).full()
        column = (plus - minus).ravel() / (2 * h)
        np.testing.assert_allclose(lin.B[:, j], column, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        lin.c, step([0.2, -0.1], u0).full().ravel() - [0.2, -0.1], atol=1e-12
    )
    j = plant.decoder_jacobian([0.2, -0.1])
    np.testing.assert_allclose(lin.Q, plant.q_weight * j.T @ j)
