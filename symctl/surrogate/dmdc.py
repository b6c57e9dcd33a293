r"""Dynamic mode decomposition with control (DMDc) on POD coordinates, by least squares.

The linear reference model of Proctor, Brunton and Kutz (2016), "Dynamic mode decomposition
with control", SIAM J. Appl. Dyn. Syst. 15(1). From transitions :math:`(x_j, u_j, x'_j)`,
``j = 1 .. m``, with the snapshots as the columns of :math:`X` (``n_obs x m``):

1. centre on the mean of the observations, :math:`\bar x = \frac1m \sum_j x_j`;
2. the POD basis :math:`\Phi` (``n_obs x r``) is the first ``r`` left singular vectors of
   the centred :math:`X - \bar x \mathbf 1^\top`;
3. the latent state is :math:`z = \Phi^\top (x - \bar x)`, decoded by
   :math:`x \approx \bar x + \Phi z`;
4. :math:`[A\ B\ c]` solve the least-squares problem
   :math:`\min \sum_j \lVert z'_j - A z_j - B u_j - c\rVert^2` (plus
   ``ridge`` :math:`\lVert [A\ B] \rVert_F^2`), with :math:`z'_j = \Phi^\top (x'_j - \bar x)`.

The offset :math:`c` (``affine=True``, the default) is what centring costs: for data of
:math:`x' = F x + G u` seen through a linear map, the centred coordinates obey
:math:`z' = \tilde F z + \tilde G u + \tilde c` with :math:`\tilde c = T (F - I) \bar x`
(``T`` the change of basis), which is zero only when the data's mean is a fixed point at
zero action. With the offset, data of such a system of rank ``r`` are fitted exactly;
``affine=False`` is the plain form :math:`z' \approx A z + B u`.

``centre=False`` skips step 1 (:math:`\bar x = 0`, the POD of the raw snapshots, as Proctor
et al. fit it): the latent origin is then the zero observation, so where zero is the
equilibrium of zero action (Burgers' zero field, the cavity at rest) the plain form has no
offset to miss and the model is a linear latent system a controller can take as it is
(:func:`symctl.control.dmdc.dmdc_plant`).

Observations and actions are given as rows, ``(m, n_obs)`` and ``(m, n_actions)``, as a
:class:`~symctl.data.TransitionBuffer` holds them (:math:`X` is their transpose);
:meth:`DMDc.from_buffer` fits a buffer in one call.

Examples
--------
>>> rng = np.random.default_rng(0)
>>> x = rng.standard_normal((50, 3))
>>> u = rng.standard_normal((50, 1))
>>> model = DMDc(rank=3).fit(x, u, 0.5 * x + u)
>>> bool(np.allclose(model.decode(model.step(model.encode(x), u)), 0.5 * x + u))
True
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symctl.data.buffer import TransitionBuffer
from symctl.errors import ActionError, DataError, NotFittedError, ObservationError

__all__ = ["DMDc"]

Array = NDArray[np.float64]


def _rows(name: str, value: ArrayLike, width: int | None, error: type[ValueError]) -> Array:
    """``value`` as a finite float64 array ``(n, width)``, or ``error`` saying what was wrong."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise error(f"{name} must be a numeric array: {err}") from None
    expected = "(n, n_features)" if width is None else f"(n, {width})"
    if a.ndim != 2 or (width is not None and a.shape[1] != width):
        raise error(f"{name} must have shape {expected}, got {a.shape}")
    bad = np.argwhere(~np.isfinite(a))
    if len(bad):
        i = tuple(int(j) for j in bad[0])
        raise error(f"{name} must be finite, got {a[i]} at index {i}")
    return a


