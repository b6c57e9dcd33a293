"""Uncertainty of evaluation results: bootstrap confidence intervals, paired differences, Holm.

Every result is a :class:`Summary`: mean, std, n and a 95 % bootstrap confidence interval of
the mean. All randomness comes from an explicit ``seed``: the same call gives the same result.

:func:`summarize` bootstraps values over initial conditions, :func:`two_level_summary` a
learned controller's values over training seeds x initial conditions; :func:`paired_difference`
and :func:`paired_two_level` summarise a controller minus a reference on the same initial
conditions, with a p-value; :func:`verdict` and :func:`holm_verdicts` (Holm-corrected over
several declared comparisons) say "beats", "loses to" or "not separated".
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symctl.errors import DataError

__all__ = [
    "Summary",
    "holm_adjust",
    "holm_verdicts",
    "paired_difference",
    "paired_two_level",
    "separated",
    "summarize",
    "two_level_summary",
    "verdict",
]

Verdict = Literal["beats", "loses to", "not separated"]
_CHUNK = 1 << 22  # resampled values held in memory at once


@dataclass(frozen=True)
class Summary:
    """Mean, std, n and bootstrap confidence interval of the mean of some values.

    Attributes
    ----------
    mean : float
        Mean of the values.
    std : float
        Population std of the values (``ddof=0``, as ``WindowStats.per_step_std``).
    n : int
        Number of values (for two levels: training seeds x initial conditions).
    ci95 : tuple of float
        Bootstrap confidence interval of the mean, ``(low, high)`` (95 % unless asked otherwise).
    p_value : float or None
        Two-sided bootstrap p-value of "the mean is 0"; set by the paired functions.
    """

    mean: float
    std: float
    n: int
    ci95: tuple[float, float]
    p_value: float | None = None

    def __post_init__(self) -> None:  # plain Python numbers, whatever numpy handed over
        for name, cast in (("mean", float), ("std", float), ("n", int)):
            object.__setattr__(self, name, cast(getattr(self, name)))
        object.__setattr__(self, "ci95", (float(self.ci95[0]), float(self.ci95[1])))
        if self.p_value is not None:
            object.__setattr__(self, "p_value", float(self.p_value))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary: plain floats and ints, ``ci95`` a list."""
        out: dict[str, Any] = {"mean": self.mean, "std": self.std, "n": self.n}
        out["ci95"] = list(self.ci95)
        if self.p_value is not None:
            out["p_value"] = self.p_value
        return out


def _check(values: ArrayLike, ndim: int, name: str) -> NDArray[np.float64]:
    try:
        x = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise DataError(f"{name} must be numbers, got {type(values).__name__}: {err}") from None
    if x.ndim != ndim:
        want = "(n,)" if ndim == 1 else "(n_training_seeds, n_initial_conditions)"
        raise DataError(f"{name} must have shape {want}, got shape {x.shape}")
    if x.size == 0:
        raise DataError(f"{name} is empty (shape {x.shape}); give at least one value")
    if not np.all(np.isfinite(x)):
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(x)))
        raise DataError(f"{name} holds {bad} non-finite value(s) (NaN or inf); drop or fix them")
    return x


