"""The output-error fit recovers the known latent system under heavy sensor noise, where a
one-step least-squares fit of the same data is biased."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from symctl.config import PRESETS, ConfigError
from symctl.data.synthetic import known_system_buffer, lift
from symctl.errors import DataError, DivergenceError
from symctl.surrogate import (
    AESINDyC,
    Architecture,
    OutputErrorFit,
    Surrogate,
    fit_output_error,
)

N_OBS = 16  # few sensors: an encoder cannot average the noise away
TRUE_EIGENVALUES = np.sort_complex(np.linalg.eigvals([[0.9, -0.2], [0.1, 0.8]]))  # 0.85 ± 0.13i


def lift_of_origin() -> torch.Tensor:
    """The noise-free observation of the true latent origin."""
    return torch.tensor(lift(np.zeros((1, 2)), N_OBS), dtype=torch.float32)


def windows(buffer, horizon=20):
    runs = buffer.sequences(horizon)
    obs = np.concatenate([buffer.observations[runs[:, :1]], buffer.next_observations[runs]], 1)
    return torch.tensor(obs, dtype=torch.float32), torch.tensor(buffer.actions[runs])


def rollout_error(model, noisy, clean, actions) -> float:
    """Normalised 20-step error from one encoded noisy observation, against the clean one."""
    with torch.no_grad():
        z = model.rollout(model.encode(noisy[:, 0]), actions.float())
        prediction = model.decode(z)[:, -1]
    target = clean[:, -1]
    flat = clean[:, 1:].reshape(-1, clean.shape[-1])
    spread = ((flat - flat.mean(0)) ** 2).sum(-1).mean()
    return float(((prediction - target) ** 2).sum(-1).mean() / spread)


def eigenvalues_at_rest(model: AESINDyC) -> np.ndarray:
    """Eigenvalues of the latent map's Jacobian at its fixed point under zero action.

    Found by Newton from the encoding of the true origin's observation: the eigenvalues of
    a fixed point do not depend on the (unknown) latent coordinates.
    """
    m = model.double()
    try:
        with torch.no_grad():
            z = m.encode(lift_of_origin().double())[0]
            zu = m.encode_control(torch.zeros(1, 2, dtype=torch.float64))

        def f(v):
            return m.latent_step(v[None], zu)[0]

        for _ in range(50):
            jacobian = torch.autograd.functional.jacobian(f, z)
            z = z - torch.linalg.solve(jacobian - torch.eye(len(z), dtype=z.dtype), f(z) - z)
        jacobian = torch.autograd.functional.jacobian(f, z).numpy()
    finally:
        model.float()
    return np.sort_complex(np.linalg.eigvals(jacobian))


@pytest.fixture(scope="module")
def known():
    """A 2 + 2 tanh model fitted by output error to noisy data, and held-out episodes."""
    clean = known_system_buffer(60, seed=0, noise=0.0, n_obs=N_OBS)
    noise = 0.5 * float(clean.observations.std(axis=0).mean())
    train = known_system_buffer(60, seed=0, noise=noise, n_obs=N_OBS)
    held_noisy, actions = windows(known_system_buffer(20, seed=99, noise=noise, n_obs=N_OBS))
    held_clean, _ = windows(known_system_buffer(20, seed=99, noise=0.0, n_obs=N_OBS))
    arch = Architecture(N_OBS, 2, 2, 2, 16, 4, activation="tanh", state_degree=2)
    surrogate = Surrogate(arch, epochs=1, seed=0).fit(train)  # normalisation and a start
    model = surrogate.model_
    result = fit_output_error(model, train, settings=OutputErrorFit(iterations=800, lr=1e-2))
    return {
        "model": model,
        "result": result,
        "train": train,
        "noise": noise,
        "held": (held_noisy, held_clean, actions),
    }


def test_recovers_the_eigenvalues_the_quadratic_terms_and_the_rollouts(known):
    model, (noisy, clean, actions) = known["model"], known["held"]
    assert known["noise"] >= 0.5 * float(clean.std(dim=(0, 1)).mean()) * 0.99
    eigenvalues = eigenvalues_at_rest(model)
    assert np.max(np.abs(eigenvalues - TRUE_EIGENVALUES)) < 0.05, eigenvalues
    error = rollout_error(model, noisy, clean, actions)
    assert error < 0.1
    # the quadratic terms are there and carry the dynamics: without them the rollouts degrade
    quadratic = np.asarray(model.library.exponents)[:, :2].sum(1) == 2
    assert np.abs(model.coefficients.detach().numpy()[quadratic]).max() > 0.03
    linear = AESINDyC(model.architecture)
    linear.load_state_dict(model.state_dict())
    with torch.no_grad():
        linear.xi[torch.as_tensor(quadratic)] = 0.0
    assert rollout_error(linear, noisy, clean, actions) > 2 * error
    assert known["result"].windows == 60
    assert known["result"].initial_states.shape == (60, 2)


def test_one_step_least_squares_on_the_same_data_is_biased(known):
    """Least squares of the next encoding on the library of this one, in the fitted
    model's own coordinates: the noise in the regressors shrinks the eigenvalues."""
    fitted = known["model"]
    model = AESINDyC(fitted.architecture)
    model.load_state_dict(fitted.state_dict())
    train = known["train"]
    with torch.no_grad():
        z = model.encode(torch.tensor(train.observations, dtype=torch.float32))
        zu = model.encode_control(torch.tensor(train.actions, dtype=torch.float32))
        z_next = model.encode(torch.tensor(train.next_observations, dtype=torch.float32))
        coef = torch.linalg.lstsq(model.library(z, zu).double(), z_next.double()).solution
        model.xi.copy_(coef.float())
    least_squares = np.max(np.abs(eigenvalues_at_rest(model) - TRUE_EIGENVALUES))
    output_error = np.max(np.abs(eigenvalues_at_rest(fitted) - TRUE_EIGENVALUES))
    assert least_squares > 0.03
    assert least_squares > 5 * output_error
    assert np.abs(eigenvalues_at_rest(model)).max() < np.abs(TRUE_EIGENVALUES).max()


