"""Bootstrap summaries of evaluation results: coverage, exact degenerate cases, bad input, Holm."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from symctl.errors import DataError
from symctl.evaluation.stats import (
    Summary,
    holm_adjust,
    holm_verdicts,
    paired_difference,
    paired_two_level,
    separated,
    summarize,
    two_level_summary,
    verdict,
)


def _tolerance(replications: int) -> float:
    """Three binomial standard errors of a coverage of 0.95 over ``replications`` data sets."""
    return 3.0 * math.sqrt(0.95 * 0.05 / replications)


def test_summarize_covers_the_mean_of_a_skewed_distribution_at_the_nominal_rate():
    # 2,000 exponential data sets (mean 1, skewness 2) of n = 30; 999 resamples per data set
    # instead of the default 10,000 to keep the test fast. The tolerance (0.015) is tight
    # enough that scipy's percentile and BCa intervals fail here (0.923 and 0.932 covered).
    replications, n = 2000, 30
    rng = np.random.default_rng(20240)
    covered = 0
    for r in range(replications):
        low, high = summarize(rng.exponential(1.0, n), seed=r, n_resamples=999).ci95
        covered += low <= 1.0 <= high
    assert abs(covered / replications - 0.95) <= _tolerance(replications), covered


def _crossed_data(rng: np.random.Generator, n_seeds: int, n_ics: int) -> np.ndarray:
    """Grand mean 2: training-seed effects + initial-condition effects shared by all seeds +
    skewed noise (centred exponential)."""
    seed_effect = rng.normal(0.0, 0.5, (n_seeds, 1))
    ic_effect = rng.normal(0.0, 0.5, (1, n_ics))
    return 2.0 + seed_effect + ic_effect + rng.exponential(1.0, (n_seeds, n_ics)) - 1.0


def test_two_level_summary_covers_the_grand_mean_of_a_crossed_model_at_the_nominal_rate():
    # 400 data sets of 10 training seeds x 30 initial conditions (fewer replications than the
    # one-level test, same 3-SE tolerance, which is 0.033 here); 999 resamples per data set.
    replications = 400
    rng = np.random.default_rng(7)
    covered = 0
    for r in range(replications):
        values = _crossed_data(rng, 10, 30)
        low, high = two_level_summary(values, seed=r, n_resamples=999).ci95
        covered += low <= 2.0 <= high
    assert abs(covered / replications - 0.95) <= _tolerance(replications), covered


def test_nested_resampling_is_too_narrow_when_the_initial_conditions_are_shared():
    # Why "crossed" is the default: with an initial-condition effect shared by every training
    # seed, drawing initial conditions anew per seed misses most of that effect.
    replications = 200
    rng = np.random.default_rng(8)
    covered = {"crossed": 0, "nested": 0}
    for r in range(replications):
        values = 2.0 + rng.normal(0.0, 1.0, (1, 30)) + rng.normal(0.0, 1.0, (10, 30))
        for design in covered:
            low, high = two_level_summary(values, seed=r, n_resamples=999, design=design).ci95
            covered[design] += low <= 2.0 <= high
    assert abs(covered["crossed"] / replications - 0.95) <= _tolerance(replications), covered
    assert covered["nested"] / replications < 0.8, covered


def test_summary_fields_and_json():
    values = np.array([1.0, 2.0, 4.0, 8.0])
    s = summarize(values, n_resamples=999)
    assert s.mean == pytest.approx(3.75) and s.n == 4
    assert s.std == pytest.approx(values.std(ddof=0))  # population std, as WindowStats
    assert s.ci95[0] < s.mean < s.ci95[1]
    d = json.loads(json.dumps(s.to_dict()))
    assert d["ci95"] == list(s.ci95) and d["n"] == 4 and "p_value" not in d
    assert type(d["mean"]) is float and type(d["n"]) is int
    assert "p_value" in paired_difference(values, values[::-1]).to_dict()


def test_a_controller_minus_itself_is_exactly_zero():
    rng = np.random.default_rng(0)
    x = rng.normal(size=25)
    s = paired_difference(x, x)
    assert (s.mean, s.std, s.ci95, s.p_value) == (0.0, 0.0, (0.0, 0.0), 1.0)
    assert verdict(s) == "not separated" and not separated(s)
    learned = rng.normal(size=(3, 25))
    pairs = [(learned, learned), (learned[:1], learned[0]), (np.tile(x, (4, 1)), x)]
    for values, reference in pairs:
        for design in ("crossed", "nested"):
            s2 = paired_two_level(values, reference, design=design)
            assert (s2.mean, s2.std, s2.ci95, s2.p_value) == (0.0, 0.0, (0.0, 0.0), 1.0)


@pytest.mark.parametrize(
    "values", [[0.1], [0.1, 0.1, 0.1], [-3.7] * 50, [[0.1, 0.1], [0.1, 0.1]], [[2.5]]]
)
def test_one_value_and_constant_values_are_exact_without_warnings(values):
    x = float(np.ravel(values)[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = summarize(values) if np.ndim(values) == 1 else two_level_summary(values)
    assert (s.mean, s.std, s.ci95) == (x, 0.0, (x, x))
    assert s.n == np.size(values)


@pytest.mark.parametrize("values", [[1.0, 2.0], [0.0, 0.0, 0.0, 1.0], [5.0, 5.0, 5.0, 5.0, 6.0]])
def test_tiny_samples_and_ties_give_a_finite_interval_without_warnings(values):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = summarize(values, n_resamples=999)
    assert np.all(np.isfinite(s.ci95)) and min(values) <= s.ci95[0] <= s.ci95[1] <= max(values)


def test_one_training_seed_is_the_one_level_bootstrap():
    x = np.random.default_rng(1).lognormal(size=30)
    assert two_level_summary(x[None, :], seed=3) == summarize(x, seed=3)
    assert two_level_summary(x[None, :], seed=3, design="nested") == summarize(x, seed=3)


def test_the_same_seed_gives_the_same_result_and_another_seed_another_interval():
    rng = np.random.default_rng(2)
    x, learned = rng.exponential(size=30), rng.normal(size=(4, 30))
    assert summarize(x, seed=5) == summarize(x, seed=5)
    assert summarize(x, seed=5).ci95 != summarize(x, seed=6).ci95
    assert two_level_summary(learned, seed=5) == two_level_summary(learned, seed=5)
    assert two_level_summary(learned, seed=5).ci95 != two_level_summary(learned, seed=6).ci95
    for design in ("crossed", "nested"):
        a = paired_two_level(learned, x, seed=1, design=design)
        assert a == paired_two_level(learned, x, seed=1, design=design)


def test_a_clear_improvement_beats_the_reference_and_a_clear_loss_loses():
    rng = np.random.default_rng(3)
    reference = rng.normal(size=40)
    better = paired_difference(reference + 1.0 + 0.1 * rng.normal(size=40), reference)
    worse = paired_difference(reference - 1.0 + 0.1 * rng.normal(size=40), reference)
    noise = paired_difference(reference + rng.normal(size=40), reference)
    assert verdict(better) == "beats" and verdict(worse) == "loses to"
    assert verdict(better, higher_is_better=False) == "loses to"
    assert better.p_value is not None and better.p_value < 0.001
    assert noise.ci95[0] < 0.0 < noise.ci95[1] and verdict(noise) == "not separated"
    assert noise.p_value is not None and noise.p_value > 0.05
    learned = reference + 1.0 + rng.normal(0.0, 0.1, (3, 40))
    assert verdict(paired_two_level(learned, reference)) == "beats"
    assert verdict(summarize([5.0])) == "not separated"  # one value: no interval to speak of


def test_holm_matches_a_hand_computed_example():
    # sorted: 0.01 * 4 = 0.04; 0.02 * 3 = 0.06; 0.03 * 2 = 0.06; 0.5 * 1 = 0.5
    adjusted = holm_adjust([0.03, 0.5, 0.01, 0.02])
    np.testing.assert_allclose(adjusted, [0.06, 0.5, 0.04, 0.06])
    # monotone step-down: 0.04 * 3 = 0.12 lifts the later 0.045 * 2 = 0.09; capped at 1
    np.testing.assert_allclose(holm_adjust([0.04, 0.045, 0.9]), [0.12, 0.12, 0.9])
    np.testing.assert_allclose(holm_adjust([0.6, 0.7]), [1.0, 1.0])


def test_holm_verdicts_correct_for_several_comparisons():
    def diff(mean: float, p: float) -> Summary:
        return Summary(mean, 1.0, 20, (mean - 0.1, mean + 0.1), p)

    verdicts = holm_verdicts({"a": diff(1.0, 0.01), "b": diff(-1.0, 0.012), "c": diff(1.0, 0.04)})
    # adjusted: a 0.03, b 0.03 (0.012 * 2 = 0.024 lifted to 0.03), c 0.04
    assert verdicts == {"a": "beats", "b": "loses to", "c": "beats"}
    verdicts = holm_verdicts({"a": diff(1.0, 0.02), "c": diff(1.0, 0.06)}, alpha=0.05)
    assert verdicts == {"a": "beats", "c": "not separated"}  # adjusted: a 0.04, c 0.06
    with pytest.raises(DataError, match="not: \\['x'\\]"):
        holm_verdicts({"x": Summary(1.0, 0.0, 5, (1.0, 1.0))})


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: summarize([]), "empty"),
        (lambda: summarize([1.0, np.nan]), "non-finite"),
        (lambda: summarize([1.0, np.inf, 2.0]), "non-finite"),
        (lambda: summarize([[1.0, 2.0]]), r"shape \(n,\)"),
        (lambda: summarize(["a", "b"]), "must be numbers"),
        (lambda: two_level_summary([1.0, 2.0]), "n_training_seeds, n_initial_conditions"),
        (lambda: two_level_summary(np.zeros((2, 0))), "empty"),
        (lambda: paired_difference([1.0, 2.0], [1.0, 2.0, 3.0]), "paired per initial condition"),
        (lambda: paired_two_level(np.ones((2, 3)), [1.0, 2.0]), r"shape \(3,\) or \(2, 3\)"),
        (lambda: paired_two_level(np.ones((2, 3)), np.ones((3, 3))), r"shape \(3,\) or \(2, 3\)"),
        (lambda: holm_adjust([0.5, 1.5]), r"\[0, 1\]"),
    ],
)
def test_bad_input_raises_a_typed_error(call, match):
    with pytest.raises(DataError, match=match):
        call()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_resamples": 10}, "n_resamples"),
        ({"confidence": 1.5}, "confidence"),
        ({"design": "pooled"}, "design"),
    ],
)
def test_bad_options_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        two_level_summary(np.arange(6.0).reshape(2, 3), **kwargs)
