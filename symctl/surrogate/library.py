r"""The polynomial library :math:`\Theta` of the SINDy-C latent model.

The latent dynamics are :math:`\dot z_x = \Theta(z_x, z_u)\,\Xi` with :math:`\Theta` the row of
monomials of the latent state :math:`z_x \in \mathbb{R}^{n_x}` and the latent control
:math:`z_u \in \mathbb{R}^{n_u}`,

.. math:: \Theta_i(z_x, z_u) = \prod_{j=1}^{n_x} z_{x,j}^{P_{ij}}
          \prod_{j=1}^{n_u} z_{u,j}^{P_{i,n_x+j}},

where :math:`P` (:attr:`PolynomialLibrary.exponents`, pysindy's ``powers_``) is built from the
structure alone. Every symbolic form (names, sympy, CasADi, Jacobians) derives from :math:`P`.
"""

from __future__ import annotations

import itertools
from functools import partial
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from symctl.errors import suggest

__all__ = ["PolynomialLibrary"]

_INT_KEYS = ("n_state", "n_control", "state_degree", "control_degree")
_KEYS = (*_INT_KEYS, "cross_terms", "exponents")
_TorchPlan = tuple[list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]


def _monomials(variables: range, degrees: range, n: int) -> list[tuple[int, ...]]:
    """Exponent rows of the monomials over ``variables``, graded, each degree in itertools order."""
    return [
        tuple(np.bincount(np.array(combo, dtype=np.int64), minlength=n).tolist())
        for degree in degrees
        for combo in itertools.combinations_with_replacement(variables, degree)
    ]