def _check_options(n_resamples: int, confidence: float) -> None:
    if int(n_resamples) != n_resamples or n_resamples < 99:
        raise ValueError(f"n_resamples must be an integer >= 99, got {n_resamples!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def _chunks(n_resamples: int, width: int) -> Iterator[int]:
    """Sizes of the batches of resamples, each holding at most ``_CHUNK`` values."""
    step = max(1, _CHUNK // width)
    for start in range(0, n_resamples, step):
        yield min(step, n_resamples - start)


def _p_two_sided(below: int, above: int, n_resamples: int) -> float:
    """Two-sided p-value from the resamples at or below / at or above the null (Davison-Hinkley)."""
    return min(1.0, 2.0 * (1 + min(below, above)) / (1 + n_resamples))


def _degenerate(x: NDArray[np.float64], n_resamples: int) -> Summary | None:
    """The exact summary of one value or constant values, else None."""
    if np.any(x != x.flat[0]):
        return None
    c = float(x.flat[0])
    p = 1.0 if c == 0.0 or x.size == 1 else _p_two_sided(0, 0, n_resamples)
    return Summary(c, 0.0, int(x.size), (c, c), p)


def summarize(
    values: ArrayLike, *, seed: int = 0, n_resamples: int = 10_000, confidence: float = 0.95
) -> Summary:
    """Mean, std, n and studentized-bootstrap confidence interval of the mean.

    The interval is the studentized (bootstrap-t) one: resample the values with replacement,
    take the quantiles of ``t* = (mean* - mean) / se*`` and return
    ``(mean - t*_high se, mean - t*_low se)``. It is second-order accurate and, unlike the
    percentile and BCa intervals of ``scipy.stats.bootstrap``, keeps the nominal coverage on
    skewed data at n = 20-100: over 2,000 exponential data sets (skewness 2) the 95 %
    percentile / BCa / studentized intervals covered the mean 0.923 / 0.932 / 0.953 of the time
    at n = 30 and 0.931 / 0.933 / 0.952 at n = 40. No interval reaches it on very skewed data
    (lognormal, sigma = 1: 0.92 at n = 20, 0.93 at n = 40-100). When more than a tail's worth of
    resamples is constant (tiny n, many ties) ``t*`` is infinite there and the percentile
    interval is returned instead.

    Parameters
    ----------
    values : array_like, shape (n,)
        One value per initial condition, finite.
    seed : int
        Seed of the resampling.
    n_resamples : int
        Bootstrap resamples (at least 99).
    confidence : float
        Level of the interval stored in ``ci95``.

    Returns
    -------
    Summary
        ``std`` with ``ddof=0``. One value or constant values give ``ci95 == (x, x)`` exactly.
    """
    result = _one_level(_check(values, 1, "values"), seed, n_resamples, confidence)
    return replace(result, p_value=None)


def _one_level(x: NDArray[np.float64], seed: int, n_resamples: int, confidence: float) -> Summary:
    _check_options(n_resamples, confidence)
    exact = _degenerate(x, n_resamples)
    if exact is not None:
        return exact
    n, rng = x.size, np.random.default_rng(seed)
    mean, se = float(x.mean()), float(x.std(ddof=1)) / np.sqrt(x.size)
    means, ses = [], []
    for size in _chunks(n_resamples, n):
        xs = x[rng.integers(0, n, (size, n))]
        means.append(xs.mean(axis=1))
        ses.append(np.where(np.ptp(xs, axis=1) > 0, xs.std(axis=1, ddof=1), 0.0) / np.sqrt(n))
    m_star, se_star = np.concatenate(means), np.concatenate(ses)
    diff = m_star - mean
    t_star = np.divide(diff, se_star, out=np.zeros_like(diff), where=se_star > 0)
    t_star[(se_star == 0) & (diff != 0)] = np.copysign(np.inf, diff[(se_star == 0) & (diff != 0)])
    alpha = 1.0 - confidence
    with np.errstate(invalid="ignore"):  # quantiles between two infinite t* are NaN
        t_lo, t_hi = np.quantile(t_star, [alpha / 2, 1 - alpha / 2])
    if np.isfinite(t_lo) and np.isfinite(t_hi):
        ci = (mean - float(t_hi) * se, mean - float(t_lo) * se)
        t_obs = mean / se
        p = _p_two_sided(int(np.sum(t_star >= t_obs)), int(np.sum(t_star <= t_obs)), n_resamples)
    else:
        lo, hi = np.quantile(m_star, [alpha / 2, 1 - alpha / 2])
        ci = (float(lo), float(hi))
        p = _p_two_sided(int(np.sum(m_star <= 0)), int(np.sum(m_star >= 0)), n_resamples)
    return Summary(mean, float(x.std()), n, ci, p)


def two_level_summary(
    values: ArrayLike,
    *,
    seed: int = 0,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    design: Literal["crossed", "nested"] = "crossed",
) -> Summary:
    """Summary of a learned controller over training seeds and initial conditions.

    Two-level bootstrap of the grand mean, percentile interval: each resample draws the
    training seeds with replacement, then the initial conditions with replacement. With
    ``design="crossed"`` (the default) one draw of initial conditions is shared by all seeds of
    the resample, because the evaluation seeds, hence the initial conditions, are the same for
    every training seed; ``"nested"`` draws them anew for each resampled seed, which is right
    only when every training seed saw its own initial conditions. On crossed data with an
    initial-condition effect the nested draw is far too narrow (coverage 0.66 instead of 0.95
    at 10 seeds x 30 initial conditions). With few training seeds and a large seed effect both
    under-cover (about 0.80 at 3 seeds, 0.90 at 5): the interval cannot know what few seeds miss.

    Parameters
    ----------
    values : array_like, shape (n_training_seeds, n_initial_conditions)
        Values, finite; row ``s`` is the controller trained with seed ``s``.
    seed, n_resamples, confidence
        As in :func:`summarize`.
    design : {"crossed", "nested"}
        How initial conditions are drawn within a resample (see above).

    Returns
    -------
    Summary
        ``std`` with ``ddof=0`` over all values, ``n`` the number of values. One training seed
        gives :func:`summarize` of its row.
    """
    result = _two_level(_check(values, 2, "values"), seed, n_resamples, confidence, design)
    return replace(result, p_value=None)


def _two_level(
    v: NDArray[np.float64], seed: int, n_resamples: int, confidence: float, design: str
) -> Summary:
    if design not in ("crossed", "nested"):
        raise ValueError(f"design must be 'crossed' or 'nested', got {design!r}")
    if v.shape[0] == 1:
        return _one_level(v[0], seed, n_resamples, confidence)
    _check_options(n_resamples, confidence)
    exact = _degenerate(v, n_resamples)
    if exact is not None:
        return exact
    (n_s, n_i), rng = v.shape, np.random.default_rng(seed)
    means = []
    for size in _chunks(n_resamples, v.size):
        rows = rng.integers(0, n_s, (size, n_s, 1))
        cols = rng.integers(0, n_i, (size, 1, n_i) if design == "crossed" else (size, n_s, n_i))
        means.append(v[rows, cols].mean(axis=(1, 2)))
    m_star, alpha = np.concatenate(means), 1.0 - confidence
    lo, hi = np.quantile(m_star, [alpha / 2, 1 - alpha / 2])
    p = _p_two_sided(int(np.sum(m_star <= 0)), int(np.sum(m_star >= 0)), n_resamples)
    return Summary(float(v.mean()), float(v.std()), int(v.size), (float(lo), float(hi)), p)


def paired_difference(
    values: ArrayLike,
    reference: ArrayLike,
    *,
    seed: int = 0,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
) -> Summary:
    """Summary of ``values - reference`` per initial condition, with its bootstrap p-value.

    Parameters
    ----------
    values, reference : array_like, shape (n,)
        A controller and the reference on the same initial conditions, in the same order.
    seed, n_resamples, confidence
        As in :func:`summarize`.

    Returns
    -------
    Summary
        As :func:`summarize`; ``p_value`` from the studentized resamples, two-sided:
        ``min(1, 2 (1 + #{t* >= t}) / (1 + n_resamples))`` with the smaller tail and
        ``t = mean / se``. A controller minus itself gives 0 with ``ci95 == (0.0, 0.0)``.
    """
    x, r = _check(values, 1, "values"), _check(reference, 1, "reference")
    if x.shape != r.shape:
        raise DataError(
            f"values and reference must be paired per initial condition, got shapes "
            f"{x.shape} and {r.shape}"
        )
    return _one_level(x - r, seed, n_resamples, confidence)


def paired_two_level(
    values: ArrayLike,
    reference: ArrayLike,
    *,
    seed: int = 0,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    design: Literal["crossed", "nested"] = "crossed",
) -> Summary:
    """Two-level summary of a learned controller minus a reference on the same initial conditions.

    Parameters
    ----------
    values : array_like, shape (n_training_seeds, n_initial_conditions)
        The learned controller.
    reference : array_like, shape (n_initial_conditions,) or like ``values``
        The reference (one row is used for every training seed).
    seed, n_resamples, confidence, design
        As in :func:`two_level_summary`.

    Returns
    -------
    Summary
        :func:`two_level_summary` of the differences; ``p_value`` two-sided from the resampled
        grand means: ``min(1, 2 (1 + #{mean* <= 0 or >= 0, the smaller}) / (1 + n_resamples))``.
    """
    x = _check(values, 2, "values")
    one_row = np.ndim(reference) == 1
    r = _check(reference, 1 if one_row else 2, "reference")
    r = r[None, :] if one_row else r
    if r.shape[1:] != x.shape[1:] or r.shape[0] not in (1, x.shape[0]):
        raise DataError(
            f"reference must have shape ({x.shape[1]},) or {x.shape} to pair with values of "
            f"shape {x.shape}, got shape {np.shape(reference)}"
        )
    return _two_level(x - r, seed, n_resamples, confidence, design)


def separated(summary: Summary) -> bool:
    """Whether the confidence interval excludes 0 (always False for fewer than 2 values)."""
    low, high = summary.ci95
    return summary.n >= 2 and (low > 0.0 or high < 0.0)


def verdict(difference: Summary, *, higher_is_better: bool = True) -> Verdict:
    """The verdict of one paired difference from its interval: beats, loses to, not separated.

    For rewards (higher is better) an interval entirely above 0 means ``"beats"``; fewer than 2
    values are never separated.
    """
    if not separated(difference):
        return "not separated"
    return "beats" if (difference.mean > 0) == higher_is_better else "loses to"


def holm_adjust(p_values: ArrayLike) -> NDArray[np.float64]:
    """Holm step-down adjusted p-values, shape (k,), in the order given.

    The i-th smallest of k p-values becomes ``max_{j <= i} min(1, (k - j + 1) p_(j))``; reject
    the hypotheses whose adjusted p-value is below alpha (family-wise error at most alpha).
    """
    p = _check(p_values, 1, "p_values")
    if np.any((p < 0) | (p > 1)):
        raise DataError(f"p_values must lie in [0, 1], got {p.tolist()}")
    order = np.argsort(p, kind="stable")
    steps = np.minimum(1.0, (p.size - np.arange(p.size)) * p[order])
    adjusted = np.empty_like(p)
    adjusted[order] = np.maximum.accumulate(steps)
    return adjusted


def holm_verdicts(
    differences: Mapping[str, Summary], *, alpha: float = 0.05, higher_is_better: bool = True
) -> dict[str, Verdict]:
    """Verdicts of several declared comparisons, Holm-corrected over all of them.

    Parameters
    ----------
    differences : mapping of str to Summary
        Paired differences from :func:`paired_difference` or :func:`paired_two_level`.
    alpha : float
        Family-wise error rate.
    higher_is_better : bool
        Direction of "beats".
    """
    p_values = [s.p_value for s in differences.values() if s.p_value is not None and s.n >= 2]
    if not differences or len(p_values) < len(differences):
        missing = [name for name, s in differences.items() if s.p_value is None or s.n < 2]
        raise DataError(f"need paired differences of at least 2 values each; not: {missing}")
    adjusted = holm_adjust(p_values)
    return {
        name: "not separated"
        if p >= alpha
        else ("beats" if (s.mean > 0) == higher_is_better else "loses to")
        for (name, s), p in zip(differences.items(), adjusted, strict=True)
    }
