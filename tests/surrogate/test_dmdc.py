"""DMDc on POD coordinates: exact on a known linear system, typed errors on bad input."""

from __future__ import annotations

import numpy as np
import pytest

from symctl.data import TransitionBuffer
from symctl.errors import ActionError, DataError, NotFittedError, ObservationError
from symctl.surrogate import DMDc

R, N_OBS, N_U = 3, 20, 2


def _system(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random stable ``A`` (spectral radius 0.9), ``B`` and an observation map of rank R."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((R, R))
    a *= 0.9 / np.max(np.abs(np.linalg.eigvals(a)))
    return a, rng.standard_normal((R, N_U)), rng.standard_normal((N_OBS, R))


def _simulate(a, b, c, x0, actions):
    """Observations ``(H + 1, N_OBS)`` of ``x' = A x + B u`` from ``x0``, no noise."""
    states = [x0]
    for u in actions:
        states.append(a @ states[-1] + b @ u)
    return np.array(states) @ c.T


@pytest.fixture(scope="module")
def known():
    a, b, c = _system()
    rng = np.random.default_rng(1)
    buffer = TransitionBuffer(N_OBS, N_U)
    for _ in range(6):
        actions = rng.uniform(-1, 1, (20, N_U))
        buffer.add_episode(_simulate(a, b, c, rng.standard_normal(R), actions), actions)
    return a, b, c, buffer


def _match(found: np.ndarray, truth: np.ndarray) -> float:
    """Largest distance from a true eigenvalue to the nearest fitted one (and back)."""
    d = np.abs(found[:, None] - truth[None, :])
    return float(max(d.min(axis=0).max(), d.min(axis=1).max()))


def test_recovers_the_eigenvalues_of_a_known_system(known):
    a, _, _, buffer = known
    model = DMDc.from_buffer(buffer, R)
    assert model.A.shape == (R, R) and model.B.shape == (R, N_U) and model.basis.shape == (N_OBS, R)
    assert np.allclose(model.basis.T @ model.basis, np.eye(R), atol=1e-12)
    assert _match(model.eigenvalues(), np.linalg.eigvals(a)) < 1e-8
    assert model.residual < 1e-10
    assert model.to_dict()["energy"] == pytest.approx(1.0, abs=1e-12)


def test_k_step_predictions_match_in_observation_space(known):
    a, b, c, buffer = known
    model = DMDc.from_buffer(buffer, R)
    rng = np.random.default_rng(2)
    x0 = rng.standard_normal((4, R))
    actions = rng.uniform(-1, 1, (4, 25, N_U))
    truth = np.stack([_simulate(a, b, c, x, u) for x, u in zip(x0, actions, strict=True)])
    z = model.rollout(model.encode(truth[:, 0]), actions)
    predicted = model.decode(z.reshape(-1, R)).reshape(4, 25, N_OBS)
    scale = np.abs(truth).max()
    assert np.abs(predicted - truth[:, 1:]).max() < 1e-8 * scale
    # the single-vector forms agree with the batch
    one = model.decode(model.step(model.encode(truth[0, 0]), actions[0, 0]))
    assert one.shape == (N_OBS,) and np.allclose(one, predicted[0, 0], atol=1e-12)


def test_plain_form_and_ridge(known):
    *_, buffer = known
    plain = DMDc.from_buffer(buffer, R, affine=False)
    assert np.array_equal(plain.c, np.zeros(R))
    exact = DMDc.from_buffer(buffer, R)
    shrunk = DMDc.from_buffer(buffer, R, ridge=1e3)
    assert np.linalg.norm(np.c_[shrunk.A, shrunk.B]) < np.linalg.norm(np.c_[exact.A, exact.B])


def test_bad_input_raises_typed_errors(known):
    *_, buffer = known
    x, u, x_next = buffer.observations, buffer.actions, buffer.next_observations
    with pytest.raises(ValueError, match="rank must be an integer >= 1"):
        DMDc(0)
    with pytest.raises(ValueError, match="ridge"):
        DMDc(2, ridge=-1.0)
    with pytest.raises(NotFittedError, match="not fitted"):
        DMDc(2).encode(x)
    with pytest.raises(DataError, match=r"shape \(n, 20\)"):
        DMDc(2).fit(x, u, x_next[:, :5])
    with pytest.raises(DataError, match="one row per transition"):
        DMDc(2).fit(x, u[:-1], x_next)
    bad = np.array(x)
    bad[3, 4] = np.nan
    with pytest.raises(DataError, match="finite"):
        DMDc(2).fit(bad, u, x_next)
    with pytest.raises(DataError, match="must not exceed n_obs"):
        DMDc(N_OBS + 1).fit(x, u, x_next)
    with pytest.raises(DataError, match=r"numerical rank .*\(3 of"):
        DMDc(R + 1).fit(x, u, x_next)  # the observations span R dimensions only
    with pytest.raises(DataError, match="at least that many transitions"):
        DMDc(R).fit(x[:4], u[:4], x_next[:4])
    with pytest.raises(TypeError, match="TransitionBuffer"):
        DMDc.from_buffer(x, R)  # type: ignore[arg-type]
    model = DMDc.from_buffer(buffer, R)
    with pytest.raises(ObservationError, match=r"shape \(n, 20\)"):
        model.encode(np.zeros((2, N_OBS - 1)))
    with pytest.raises(ObservationError, match="finite"):
        model.encode(np.full(N_OBS, np.inf))
    with pytest.raises(DataError, match=r"latent states must have shape \(n, 3\)"):
        model.decode(np.zeros(R + 1))
    with pytest.raises(ActionError, match=r"actions must have shape \(n, 2\)"):
        model.step(np.zeros((2, R)), np.zeros((2, N_U + 1)))
    with pytest.raises(ActionError, match="one action per latent state"):
        model.step(np.zeros((2, R)), np.zeros((3, N_U)))