class PolynomialLibrary:
    r"""Graded polynomial library of the latent state and control, without a constant term.

    The terms come in three blocks, each graded by total degree and, within a degree, in the
    order of ``itertools.combinations_with_replacement`` over its variables (state variables
    first):

    1. the state monomials of degree 1 to ``state_degree``;
    2. the control monomials of degree 1 to ``control_degree``;
    3. if ``cross_terms``, the mixed monomials (at least one state and one control factor) of
       total degree 2 to ``state_degree`` and control degree at most ``control_degree``.

    Without cross terms there are
    :math:`d = \binom{n_x + p_x}{p_x} - 1 + \binom{n_u + p_u}{p_u} - 1` terms.

    Parameters
    ----------
    n_state : int
        Latent state dimension :math:`n_x \ge 1`.
    n_control : int
        Latent control dimension :math:`n_u \ge 0`.
    state_degree : int
        Largest total degree :math:`p_x \ge 1` of the state and the mixed terms.
    control_degree : int
        Largest degree :math:`p_u` of the control terms and the control part of the mixed
        terms: at least 1 when ``n_control >= 1``; 0 is accepted only when ``n_control == 0``,
        where no value has any effect.
    cross_terms : bool
        Whether to add the mixed state-control monomials.

    Attributes
    ----------
    exponents : ndarray of int64, shape (n_terms, n_state + n_control)
        Read-only; ``exponents[i, j]`` is the power of input ``j`` (state variables first) in
        term ``i``.
    n_terms : int
        Number of terms :math:`d`.

    Examples
    --------
    >>> lib = PolynomialLibrary(n_state=2, n_control=1, state_degree=2)
    >>> lib.names()
    ['z_{x,1}', 'z_{x,2}', 'z_{x,1}^{2}', 'z_{x,1} z_{x,2}', 'z_{x,2}^{2}', 'z_{u,1}']
    """

    def __init__(
        self,
        n_state: int,
        n_control: int,
        state_degree: int = 3,
        control_degree: int = 1,
        cross_terms: bool = False,
    ) -> None:
        for name, value, low in (
            ("n_state", n_state, 1),
            ("n_control", n_control, 0),
            ("state_degree", state_degree, 1),
            ("control_degree", control_degree, 1 if n_control else 0),
        ):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"{name} must be an int; received {value!r}")
            if value < low:
                why = " when n_control >= 1" if name == "control_degree" else ""
                raise ValueError(f"{name} must be >= {low}{why}; received {value}")
        if not isinstance(cross_terms, (bool, np.bool_)):
            raise TypeError(f"cross_terms must be a bool; received {cross_terms!r}")
        self.n_state, self.n_control = int(n_state), int(n_control)
        self.state_degree, self.control_degree = int(state_degree), int(control_degree)
        self.cross_terms = bool(cross_terms)

        n_x, n = self.n_state, self.n_state + self.n_control
        rows = _monomials(range(n_x), range(1, self.state_degree + 1), n)
        rows += _monomials(range(n_x, n), range(1, self.control_degree + 1), n)
        if self.cross_terms:
            mixed = _monomials(range(n), range(2, self.state_degree + 1), n)
            rows += [r for r in mixed if sum(r[:n_x]) > 0 and 0 < sum(r[n_x:]) <= control_degree]
        exponents = np.array(rows, dtype=np.int64).reshape(len(rows), n)
        exponents.setflags(write=False)
        self.exponents: NDArray[np.int64] = exponents
        self.n_terms: int = len(rows)

        # Evaluation plan: columns 0..n-1 of a working array hold z = [z_x, z_u]; each degree
        # k >= 2 appends its terms as (a term of degree k - 1) * (one variable), so every term
        # costs one multiplication. The library is closed under dropping a term's last factor,
        # so each parent has a column. Finally the columns are picked in library order.
        column = {tuple(np.eye(n, dtype=np.int64)[j]): j for j in range(n)}
        degrees = exponents.sum(axis=1)
        self._levels: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []
        for degree in range(2, int(degrees.max()) + 1):
            parents, factors = [], []
            for row in exponents[degrees == degree]:
                last = int(np.flatnonzero(row)[-1])
                parent = row.copy()
                parent[last] -= 1
                parents.append(column[tuple(parent)])
                factors.append(last)
                column[tuple(row)] = len(column)
            self._levels.append((np.array(parents, np.int64), np.array(factors, np.int64)))
        self._output = np.array([column[tuple(row)] for row in exponents])
        self._torch_plans: dict[torch.device, _TorchPlan] = {}

    def __repr__(self) -> str:
        args = ", ".join(f"{key}={getattr(self, key)!r}" for key in _KEYS[:-1])
        return f"{type(self).__name__}({args})"

    def names(self, state: str = "z_{{x,{}}}", control: str = "z_{{u,{}}}") -> list[str]:
        """LaTeX names of the terms.

        Factors appear in variable order, separated by a space, with the power as ``^{k}``
        when it is not 1: ``"z_{x,1}^{2} z_{x,2}"``.

        Parameters
        ----------
        state, control : str
            Format strings of one state and one control variable, given the 1-based index.

        Returns
        -------
        list of str, length n_terms
        """
        variables = [state.format(j + 1) for j in range(self.n_state)]
        variables += [control.format(j + 1) for j in range(self.n_control)]
        return [
            " ".join(
                v if k == 1 else f"{v}^{{{k}}}" for v, k in zip(variables, row, strict=True) if k
            )
            for row in self.exponents.tolist()
        ]

    def _check(self, shape_x: tuple[int, ...], shape_u: tuple[int, ...]) -> None:
        last_x, last_u = tuple(shape_x[-1:]), tuple(shape_u[-1:])  # () for a 0-d input
        if last_x != (self.n_state,) or last_u != (self.n_control,) or shape_x[:-1] != shape_u[:-1]:
            raise ValueError(
                f"expected z_x of shape (..., {self.n_state}) and z_u of shape "
                f"(..., {self.n_control}) with the same leading dimensions; received "
                f"{tuple(shape_x)} and {tuple(shape_u)}"
            )

    def __call__(self, z_x: torch.Tensor, z_u: torch.Tensor) -> torch.Tensor:
        r"""Evaluate the library in torch, differentiably.

        Parameters
        ----------
        z_x : Tensor, shape (..., n_state)
            Latent states.
        z_u : Tensor, shape (..., n_control)
            Latent controls, with the leading shape and floating dtype of ``z_x``.

        Returns
        -------
        Tensor, shape (..., n_terms)
            :math:`\Theta(z_x, z_u)`, on the device and in the dtype of the inputs.
        """
        self._check(z_x.shape, z_u.shape)
        if z_x.dtype != z_u.dtype or not z_x.is_floating_point():
            raise TypeError(
                f"expected z_x and z_u of one floating dtype; received {z_x.dtype} and {z_u.dtype}"
            )
        levels, output = self._torch_plan(z_x.device)
        z = torch.cat((z_x, z_u), dim=-1)
        for parents, factors in levels:
            z = torch.cat((z, z.index_select(-1, parents) * z.index_select(-1, factors)), dim=-1)
        return z.index_select(-1, output)

    def _torch_plan(self, device: torch.device) -> _TorchPlan:
        """The evaluation plan as index tensors on ``device``, built once per device."""
        if device not in self._torch_plans:
            tensor = partial(torch.as_tensor, device=device)
            levels = [(tensor(parents), tensor(factors)) for parents, factors in self._levels]
            self._torch_plans[device] = (levels, tensor(self._output))
        return self._torch_plans[device]

    def evaluate_numpy(self, z_x: ArrayLike, z_u: ArrayLike) -> NDArray[np.floating]:
        r"""Evaluate the library in numpy.

        Parameters
        ----------
        z_x : array_like, shape (..., n_state)
            Latent states.
        z_u : array_like, shape (..., n_control)
            Latent controls, with the leading shape of ``z_x``.

        Returns
        -------
        ndarray, shape (..., n_terms)
            :math:`\Theta(z_x, z_u)`, in the floating dtype of the inputs (float64 for
            integer inputs).
        """
        x, u = np.asarray(z_x), np.asarray(z_u)
        self._check(x.shape, u.shape)
        z = np.concatenate((x, u), axis=-1, dtype=np.result_type(x.dtype, u.dtype, np.float16))
        for parents, factors in self._levels:  # the same products in the same order as torch
            z = np.concatenate((z, z[..., parents] * z[..., factors]), axis=-1)
        return z[..., self._output]

    def energy_constraints(self) -> NDArray[np.float64]:
        r"""The linear conditions on :math:`\Xi` under which its quadratic state part keeps energy.

        Write the map as :math:`z_x' = \Theta(z_x, z_u)\,\Xi = \dots + q(z_x)` with
        :math:`q` its pure state-quadratic terms. :math:`z_x^\top q(z_x)` is a cubic form, and
        it vanishes for every :math:`z_x` exactly when each cubic monomial's coefficient does:
        for a cubic monomial :math:`c` the sum of :math:`\Xi_{m a}` over the quadratic state
        terms :math:`m` and the columns :math:`a` with :math:`z^m z_a = z^c`. Then :math:`q`
        moves energy between the coordinates and neither adds nor removes any, as advection
        does in Burgers' and the Navier-Stokes equations on a domain it does not cross; the
        linear and actuator terms are left free (diffusion and forcing change the energy).

        Returns
        -------
        ndarray of float64, shape (n_cubic, n_terms * n_state)
            Row ``c`` holds the coefficients of cubic state monomial ``c`` (graded order) in
            :math:`z_x^\top q(z_x)` over ``Xi.reshape(-1)`` (row-major): ``C @ xi.ravel() =
            0`` is the condition. No row without quadratic state terms
            (``state_degree < 2``).

        Examples
        --------
        >>> lib = PolynomialLibrary(n_state=2, n_control=0, state_degree=2, control_degree=0)
        >>> lib.energy_constraints().shape  # z1^3, z1^2 z2, z1 z2^2, z2^3 over 5 x 2 entries
        (4, 10)
        """
        n_x = self.n_state
        state, control = self.exponents[:, :n_x], self.exponents[:, n_x:]
        quadratic = np.flatnonzero((state.sum(1) == 2) & (control.sum(1) == 0))
        cubic = {row: i for i, row in enumerate(_monomials(range(n_x), range(3, 4), n_x))}
        rows = np.zeros((len(cubic) if len(quadratic) else 0, self.n_terms * n_x))
        for m in quadratic:
            for a in range(n_x):
                product = state[m].copy()
                product[a] += 1
                rows[cubic[tuple(product.tolist())], m * n_x + a] = 1.0
        return rows

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: the constructor arguments and the exponent table.

        Returns
        -------
        dict
            Keys ``n_state``, ``n_control``, ``state_degree``, ``control_degree``,
            ``cross_terms`` and ``exponents`` (nested lists of int, shape (n_terms, n)).
        """
        data: dict[str, Any] = {key: getattr(self, key) for key in _KEYS[:-1]}
        data["exponents"] = self.exponents.tolist()
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolynomialLibrary:
        """Rebuild a library from :meth:`to_dict` and check its stored exponent table.

        Parameters
        ----------
        data : dict
            Exactly the keys written by :meth:`to_dict`.

        Returns
        -------
        PolynomialLibrary

        Raises
        ------
        ValueError
            On an unknown or missing key, an argument of the wrong type or value, or stored
            exponents that differ from the rebuilt library's.
        """
        unknown = [key for key in data if key not in _KEYS]
        if unknown:
            raise ValueError(
                f"unknown key {unknown[0]!r} in {cls.__name__} data"
                f"{suggest(unknown[0], _KEYS)}; known: {', '.join(_KEYS)}"
            )
        missing = [key for key in _KEYS if key not in data]
        if missing:
            raise ValueError(f"{cls.__name__} data lacks the key(s) {', '.join(missing)}")
        try:
            library = cls(**{key: data[key] for key in _KEYS[:-1]})
        except TypeError as error:
            raise ValueError(f"invalid PolynomialLibrary data: {error}") from error
        try:
            stored = np.asarray(data["exponents"])
        except ValueError:  # a ragged table
            stored = np.asarray(data["exponents"], dtype=object)
        if stored.dtype.kind not in "iu" or stored.shape != library.exponents.shape:
            raise ValueError(
                f"stored exponents must be a table of ints of shape {library.exponents.shape} "
                f"for {library!r}; received {np.shape(stored)} of {stored.dtype}"
            )
        bad = np.flatnonzero((stored != library.exponents).any(axis=1))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"stored exponents differ from those of {library!r} in {bad.size} term(s), "
                f"first term {i}: stored {stored[i].tolist()}, rebuilt "
                f"{library.exponents[i].tolist()}; the data was edited or written in another order"
            )
        return library
