"""Small numeric helpers of the control modules: eigenvalues and JSON-safe numbers."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def _num(x: float | None) -> float | None:
    """A finite float, or ``None`` (JSON has no NaN or infinity)."""
    return None if x is None or not np.isfinite(x) else float(x)


def _list(a: ArrayLike | None) -> Any:
    """Nested lists of floats, non-finite entries as ``None``."""
    if a is None:
        return None
    arr = np.asarray(a, np.float64)
    out = arr.astype(object)
    out[~np.isfinite(arr)] = None
    return out.tolist()


def _eig_list(values: ComplexArray | None) -> list[list[float | None]] | None:
    """Eigenvalues as ``[[re, im], ...]``."""
    if values is None:
        return None
    return [[_num(v.real), _num(v.imag)] for v in values]


def _eigenvalues(a: Array) -> ComplexArray:
    """Eigenvalues sorted by decreasing modulus, then real and imaginary part."""
    values = np.linalg.eigvals(a).astype(np.complex128)
    order = np.lexsort((values.imag, values.real, -np.abs(values)))
    return values[order]


def _radius(values: ComplexArray) -> float:
    return float(np.max(np.abs(values))) if len(values) else 0.0


# -- the latent region -----------------------------------------------------------------------