def _state_gradient(model, buffer, states) -> float:
    """The norm of the output-error loss's gradient in the windows' initial states."""
    from symctl.surrogate.output_error import _windows

    runs = _windows(buffer, None, 20, 10)
    obs = np.concatenate([buffer.observations[runs[:, :1]], buffer.next_observations[runs]], 1)
    sx = model.state_ae
    target = (torch.tensor(obs, dtype=torch.float32) - sx.mean) / sx.scale
    actions = torch.tensor(buffer.actions[runs], dtype=torch.float32)
    zeta = torch.tensor(states, dtype=torch.float32, requires_grad=True)
    rollout = torch.cat([zeta[:, None], model.rollout(zeta, actions)], 1)
    loss = ((sx.decoder(rollout) - target) ** 2).sum(-1).mean()
    (grad,) = torch.autograd.grad(loss, zeta)
    return float(grad.norm())


@pytest.mark.parametrize("degree", [1, 2])
def test_the_state_steps_give_each_window_the_state_its_model_explains(known, degree):
    """Gauss-Newton on the initial states alone, the model held: the loss is stationary in
    them afterwards (exactly so for a linear latent map, after one step), where the
    encoder's estimate is not."""
    train = known["train"]
    if degree == 1:  # a linear map behind linear autoencoders: the instrumental start
        arch = Architecture(N_OBS, 2, 2, 2, 2, 2, activation="identity")
        model = Surrogate(arch, init="instrumental", epochs=0, warm_start_refits=False)
        model = model.fit(train).model_
    else:
        model = AESINDyC(known["model"].architecture)
        model.load_state_dict(known["model"].state_dict())
    held = OutputErrorFit(iterations=1, lr=1e-12)  # one joint step that moves nothing
    encoded = fit_output_error(_copy(model), train, settings=held).initial_states
    steps = 1 if degree == 1 else 3
    solved = fit_output_error(
        _copy(model), train, settings=replace(held, state_steps=steps)
    ).initial_states
    before, after = _state_gradient(model, train, encoded), _state_gradient(model, train, solved)
    assert after < (1e-3 if degree == 1 else 0.05) * before, (before, after)
    with pytest.raises(ValueError, match="state_steps"):
        OutputErrorFit(state_steps=-1)


def _copy(model: AESINDyC) -> AESINDyC:
    out = AESINDyC(model.architecture)
    out.load_state_dict(model.state_dict())
    return out


