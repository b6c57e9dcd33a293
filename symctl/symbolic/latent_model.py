r"""The sparse latent model as data: the single source of its equations and functions.

A :class:`LatentModel` is the exponent table of the polynomial library (pysindy's
``powers_[i, j]``: exponent of input ``j`` in term ``i``, the inputs being ``z_x`` then
``z_u``) and the masked coefficients ``Xi`` of shape ``(d, n_state)``:

.. math:: z_{x,j}(t+1) = \sum_i \Xi_{ij} \prod_k w_k(t)^{E_{ik}}, \qquad
          w = (z_x, z_u).

sympy expressions, LaTeX and text (:mod:`symctl.symbolic.expressions`) and CasADi functions
(:mod:`symctl.symbolic.to_casadi`) are all built from it, never from strings.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FORMAT", "LatentModel", "LatentModelError"]

FORMAT, FORMAT_VERSION = "symctl-latent-model", 1
_KEYS = (
    "format",
    "format_version",
    "n_state",
    "n_control",
    "exponents",
    "coefficients",
    "active_terms",
    "provenance",
)


class LatentModelError(ValueError):
    """A latent model's data (``latent_model.json``) is malformed or of another version."""


@dataclass(frozen=True, eq=False)
class LatentModel:
    """Exponent table, coefficients and provenance of a latent SINDy-C model.

    Attributes
    ----------
    exponents : ndarray of int, shape (d, n_state + n_control)
    coefficients : ndarray of float, shape (d, n_state)
        The coefficients the model uses (zero where a term is removed).
    n_state, n_control : int
    provenance : dict
        Free JSON data: the run, the threshold, errors of the sparse and the dense model.
    """

    exponents: NDArray[np.int64]
    coefficients: NDArray[np.float64]
    n_state: int
    n_control: int
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        e = np.array(self.exponents, dtype=np.int64)
        c = np.array(self.coefficients, dtype=np.float64)
        if e.ndim != 2 or e.shape[1] != self.n_state + self.n_control or np.any(e < 0):
            raise ValueError(
                f"exponents must be non-negative integers of shape (d, {self.n_state} + "
                f"{self.n_control}), got {e.shape}"
            )
        if c.shape != (len(e), self.n_state) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"coefficients must be finite of shape ({len(e)}, {self.n_state}), got {c.shape}"
            )
        e.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "exponents", e)
        object.__setattr__(self, "coefficients", c)

    @classmethod
    def from_model(cls, model: Any, **provenance: Any) -> LatentModel:
        """The latent model of a fitted :class:`~symctl.surrogate.model.AESINDyC`."""
        library = model.library
        return cls(
            exponents=np.asarray(library.exponents),
            coefficients=model.coefficients.detach().double().numpy(),
            n_state=library.n_state,
            n_control=library.n_control,
            provenance=provenance,
        )

    @property
    def n_terms(self) -> int:
        """Number of library terms ``d``."""
        return len(self.exponents)

    @property
    def active_terms(self) -> int:
        """Number of non-zero coefficients."""
        return int(np.count_nonzero(self.coefficients))

    @property
    def conserved_states(self) -> tuple[int, ...]:
        r"""The state coordinates that keep themselves: :math:`z_j' = z_j + c_j(z_u)`.

        Exactly (bitwise): the coefficient of :math:`z_j` in its own update is 1 and every
        other term of the update that holds a state variable is 0, so only the controls move
        :math:`z_j`. At a command whose control terms vanish every value of :math:`z_j` is
        an equilibrium coordinate: the equilibria form a family along it, with an
        eigenvalue exactly 1.
        """
        state, control = self.exponents[:, : self.n_state], self.exponents[:, self.n_state :]
        kept = []
        for j in range(self.n_state):
            itself = (state[:, j] == 1) & (state.sum(1) == 1) & (control.sum(1) == 0)
            others = (state.sum(1) > 0) & ~itself
            column = self.coefficients[:, j]
            if np.all(column[itself] == 1.0) and itself.sum() == 1 and not column[others].any():
                kept.append(j)
        return tuple(kept)

    def theta(self, z_x: ArrayLike, z_u: ArrayLike) -> NDArray[np.float64]:
        """Library values ``(..., d)`` at latent states ``(..., n_state)`` and controls."""
        w = np.concatenate([np.asarray(z_x, np.float64), np.asarray(z_u, np.float64)], axis=-1)
        return np.prod(w[..., None, :] ** self.exponents, axis=-1)

    def step(self, z_x: ArrayLike, z_u: ArrayLike) -> NDArray[np.float64]:
        """The next latent states ``(..., n_state)``."""
        return self.theta(z_x, z_u) @ self.coefficients

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (floats are written with full precision by ``json``)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "n_state": self.n_state,
            "n_control": self.n_control,
            "exponents": self.exponents.tolist(),
            "coefficients": self.coefficients.tolist(),
            "active_terms": self.active_terms,
            "provenance": self.provenance,
        }

    def to_json(self) -> str:
        """The model as JSON text (a round trip through :meth:`from_json` is exact)."""
        return json.dumps(self.to_dict(), indent=1, allow_nan=False)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LatentModel:
        """Rebuild from :meth:`to_dict`.

        Raises
        ------
        LatentModelError
            For another format or version, an unknown or missing key, or a value of the
            wrong type, shape or range.
        """
        if not isinstance(data, dict):
            raise LatentModelError(f"a latent model is a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT or data.get("format_version") != FORMAT_VERSION:
            raise LatentModelError(f"not a {FORMAT} of version {FORMAT_VERSION}")
        unknown = set(data) - set(_KEYS)
        if unknown:
            raise LatentModelError(f"unknown keys in a latent model: {sorted(unknown)}")
        missing = [k for k in _KEYS[2:6] if k not in data]
        if missing:
            raise LatentModelError(f"a latent model needs the keys {missing}")
        n_state, n_control = data["n_state"], data["n_control"]
        for name, value, low in (("n_state", n_state, 1), ("n_control", n_control, 0)):
            if type(value) is not int or value < low:
                raise LatentModelError(f"{name} must be an integer >= {low}, got {value!r}")
        provenance = data.get("provenance", {})
        if not isinstance(provenance, dict):
            raise LatentModelError("provenance must be a JSON object")
        exponents = _table("exponents", data["exponents"], "iu")
        coefficients = _table("coefficients", data["coefficients"], "iuf")
        try:
            model = cls(
                exponents=exponents.astype(np.int64),
                coefficients=coefficients.astype(np.float64),
                n_state=n_state,
                n_control=n_control,
                provenance=dict(provenance),
            )
        except ValueError as err:
            raise LatentModelError(str(err)) from None
        if "active_terms" in data and data["active_terms"] != model.active_terms:
            raise LatentModelError("active_terms does not match the coefficients")
        return model

    @classmethod
    def from_json(cls, text: str | bytes) -> LatentModel:
        """Read :meth:`to_json` output.

        Raises
        ------
        LatentModelError
            If ``text`` is not JSON (NaN and infinity are refused) or not a latent model.
        """
        try:
            data = json.loads(text, parse_constant=_no_constant)
        except (ValueError, RecursionError) as err:  # JSON and UTF-8 errors are ValueErrors
            raise LatentModelError(f"not a JSON latent model: {err}") from None
        return cls.from_dict(data)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LatentModel):
            return NotImplemented
        return (
            np.array_equal(self.exponents, other.exponents)
            and np.array_equal(self.coefficients, other.coefficients)
            and (self.n_state, self.n_control) == (other.n_state, other.n_control)
            and self.provenance == other.provenance
        )

    __hash__ = None  # type: ignore[assignment]


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _table(name: str, value: Any, kinds: str) -> NDArray[Any]:
    """``value`` as a 2-d numeric array whose dtype kind is one of ``kinds``, or raise."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError, OverflowError) as err:  # a ragged table, ...
        raise LatentModelError(f"{name} must be a table of numbers: {err}") from None
    if a.ndim != 2 and a.size:
        raise LatentModelError(f"{name} must be a 2-d table, got shape {a.shape}")
    if a.size and a.dtype.kind not in kinds:
        raise LatentModelError(f"{name} must hold {'integers' if kinds == 'iu' else 'numbers'}")
    if a.dtype.kind == "u" and a.size and a.max() > np.iinfo(np.int64).max:
        raise LatentModelError(f"{name} holds a value beyond int64")
    return a.reshape(len(a), -1) if a.size else a.reshape(0, 0)
