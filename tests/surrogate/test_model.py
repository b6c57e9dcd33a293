"""The AE+SINDy-C model and its loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from symctl.errors import UnknownNameError
from symctl.surrogate import ARCHITECTURES, AESINDyC, Architecture, LossWeights, loss_terms


@pytest.fixture
def model():
    torch.manual_seed(0)
    m = AESINDyC(Architecture(12, 3, 2, 2, 6, 4, activation="tanh"))
    with torch.no_grad():
        m.xi.normal_(0, 0.3)
    return m


def _batch(n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(n, 12, generator=g),
        torch.randn(n, 3, generator=g),
        torch.randn(n, 12, generator=g),
    )


def test_paper_architectures_have_the_library_sizes_of_the_paper():
    sizes = {name: AESINDyC(name).library.n_terms for name in ARCHITECTURES}
    paper = {"burgers-fo": 11, "burgers-po": 11, "ns-lat8": 85, "ns-lat4": 20}
    # beyond the paper: 4 + 4 latent, C(4 + 3, 3) - 1 state monomials plus 4 control terms,
    # and 8 + 4 latent, C(8 + 3, 3) - 1 plus 4
    assert sizes == {**paper, "burgers-fo-lat4": 38, "burgers-po-lat4": 38, "burgers-fo-lat8": 168}
    fo = AESINDyC("burgers-fo")
    assert fo.state_ae.encoder[0].in_features == 256 and fo.state_ae.encoder[0].out_features == 22
    assert fo.xi.shape == (11, 2)
    with pytest.raises(UnknownNameError, match="did you mean 'burgers-po'"):
        AESINDyC("burgers-p0")


def test_latent_step_is_theta_times_masked_xi(model):
    z, v = torch.randn(5, 2), torch.randn(5, 2)
    with torch.no_grad():
        model.mask[3, 1] = 0.0
        expected = model.library(z, v) @ (model.xi * model.mask)
        np.testing.assert_allclose(model.latent_step(z, v), expected, rtol=1e-6)
        theta = model.library.evaluate_numpy(z.numpy(), v.numpy())
        direct = theta @ (model.xi * model.mask).numpy()
        np.testing.assert_allclose(model.latent_step(z, v), direct, rtol=1e-5, atol=1e-6)


def test_rollout_repeats_the_latent_step(model):
    x, u, _ = _batch(4)
    actions = torch.randn(4, 6, 3)
    with torch.no_grad():
        z = model.encode(x)
        rolled = model.rollout(z, actions)
        for k in range(6):
            z = model.latent_step(z, model.encode_control(actions[:, k]))
            torch.testing.assert_close(rolled[:, k], z)
    assert rolled.shape == (4, 6, 2)


def test_predict_is_decode_of_the_latent_step(model):
    x, u, _ = _batch()
    with torch.no_grad():
        expected = model.decode(model.latent_step(model.encode(x), model.encode_control(u)))
        torch.testing.assert_close(model.predict(x, u), expected)


def test_prediction_gradients_reach_both_encoders(model):
    # the paper's code evaluated Theta on detached arrays: its encoders learned from the
    # reconstruction only. Here the prediction term alone moves both encoders.
    x, u, x_next = _batch()
    terms = loss_terms(model, x, u, x_next, LossWeights(reconstruction=0.0, sparsity=0.0))
    terms.prediction.backward()
    for encoder in (model.state_ae.encoder, model.control_ae.encoder):
        grad = encoder[0].weight.grad
        assert grad is not None and grad.abs().max() > 0


def test_sparsity_is_the_elementwise_l1_norm_not_a_matrix_norm(model):
    with torch.no_grad():
        model.xi.copy_(torch.arange(22.0).reshape(11, 2) - 10)
    x, u, x_next = _batch()
    terms = loss_terms(model, x, u, x_next, LossWeights())
    xi = model.xi.detach()
    assert terms.sparsity.item() == pytest.approx(xi.abs().sum().item())
    assert terms.sparsity.item() != pytest.approx(torch.linalg.matrix_norm(xi, ord=1).item())


def test_loss_terms_add_up_with_their_weights(model):
    x, u, x_next = _batch()
    seq = (torch.randn(3, 5, 12), torch.randn(3, 4, 3))
    w = LossWeights(reconstruction=0.5, sparsity=0.1, consistency=2.0, multistep=0.3, horizon=4)
    t = loss_terms(model, x, u, x_next, w, seq)
    expected = (
        t.prediction
        + 0.5 * (t.state_reconstruction + t.control_reconstruction)
        + 0.1 * t.sparsity
        + 2.0 * t.consistency
        + 0.3 * t.multistep
    )
    torch.testing.assert_close(t.total, expected)
    with torch.no_grad():
        pred = model.predict(x, u)
    assert t.prediction.item() == pytest.approx(
        ((x_next - pred) ** 2).sum(dim=1).mean().item(), rel=1e-5
    )
    with pytest.raises(ValueError, match="sequences"):
        loss_terms(model, x, u, x_next, w)


def test_bad_loss_weights_are_rejected():
    with pytest.raises(ValueError, match="sparsity"):
        LossWeights(sparsity=-1.0)
    with pytest.raises(ValueError, match="horizon"):
        LossWeights(horizon=0)