def test_bad_settings_and_data_are_refused():
    with pytest.raises(ValueError, match="horizon"):
        OutputErrorFit(horizon=0)
    with pytest.raises(ValueError, match="weights"):
        OutputErrorFit(encoder_weight=-1.0)
    buffer = known_system_buffer(2, seed=0, steps=5, n_obs=N_OBS)
    model = Surrogate(Architecture(N_OBS, 2, 2, 2, 8, 4), epochs=1).fit(buffer).model_
    with pytest.raises(DataError, match="consecutive"):
        fit_output_error(model, buffer, settings=OutputErrorFit(horizon=10, iterations=1))
    conserved = Architecture(N_OBS, 2, 2, 2, 8, 4, activation="sigmoid", conserved_mean=True)
    with pytest.raises(ValueError, match=r"act\(0\) = 0"):
        Surrogate(conserved, init="instrumental", method="output-error")
    with pytest.raises(ValueError, match="refit_epochs is the output-error fit's"):
        Surrogate(Architecture(N_OBS, 2), refit_epochs=5)


def test_configs_refuse_what_the_fit_cannot_do():
    base = PRESETS["burgers-fo-nu001-k5-linear-id"]
    with pytest.raises(ConfigError, match="refit_epochs"):
        replace(base.surrogate, refit_epochs=3)  # the gradient fit
    oe = replace(base.surrogate, fit="output-error", epochs=10, warm_start=True)
    with pytest.raises(ConfigError, match=r"act\(0\) = 0"):
        replace(base, surrogate=replace(oe, activation="sigmoid"))
    with pytest.raises(ConfigError, match="epochs >= 1"):
        replace(oe, epochs=0, warm_start=False)
    assert replace(base, surrogate=replace(oe, activation="tanh")).surrogate.fit == "output-error"


def test_a_fit_that_leaves_the_floating_point_range_is_reported_and_undone():
    buffer = known_system_buffer(4, seed=0, n_obs=N_OBS)
    model = Surrogate(Architecture(N_OBS, 2, 2, 2, 8, 4), epochs=1).fit(buffer).model_
    with torch.no_grad():
        model.xi.fill_(1e30)  # the first rollout overflows
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(DivergenceError, match="left as it was"):
        fit_output_error(model, buffer, settings=OutputErrorFit(iterations=5))
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_a_step_that_leaves_the_floating_point_range_stops_the_fit_at_the_iterate_before():
    buffer = known_system_buffer(4, seed=0, n_obs=N_OBS)
    model = Surrogate(Architecture(N_OBS, 2, 2, 2, 8, 4), epochs=1).fit(buffer).model_
    before = {k: v.clone() for k, v in model.state_dict().items()}
    settings = OutputErrorFit(iterations=50, lr=1e12, grad_clip=1e12)  # the first step explodes
    result = fit_output_error(model, buffer, settings=settings)
    assert result.diverged_iteration == 1  # the first step's iterate blew up: the start kept
    assert np.isfinite(result.output_error)
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_a_conserved_mean_stays_the_raw_mean_through_the_joint_fit():
    """The coordinate is the sensors' mean, decodes to a uniform field, and nothing leaks."""
    from symctl.envs import make_task
    from tests.helpers import real_warmup

    task, _ = make_task("burgers-po")  # 48 sensors, noise 0.5: the free fit mixes shapes in
    buffer = real_warmup(task, 400)
    arch = Architecture(task.n_obs, task.n_actions, 2, 2, 2, 2, "identity", 1, 1)
    model = Surrogate(
        replace(arch, conserved_mean=True), init="instrumental", epochs=0, warm_start_refits=False
    )
    start = model.fit(buffer).model_.double()  # the instrumental start
    free = copy.deepcopy(start)
    fit_output_error(free, buffer, settings=OutputErrorFit(iterations=300, lr=1e-2))
    model = copy.deepcopy(start)
    settings = OutputErrorFit(iterations=300, lr=1e-2, hold_mean=True)
    fit_output_error(model, buffer, settings=settings)
    n, rng = task.n_obs, np.random.default_rng(0)
    y = torch.as_tensor(rng.normal(0, 1, (5, n)))
    with torch.no_grad():
        shifted = model.encode(y + 0.3) - model.encode(y)  # a uniform field added
        z = model.encode(y)
        step = model.decode(z + torch.tensor([0.1, 0.0], dtype=z.dtype)) - model.decode(z)
        other = model.decode(z + torch.tensor([0.0, 0.1], dtype=z.dtype)) - model.decode(z)
    assert torch.allclose(shifted[:, 1], torch.zeros(5, dtype=z.dtype), atol=1e-5)  # no leak
    # the first coordinate is the raw mean up to one factor, exactly
    factor = z[:, 0] / (y.mean(1) - model.state_ae.mean.double().mean())
    assert torch.allclose(factor, factor[0].expand(5), rtol=1e-5)
    assert float(step.std(1).max()) < 1e-5 * float(step.abs().mean())  # uniform
    tenth, zero = torch.full((5,), 0.1, dtype=z.dtype), torch.zeros(5, dtype=z.dtype)
    assert torch.allclose(step.mean(1) * factor[0], tenth, rtol=1e-5)
    assert torch.allclose(other.mean(1), zero, atol=1e-6)  # the rest: of mean zero
    assert float(other.std()) > 1e-3  # and not nothing
    with torch.no_grad():  # without holding it, the fit moves a uniform field's coordinates
        leaked = free.encode(y + 0.3) - free.encode(y)
    assert float(leaked[:, 1].abs().min()) > 1e-3 * float(leaked[:, 0].abs().max())
    unconserved = Surrogate(arch, epochs=1).fit(buffer).model_
    with pytest.raises(ValueError, match="hold_mean needs a model with a conserved mean"):
        fit_output_error(unconserved, buffer, settings=settings)
    with pytest.raises(ValueError, match="hold_mean holds a conserved mean"):
        Surrogate(arch, method="output-error", hold_mean=True)