def _batch(name: str, value: ArrayLike, width: int, error: type[ValueError]) -> tuple[Array, bool]:
    """Rows ``(B, width)`` of one vector ``(width,)`` or a batch; whether it was one vector."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise error(f"{name} must be a numeric array: {err}") from None
    single = a.ndim == 1
    return _rows(name, a[None] if single else a, width, error), single


class DMDc:
    r"""DMDc on the leading POD coordinates of the observations (module docstring).

    Parameters
    ----------
    rank : int
        Latent dimension ``r``: the number of POD modes kept, ``>= 1``.
    ridge : float, default 0
        Tikhonov weight on ``[A B]`` in the least-squares fit (not on the offset); 0 is plain
        least squares. It is not scale-invariant: latent states and actions enter in their
        own units.
    affine : bool, default True
        Fit the offset ``c`` of the centred coordinates; ``False`` fixes it at zero.
    centre : bool, default True
        Centre the snapshots on their mean before the POD; ``False`` takes the raw snapshots
        (``mean`` is then zero).

    Attributes
    ----------
    mean : ndarray, shape (n_obs,)
        The observations' mean :math:`\bar x` (zero without ``centre``).
    basis : ndarray, shape (n_obs, rank)
        The POD basis :math:`\Phi`, orthonormal columns.
    singular_values : ndarray, shape (min(m, n_obs),)
        All singular values of the centred observations, largest first.
    A : ndarray, shape (rank, rank)
    B : ndarray, shape (rank, n_actions)
    c : ndarray, shape (rank,)
        The latent model ``z' = A z + B u + c`` (``c`` zero without ``affine``).
    residual : float
        Root-mean-square one-step residual of the latent fit on its data.
    """

    mean: Array
    basis: Array
    singular_values: Array
    A: Array
    B: Array
    c: Array
    residual: float

    def __init__(
        self, rank: int, ridge: float = 0.0, affine: bool = True, centre: bool = True
    ) -> None:
        if isinstance(rank, bool) or not isinstance(rank, int | np.integer) or rank < 1:
            raise ValueError(f"rank must be an integer >= 1, got {rank!r}")
        if not (isinstance(ridge, int | float) and np.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge must be a finite number >= 0, got {ridge!r}")
        self.rank, self.ridge, self.affine = int(rank), float(ridge), bool(affine)
        self.centre = bool(centre)

    def __repr__(self) -> str:
        fitted = "" if self.is_fitted else ", unfitted"
        settings = f"rank={self.rank}, ridge={self.ridge}, affine={self.affine}"
        return f"DMDc({settings}, centre={self.centre}{fitted})"

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` has run."""
        return hasattr(self, "A")

    @property
    def n_obs(self) -> int:
        """Width of an observation."""
        self._check_fitted()
        return len(self.mean)

    @property
    def n_actions(self) -> int:
        """Width of an action."""
        self._check_fitted()
        return self.B.shape[1]

    # -- fitting -----------------------------------------------------------------------------

    def fit(
        self, observations: ArrayLike, actions: ArrayLike, next_observations: ArrayLike
    ) -> DMDc:
        """Fit the POD basis and the latent model to transitions; returns ``self``.

        Parameters
        ----------
        observations : array_like, shape (m, n_obs)
            ``x_j``, one transition per row.
        actions : array_like, shape (m, n_actions)
            ``u_j``.
        next_observations : array_like, shape (m, n_obs)
            ``x'_j``.

        Raises
        ------
        DataError
            If a shape is wrong or the row counts differ, a value is NaN or infinite, there
            are fewer transitions than unknowns per latent row (``rank + n_actions`` plus 1
            with ``affine``), or ``rank`` exceeds the width of the observations or the
            numerical rank of the (centred) observations.
        """
        x = _rows("observations", observations, None, DataError)
        n_obs = x.shape[1]
        u = _rows("actions", actions, None, DataError)
        x_next = _rows("next_observations", next_observations, n_obs, DataError)
        m = len(x)
        if len(u) != m or len(x_next) != m:
            raise DataError(
                "observations, actions and next_observations need one row per transition, got "
                f"{m}, {len(u)} and {len(x_next)} rows"
            )
        unknowns = self.rank + u.shape[1] + int(self.affine)
        if m < unknowns:
            raise DataError(
                f"a rank-{self.rank} DMDc with {u.shape[1]} actions has {unknowns} unknowns per "
                f"latent row: it needs at least that many transitions, got {m}"
            )
        if self.rank > n_obs:
            raise DataError(f"rank ({self.rank}) must not exceed n_obs ({n_obs})")
        mean = x.mean(axis=0) if self.centre else np.zeros(n_obs)
        left, sv, _ = np.linalg.svd((x - mean).T, full_matrices=False)  # X is (n_obs, m)
        tol = max(x.shape) * np.finfo(np.float64).eps * (sv[0] if len(sv) else 0.0)
        numerical = int(np.sum(sv > tol))
        if self.rank > numerical:
            raise DataError(
                f"rank ({self.rank}) exceeds the numerical rank of the observations "
                f"({numerical} of {m} transitions x {n_obs} features): choose rank <= {numerical}"
            )
        basis = left[:, : self.rank]
        z, z_next = (x - mean) @ basis, (x_next - mean) @ basis
        coef = self._solve(np.c_[z, u, np.ones((m, 1))] if self.affine else np.c_[z, u], z_next)
        self.mean, self.basis, self.singular_values = mean, basis, sv
        n_control = u.shape[1]
        self.A = coef[: self.rank].T.copy()
        self.B = coef[self.rank : self.rank + n_control].T.copy()
        self.c = coef[-1].copy() if self.affine else np.zeros(self.rank)
        fitted = z @ self.A.T + u @ self.B.T + self.c
        self.residual = float(np.sqrt(np.mean((z_next - fitted) ** 2)))
        return self

    def _solve(self, regressors: Array, targets: Array) -> Array:
        """Least squares ``regressors @ coef ~ targets``, ``ridge`` on the first rows of coef."""
        if self.ridge == 0:
            return np.asarray(np.linalg.lstsq(regressors, targets, rcond=None)[0], np.float64)
        n = regressors.shape[1]
        penalised = n - int(self.affine)  # the rows of A and B, not the offset's
        extra = np.zeros((penalised, n))
        extra[:, :penalised] = np.sqrt(self.ridge) * np.eye(penalised)
        stacked = np.vstack([regressors, extra])
        padded = np.vstack([targets, np.zeros((penalised, targets.shape[1]))])
        return np.asarray(np.linalg.lstsq(stacked, padded, rcond=None)[0], np.float64)

    @classmethod
    def from_buffer(
        cls,
        buffer: TransitionBuffer,
        rank: int,
        ridge: float = 0.0,
        affine: bool = True,
        centre: bool = True,
    ) -> DMDc:
        """A DMDc fitted to every transition of a buffer (warm-up and on-policy alike).

        Parameters
        ----------
        buffer : TransitionBuffer
            Its ``observations``, ``actions`` and ``next_observations``.
        rank, ridge, affine, centre
            As for :class:`DMDc`.
        """
        if not isinstance(buffer, TransitionBuffer):
            raise TypeError(f"buffer must be a TransitionBuffer, got {type(buffer).__name__}")
        if len(buffer) == 0:
            raise DataError("cannot fit a DMDc to an empty buffer")
        model = cls(rank, ridge, affine, centre)
        return model.fit(buffer.observations, buffer.actions, buffer.next_observations)

    # -- maps --------------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError("this DMDc is not fitted yet; call fit(...) or from_buffer(...)")

    def encode(self, observations: ArrayLike) -> Array:
        """Latent states ``(B, rank)`` of observations ``(B, n_obs)`` (or one, ``(n_obs,)``).

        Raises
        ------
        ObservationError
            If the width is not ``n_obs`` or a value is not finite.
        """
        self._check_fitted()
        x, single = _batch("observations", observations, self.n_obs, ObservationError)
        z = (x - self.mean) @ self.basis
        return z[0] if single else z

    def decode(self, z: ArrayLike) -> Array:
        """Observations ``(B, n_obs)`` of latent states ``(B, rank)`` (or one, ``(rank,)``).

        Raises
        ------
        DataError
            If the width is not ``rank`` or a value is not finite.
        """
        self._check_fitted()
        states, single = _batch("latent states", z, self.rank, DataError)
        x = self.mean + states @ self.basis.T
        return x[0] if single else x

    def step(self, z: ArrayLike, u: ArrayLike) -> Array:
        """The next latent states ``A z + B u + c``, shape ``(B, rank)`` (or ``(rank,)``).

        Parameters
        ----------
        z : array_like, shape (B, rank) or (rank,)
        u : array_like, shape (B, n_actions) or (n_actions,)

        Raises
        ------
        DataError, ActionError
            If ``z`` or ``u`` has a wrong width or is not finite, or their batches differ.
        """
        self._check_fitted()
        states, single = _batch("latent states", z, self.rank, DataError)
        actions, _ = _batch("actions", u, self.n_actions, ActionError)
        if len(actions) != len(states):
            raise ActionError(
                f"one action per latent state expected: got {len(actions)} actions for "
                f"{len(states)} states"
            )
        nxt = states @ self.A.T + actions @ self.B.T + self.c
        return nxt[0] if single else nxt

    def rollout(self, z: ArrayLike, actions: ArrayLike) -> Array:
        """Latent states after each of ``H`` steps, shape ``(B, H, rank)``.

        Parameters
        ----------
        z : array_like, shape (B, rank)
            Initial latent states.
        actions : array_like, shape (B, H, n_actions)
            The actions of the ``H`` steps.
        """
        self._check_fitted()
        states, _ = _batch("latent states", z, self.rank, DataError)
        u = np.asarray(actions, dtype=np.float64)
        if u.ndim != 3 or u.shape[0] != len(states) or u.shape[2] != self.n_actions:
            raise ActionError(
                f"actions must have shape ({len(states)}, H, {self.n_actions}), got {u.shape}"
            )
        out = np.empty((len(states), u.shape[1], self.rank))
        for k in range(u.shape[1]):
            states = self.step(states, u[:, k])
            out[:, k] = states
        return out

    def eigenvalues(self) -> NDArray[np.complex128]:
        """Eigenvalues of ``A``: the discrete-time poles of the latent model."""
        self._check_fitted()
        return np.linalg.eigvals(self.A).astype(np.complex128)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: settings, fit residual and the model's poles."""
        self._check_fitted()
        poles = self.eigenvalues()
        return {
            "rank": self.rank,
            "ridge": self.ridge,
            "affine": self.affine,
            "centre": self.centre,
            "residual": self.residual,
            "energy": float(
                np.sum(self.singular_values[: self.rank] ** 2)
                / max(float(np.sum(self.singular_values**2)), 1e-300)
            ),
            "eigenvalues": [[float(p.real), float(p.imag)] for p in poles],
        }
