"""Fitting, thresholding and saving the surrogate, on a known system."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import known_surrogate, known_system_buffer
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from symctl.data import TransitionBuffer
from symctl.errors import NotFittedError
from symctl.surrogate import (
    SurrogateFileError,
    load_model,
    save_model,
    sparsity_mask,
    threshold,
)


def test_recovers_a_known_latent_system(fitted):
    # the paper's claim in miniature: from 64 noisy observations of a 2-D polynomial system,
    # the latent model predicts held-out trajectories one step and 20 steps ahead
    held_out = known_system_buffer(20, seed=99)
    scores = fitted.score(held_out, horizon=20)
    assert scores["one_step_error"] <= 0.02, scores
    assert scores["rollout_error"] <= 0.1, scores
    result = fitted.result_
    assert result.one_step_error <= 0.02 and result.rollout_error <= 0.1
    assert result.n_train + result.n_validation == 60 * 20
    assert set(result.validation) >= {"prediction", "state_reconstruction", "sparsity", "total"}
    assert len(fitted.history_) == 100 and result.wall_time_s > 0


def test_two_seeded_fits_give_bitwise_equal_coefficients(known_buffer):
    small = known_buffer  # the session buffer; fits of 5 epochs keep this quick
    a = known_surrogate(epochs=5).fit(small)
    b = known_surrogate(epochs=5).fit(small)
    assert torch.equal(a.model_.xi, b.model_.xi)
    c = known_surrogate(epochs=5, seed=1).fit(small)
    assert not torch.equal(a.model_.xi, c.model_.xi)


def test_the_split_keeps_every_episode_on_its_side_as_the_buffer_grows(known_buffer):
    from symctl.surrogate.fit import stable_split

    small = known_system_buffer(30, seed=0)
    train_small, val_small = stable_split(small, 0.2, seed=0)
    train_big, val_big = stable_split(known_buffer, 0.2, seed=0)
    held_small = set(small.episode_ids[val_small])
    held_big = set(known_buffer.episode_ids[val_big])
    assert held_small and held_small == held_big & set(range(30))
    assert not set(known_buffer.episode_ids[train_big]) & held_big


def test_a_single_episode_is_split_by_transitions():
    one = known_system_buffer(1, seed=0)
    s = known_surrogate(epochs=2, weights=None).fit(one)
    assert s.result_.n_train + s.result_.n_validation == 20 and s.result_.n_validation > 0
    assert s.score(one)["rollout_error"] is not None


def test_refit_warm_starts_from_the_current_weights(known_buffer):
    s = known_surrogate(epochs=3).fit(known_buffer)
    first = s.model_.xi.detach().clone()
    loss_before = s.history_[-1]["validation"]["total"]
    s.fit(known_buffer)
    assert len(s.history_) == 6
    assert not torch.equal(first, s.model_.xi)
    assert s.history_[3]["validation"]["total"] < 2 * loss_before  # continues, not restarts


def test_bad_input_gets_clear_errors(known_buffer):
    s = known_surrogate(epochs=1)
    with pytest.raises(NotFittedError, match="fit"):
        s.predict(np.zeros((1, 64)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="width 8.*expects 64"):
        s.fit(TransitionBuffer(8, 2))
    with pytest.raises(ValueError, match="at least 2 transitions"):
        s.fit(TransitionBuffer(64, 2))
    with pytest.raises(ValueError, match="finite"):
        TransitionBuffer(64, 2).add_episode(np.full((3, 64), np.nan), np.zeros((2, 2)))
    short = TransitionBuffer(64, 2)
    for _ in range(5):
        short.add_episode(np.zeros((3, 64)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="runs of 5 transitions"):
        s.fit(short)


@settings(max_examples=50, deadline=None)
@given(
    xi=arrays(np.float64, (11, 2), elements=st.floats(-2, 2)),
    low=st.floats(0, 1),
    gap=st.floats(0, 1),
)
def test_a_larger_threshold_never_leaves_more_terms(xi, low, gap):
    small, large = sparsity_mask(xi, low), sparsity_mask(xi, low + gap)
    assert large.sum() <= small.sum()
    assert not np.any(large & ~small)  # the larger threshold's terms are among the smaller's
    assert np.all(np.abs(xi[large]) >= low + gap)


def test_sequential_thresholding_fixes_the_mask_and_refits(known_buffer):
    s = known_surrogate(epochs=40).fit(known_buffer)
    result = threshold(s, known_buffer, value=0.05, rounds=3)
    model = s.model_
    mask = model.mask.numpy() > 0
    np.testing.assert_array_equal(mask, result.mask)
    assert np.all(model.xi.detach().numpy()[~mask] == 0.0)  # removed terms stay 0 through refits
    assert list(result.active_terms) == sorted(result.active_terms, reverse=True)
    assert result.active_terms[0] == 22 and result.active_terms[-1] == mask.sum() < 22
    assert 1 <= result.rounds <= 3
    assert result.one_step_error_after < 0.1  # the sparse model still predicts
    assert result.converged == bool(np.all(np.abs(model.xi.detach().numpy()[mask]) >= 0.05))
    json.dumps(result.to_dict())


def test_save_and_load_round_trip_and_refuse_mismatches(fitted, tmp_path):
    directory = save_model(fitted.model_, tmp_path / "model")
    loaded = load_model(directory)
    x = torch.randn(5, 64)
    u = torch.randn(5, 2)
    with torch.no_grad():
        torch.testing.assert_close(
            loaded.predict(x, u), fitted.model_.predict(x, u), rtol=0, atol=0
        )
    description = json.loads((directory / "surrogate.json").read_text())
    assert description["library"]["exponents"][0] == [1, 0, 0, 0]

    with pytest.raises(SurrogateFileError, match="cannot read"):
        load_model(tmp_path / "missing")


def test_load_refuses_weights_that_are_not_plain_finite_tensors(fitted, tmp_path):
    directory = save_model(fitted.model_, tmp_path / "model")
    state = torch.load(directory / "surrogate.pt", weights_only=True)
    state["xi"] = torch.full_like(state["xi"], float("nan"))
    torch.save(state, directory / "surrogate.pt")
    with pytest.raises(SurrogateFileError, match="non-finite"):
        load_model(directory)
    torch.save({"xi": Exploit()}, directory / "surrogate.pt")  # unpickling would run code
    with pytest.raises(SurrogateFileError, match="plain tensors"):
        load_model(directory)
    assert not (tmp_path / "pwned").exists()


class Exploit:
    def __reduce__(self):
        import os

        return os.mkdir, (str(__import__("pathlib").Path.cwd() / "pwned"),)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(format_version=99), "not a symctl-aesindyc file"),
        (lambda d: d["architecture"].update(hidden_state=17), "weights do not match"),
        (lambda d: d["library"]["exponents"][0].__setitem__(0, 2), "malformed description"),
        (lambda d: d["mask"][0].__setitem__(0, 0), "the mask must be 0/1 and equal"),
        (lambda d: d["normalisation"]["state_mean"].__setitem__(0, 9.0), "normalisation"),
    ],
    ids=["version", "architecture", "library", "mask", "normalisation"],
)
def test_load_refuses_a_description_that_does_not_match(fitted, tmp_path, change, message):
    directory = save_model(fitted.model_, tmp_path / "model")
    data = json.loads((directory / "surrogate.json").read_text())
    change(data)
    (directory / "surrogate.json").write_text(json.dumps(data))
    with pytest.raises(SurrogateFileError, match=message):
        load_model(directory)


def test_the_normalised_error_in_blocks_is_the_formula():
    """Summed block by block (several blocks and a partial one), the error is the formula's."""
    from symctl.surrogate.fit import normalised_error

    rng = np.random.default_rng(3)
    target = torch.tensor(5.0 + rng.standard_normal((7, 200, 300)), dtype=torch.float32)
    prediction = target + 0.1 * torch.tensor(
        rng.standard_normal((7, 200, 300)), dtype=torch.float32
    )
    t, p = target.reshape(-1, 300).double(), prediction.reshape(-1, 300).double()
    expected = float(((t - p) ** 2).sum() / ((t - t.mean(0)) ** 2).sum())
    assert len(t) > 4 * ((1 << 16) // 300)  # more than four blocks, the last one partial
    assert normalised_error(target, prediction) == pytest.approx(expected, rel=1e-12)
    assert normalised_error(target, target) == 0.0
    prediction[3, 4, 5] = float("nan")
    assert normalised_error(target, prediction) == float("inf")