def test_the_sensor_mean_is_held_where_the_sensors_see_the_whole_field():
    from symctl.rl.train import make_surrogate

    held = {name: make_surrogate(PRESETS[name], 0).hold_mean for name in PRESETS}
    assert held["burgers-fo-k5"] and held["burgers-fo-nu001-k5"]
    assert not held["burgers-po-k5"] and not held["burgers-po-nu001-k5"]  # 48 of 256 points
    assert not held["burgers-fo-k5-linear-id"] and not held["ns-k5"]  # no output-error fit / mean


def test_a_linear_autoencoder_s_terms_are_computed_without_decoding_exactly(known):
    """The latent-space form of the loss, its gradients and the Gauss-Newton normal equations
    (``_LinearOutputs``) equal decoding every state (``_Outputs``), in float64 to rounding."""
    from symctl.surrogate.output_error import _LinearOutputs, _Outputs, _windows

    train = known["train"]
    arch = Architecture(N_OBS, 2, 2, 2, 6, 4, activation="identity", state_degree=2)
    model = Surrogate(arch, epochs=1, seed=0).fit(train).model_.double()
    with torch.no_grad():  # biases and quadratic terms nonzero: every part of the form used
        for p in model.parameters():
            p.add_(
                0.05
                * torch.randn(p.shape, dtype=p.dtype, generator=torch.Generator().manual_seed(1))
            )
    runs = _windows(train, None, 5, 2)  # short windows: the perturbed model stays finite
    obs = np.concatenate([train.observations[runs[:, :1]], train.next_observations[runs]], 1)
    sx = model.state_ae
    target = (torch.tensor(obs) - sx.mean) / sx.scale
    actions = torch.tensor(train.actions[runs])

    def trajectory(z0):
        return torch.cat([z0[:, None], model.rollout(z0, actions)], 1)

    shared = _LinearOutputs(model, target)
    assert len(shared.distinct) < 0.6 * target.shape[0] * target.shape[1]  # overlapping windows
    found = []
    for outputs in (_Outputs(model, target), shared):
        model.zero_grad()
        zeta = sx.encoder(target[:, 0]).detach().requires_grad_(True)
        output, encoder = outputs.terms(trajectory(zeta))
        (output + 0.3 * encoder).backward()
        grads = [p.grad.clone() for p in model.parameters() if p.grad is not None]
        with torch.no_grad():
            normal, gradient = outputs.normal_equations(trajectory, zeta.detach())
        found.append([t.detach() for t in (output, encoder, *grads, zeta.grad, normal, gradient)])
    assert len(found[0]) == len(found[1]) > 8
    for decoded, latent in zip(*found, strict=True):
        scale = float(decoded.abs().max())
        assert 0 < scale < np.inf
        assert float((decoded - latent).abs().max()) <= 1e-10 * scale


