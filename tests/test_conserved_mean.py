"""``conserved_mean``: the surrogate, the projection and the filter keep Burgers' mean."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from helpers import real_warmup

from symctl.config import PRESETS, ConfigError, config_from_dict
from symctl.control import LatentPlant, LQRController, linearise
from symctl.controllers import ProportionalController
from symctl.envs import make_task
from symctl.evaluation import evaluate, evaluation_task
from symctl.rl.observer import FilteredController, fit_observer
from symctl.rl.policy import persistent_projection
from symctl.surrogate import Architecture, Surrogate, threshold
from symctl.surrogate.init import init_linear, mean_direction, persistent_directions
from symctl.surrogate.io import load_model, save_model

PO = Architecture(48, 8, 2, 2, 10, 4, activation="identity", conserved_mean=True)


@pytest.fixture(scope="module")
def warmup():
    """400 random-action steps of Burgers PO (nu = 1): 48 sensors with noise 0.5."""
    task, _ = make_task("burgers-po")
    return task, real_warmup(task, 400)


@pytest.fixture(scope="module")
def clean_warmup():
    """The same without sensor noise, 200 steps: data that pin the actuators' gain.

    (From noisy sensors the gain on the mean is known to about +-30% after 1,000 steps:
    the standard error of the least-squares sum over the actuators is 0.32 of the gain.)
    """
    task, _ = make_task("burgers-po", sensor_noise_std=0.0)
    return task, real_warmup(task, 200)


def _mean_steps(model, offset=0.1, action=0.0):
    """Decoded means one latent step on from the data's mean and from it + ``offset``.

    Both at a uniform ``action``; the difference of the two is what the step kept of the
    offset.
    """
    x = torch.stack([model.state_ae.mean, model.state_ae.mean + offset])
    u = torch.full((2, model.architecture.n_actions), float(action))
    with torch.no_grad():
        decoded = model.decode(model.latent_step(model.encode(x), model.encode_control(u)))
    return decoded.double().numpy().mean(1)


def test_the_conserved_direction_comes_first_and_the_rest_is_orthogonal_to_it():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 12))
    x_next = 0.9 * x + 0.3 * rng.normal(size=x.shape)
    conserved = rng.uniform(0.5, 2.0, 12)
    v = persistent_directions(x, x_next, 4, conserved)
    np.testing.assert_allclose(v @ v.T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(v[0], conserved / np.linalg.norm(conserved), atol=1e-12)
    # the other directions are the persistent ones of the complement: their Rayleigh
    # quotients are the complement's top eigenvalues
    c = (x - x.mean(0)).T @ (x_next - x_next.mean(0)) / len(x)
    c = (c + c.T) / 2
    p = np.eye(12) - np.outer(v[0], v[0])
    top = np.sort(np.linalg.eigvalsh(p @ c @ p))[::-1][:3]
    np.testing.assert_allclose(np.sort(np.diag(v[1:] @ c @ v[1:].T))[::-1], top, atol=1e-10)


def test_the_mean_direction_keeps_the_raw_mean_through_the_projection():
    rng = np.random.default_rng(1)
    mu, sigma = rng.normal(size=20), rng.uniform(0.2, 3.0, 20)
    v = persistent_directions(
        rng.normal(size=(50, 20)), rng.normal(size=(50, 20)), 3, mean_direction(sigma)
    )
    x = rng.normal(size=(7, 20))
    round_trip = mu + sigma * (((x - mu) / sigma) @ v.T @ v)
    np.testing.assert_allclose(round_trip.mean(1), x.mean(1), atol=1e-12)
    # the other directions carry none of the mean
    np.testing.assert_allclose((sigma * v[1:]).sum(1), 0.0, atol=1e-12)


def test_the_linear_initialisation_of_identity_units_is_the_projection_exactly():
    from symctl.surrogate import Autoencoder

    ae = Autoencoder(16, 6, 2, activation="identity")
    v = np.linalg.qr(np.random.default_rng(0).standard_normal((16, 2)))[0].T
    init_linear(ae, v)
    x = 5.0 * torch.randn(50, 16, dtype=torch.float32)  # far outside a sigmoid's range
    vt = torch.as_tensor(v, dtype=torch.float32)
    torch.testing.assert_close(ae.encode(x), x @ vt.T, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ae(x), x @ vt.T @ vt, atol=1e-5, rtol=1e-5)


def _fit(architecture, buffer):
    surrogate = Surrogate(architecture, epochs=0, init="instrumental", warm_start_refits=False)
    return surrogate.fit(buffer).model_


def test_the_surrogate_keeps_the_mean_and_estimates_the_actuators(warmup, clean_warmup):
    free, kept = (_fit(a, warmup[1]) for a in (replace(PO, conserved_mean=False), PO))
    # at zero action the conserved model keeps a mean offset exactly; the free one leaks it
    assert abs(np.diff(_mean_steps(kept))[0] / 0.1 - 1.0) < 1e-5
    assert np.diff(_mean_steps(free))[0] / 0.1 < 0.9
    # a uniform action of 0.1 moves the real mean by 0.005 in one step
    clean = _fit(PO, clean_warmup[1])
    response = _mean_steps(clean, offset=0.0, action=0.1)[0] - _mean_steps(clean, offset=0.0)[0]
    assert abs(response / 0.005 - 1) < 0.1
    # the mean's column: itself and the control terms, nothing else
    exponents = kept.library.exponents
    column = kept.mask.numpy()[:, 0] > 0
    assert column.sum() == 1 + PO.n_latent_control
    assert (exponents[column, 2:].sum(1) + (exponents[column, 0] == 1)).tolist() == [1, 1, 1]
    assert float(kept.coefficients[0, 0].detach()) == 1.0


def _output_error_fit(architecture, buffer):
    surrogate = Surrogate(
        architecture, epochs=60, init="instrumental", method="output-error", lr=3e-3
    )
    return surrogate.fit(buffer).model_


@pytest.mark.parametrize("fit", [_fit, _output_error_fit], ids=["instrumental", "output-error"])
def test_the_zero_field_is_a_fixed_point_at_zero_action_exactly(warmup, fit):
    """Bitwise in the model's dtype: not centred on the data, the zero field and the zero
    action are latent zero, and the conserved coordinate keeps itself at zero action (also
    through the gradient steps of the output-error fit)."""
    model = fit(PO, warmup[1])
    assert float(model.coefficients[0, 0].detach()) == 1.0
    assert torch.count_nonzero(model.state_ae.mean) == 0
    assert torch.count_nonzero(model.control_ae.mean) == 0
    zero_u = model.encode_control(torch.zeros(1, PO.n_actions))
    with torch.no_grad():
        assert torch.count_nonzero(model.encode(torch.zeros(1, PO.n_obs))) == 0
        assert torch.count_nonzero(zero_u) == 0
        zero_x, zero_a = torch.zeros(1, PO.n_obs), torch.zeros(1, PO.n_actions)
        assert torch.count_nonzero(model.predict(zero_x, zero_a)) == 0
        z = torch.randn(64, PO.n_latent_state, generator=torch.Generator().manual_seed(0))
        z_next = model.latent_step(z, zero_u.expand(64, -1))
        assert torch.equal(z_next[:, 0], z[:, 0])
        # a nonzero action moves it
        moved = model.latent_step(z, model.encode_control(torch.full((64, 8), 0.5)))
        assert not torch.equal(moved[:, 0], z[:, 0])
    # a free (centred) model of the same data drifts from the zero field at zero action
    free = fit(replace(PO, conserved_mean=False), warmup[1])
    with torch.no_grad():
        drift = free.predict(torch.zeros(1, PO.n_obs), torch.zeros(1, PO.n_actions))
    assert float(drift.abs().max()) > 1e-4


def test_thresholding_leaves_the_conserved_column_alone_and_keeps_the_actuators(warmup):
    _, buffer = warmup
    surrogate = Surrogate(PO, epochs=0, init="instrumental", warm_start_refits=False)
    model = surrogate.fit(buffer).model_
    column = model.coefficients[:, 0].detach().clone()
    assert 0 < np.abs(column.numpy()[2:]).max() < 0.5  # control terms a 0.5 cut would drop
    result = threshold(surrogate, buffer, 0.5, rounds=2)
    torch.testing.assert_close(model.coefficients[:, 0], column)
    assert result.mask[:, 1:].sum() < result.mask.size - result.mask[:, 0].size  # others cut
    response = _mean_steps(model, offset=0.0, action=0.1)[0] - _mean_steps(model, offset=0.0)[0]
    assert response > 0.003


def test_a_conserved_model_saves_and_loads_with_its_structure(tmp_path, warmup):
    model = _fit(PO, warmup[1])
    save_model(model, tmp_path / "m")
    again = load_model(tmp_path / "m")
    assert again.architecture.conserved_mean and again.fixed_columns == (0,)
    torch.testing.assert_close(again.coefficients, model.coefficients, atol=0, rtol=0)


def test_the_filter_and_the_projection_keep_the_mean(warmup, clean_warmup):
    task, buffer = warmup
    observer = fit_observer(buffer, 2, task.observation_noise_std, conserved_mean=True)
    np.testing.assert_allclose(observer.directions[0], mean_direction(observer.scale))
    np.testing.assert_array_equal(observer.a[0], [1.0, 0.0])
    free = fit_observer(buffer, 2, task.observation_noise_std)
    assert free.a[0, 0] < 0.9  # estimated, it leaks
    # the first state is the standardised sensors' mean; its actuator gain is the real one
    clean = fit_observer(clean_warmup[1], 2, 0.0, conserved_mean=True)
    per_unit = np.linalg.norm(clean.scale) / task.n_obs  # mean change per unit of y_0
    assert abs(clean.b[0].sum() * per_unit / 0.05 - 1) < 0.1
    directions, _, scale = persistent_projection(
        buffer.observations, buffer.next_observations, 2, conserved_mean=True
    )
    np.testing.assert_allclose(directions[0], mean_direction(scale))


def test_the_lqr_of_a_conserved_model_behind_its_filter_beats_p():
    # the model-based path of the conserved presets (benchmarks/conserved_control.py),
    # here from a 1,000-step random warm-up alone
    task, _ = make_task("burgers-po")
    buffer = real_warmup(task, 1000, seed=0)
    case = evaluation_task("burgers-po")
    plant = LatentPlant.from_surrogate(_fit(PO, buffer).double(), case)
    lin = linearise(plant, plant.latent_reference(0))
    assert np.isclose(np.abs(np.linalg.eigvals(lin.A)).max(), 1.0, atol=1e-9)  # the mean
    observer = fit_observer(buffer, 2, task.observation_noise_std, conserved_mean=True)
    with pytest.warns(UserWarning, match="not an equilibrium"):  # the encoded zero field
        lqr = FilteredController(LQRController(plant, lin), observer)
    reward = evaluate(lqr, "burgers-po", task=case).windows["train"].per_step_mean
    p = evaluate(ProportionalController.for_task(case), "burgers-po", task=case)
    assert reward > p.windows["train"].per_step_mean / 1.5  # a third less cost than P's


def test_conserved_mean_is_refused_where_it_cannot_hold():
    with pytest.raises(ConfigError, match="does not conserve"):
        config_from_dict({"preset": "ns-k5-linear-id", "conserved_mean": True})
    with pytest.raises(ConfigError, match="instrumental"):
        config_from_dict({"preset": "burgers-po-k5-paper", "conserved_mean": True})
    with pytest.raises(ConfigError, match="projection"):
        config_from_dict({"preset": "burgers-po-baseline", "conserved_mean": True})
    with pytest.raises(ValueError, match="epochs=0"):
        Surrogate(PO, epochs=10, init="instrumental")
    config = config_from_dict({"preset": "burgers-po-k5-linear-id", "conserved_mean": False})
    assert not config.conserved_mean and PRESETS["burgers-po-k5-linear-id"].conserved_mean