def _energy_residual(model: AESINDyC) -> tuple[float, float]:
    """max |z' q(z)| / (|z| |q(z)|) of the quadratic state part over random z, and max |q|."""
    n = model.architecture.n_latent_state
    exponents = model.library.exponents
    quadratic = (exponents[:, :n].sum(1) == 2) & (exponents[:, n:].sum(1) == 0)
    rng = np.random.default_rng(0)
    z = rng.normal(size=(200, n))
    theta = model.library.evaluate_numpy(z, np.zeros((200, model.architecture.n_latent_control)))
    q = theta[:, quadratic] @ model.coefficients.detach().double().numpy()[quadratic]
    norms = np.linalg.norm(z, axis=1) * np.linalg.norm(q, axis=1)
    return float(np.max(np.abs((z * q).sum(1)) / norms)), float(np.abs(q).max())


def test_an_energy_preserving_library_keeps_energy_through_the_fit_and_the_threshold(tmp_path):
    """Burgers' advection keeps energy: the quadratic part stays orthogonal to z while the
    output-error fit moves it, and after sequential thresholding with the new mask."""
    from symctl.envs import make_task
    from symctl.surrogate import threshold
    from symctl.surrogate.io import load_model, save_model
    from symctl.surrogate.threshold import apply_threshold
    from tests.helpers import real_warmup

    task, _ = make_task("burgers-fo", nu=0.01)
    buffer = real_warmup(task, 200)
    arch = Architecture(
        task.n_obs, task.n_actions, 4, 2, 4, 2, "identity", 2, 1,
        conserved_mean=True, energy_preserving=True,
    )  # fmt: skip
    surrogate = Surrogate(arch, init="instrumental", method="output-error", epochs=150, lr=1e-2)
    model = surrogate.fit(buffer).model_
    residual, size = _energy_residual(model)
    assert size > 1e-2  # the fit put something in the quadratic part
    assert residual < 1e-5  # float32 rounding
    exponents = model.library.exponents
    quadratic = (exponents[:, :4].sum(1) == 2) & (exponents[:, 4:].sum(1) == 0)
    assert not model.coefficients.detach()[torch.as_tensor(quadratic), 0].any()  # the mean's
    values = np.abs(model.coefficients.detach().numpy()[quadratic, 1:])
    cut = float(np.median(values[values > 0]))  # half the quadratic terms go
    masked = _copy(model)  # the cut alone, no refit (what the Pareto sweep evaluates)
    apply_threshold(masked, cut)
    assert _energy_residual(masked)[0] < 1e-5
    result = threshold(surrogate, buffer, value=cut, rounds=2)
    dropped = ~result.mask[quadratic, 1:] & (values > 0)
    assert dropped.any() and not dropped[values > 0].all()
    assert not model.coefficients.detach().numpy()[~result.mask].any()  # the mask kept
    residual, size = _energy_residual(model)
    assert size > 1e-2 and residual < 1e-5
    loaded = load_model(save_model(model, tmp_path / "model"))  # the structure is saved
    assert loaded.architecture.energy_preserving
    assert torch.equal(loaded.coefficients, model.coefficients)
    free = AESINDyC(arch)  # the same fit without the projection does not keep energy
    free.load_state_dict(model.state_dict())
    free.architecture = replace(arch, energy_preserving=False)
    fit_output_error(free, buffer, settings=OutputErrorFit(iterations=50, lr=1e-2))
    assert _energy_residual(free)[0] > 1e-3


def test_an_energy_preserving_library_needs_quadratic_state_terms():
    with pytest.raises(ValueError, match="state_degree = 2"):
        Architecture(N_OBS, 2, 2, 2, 8, 4, state_degree=3, energy_preserving=True)
    base = PRESETS["burgers-fo-nu001-k5"].surrogate
    with pytest.raises(ConfigError, match="state_degree = 2"):
        replace(base, energy_preserving=True)  # the preset's library is linear
    assert replace(base, energy_preserving=True, state_degree=2).energy_preserving
