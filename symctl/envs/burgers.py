r"""Batched pseudo-spectral solver of the forced viscous Burgers equation (physics only).

.. math::

    \partial_t x = \nu\, \partial_{xx} x - \partial_\xi \bigl(\tfrac12 x^2\bigr)
                   + \sum_{i=1}^{m} b_i(\xi)\, u_i(t),
    \qquad \xi \in [0, L) \text{ periodic},

with indicator actuators :math:`b_i` and the control held constant over one control step. The
scheme is the one of ControlGym's ``BurgersEnv``: Fourier collocation on ``n_grid`` points,
the nonlinear term dealiased by the 3/2 rule, and ETDRK4 (Cox--Matthews) whose coefficients
are evaluated by the contour integrals of Kassam & Trefethen (2005, SIAM J. Sci. Comput. 26,
1214), 32 points on a circle of radius one. Everything here acts on a batch of ``B``
independent systems in one call; there is no Gymnasium import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from torch import Tensor

__all__ = ["BurgersSolver", "actuator_shapes", "bell", "sech", "uniform"]

Array = NDArray[np.float64]

_DEALIAS = 3 / 2  # the 3/2 rule: products are formed on a grid 3/2 times finer
TORCH_MIN_BATCH = 32  # from this batch size on, backend="auto" uses torch's FFT


def actuator_shapes(n_grid: int, n_actuators: int, width: float) -> Array:
    """Indicator functions of the actuators on the grid.

    Actuator ``i`` is centred at ``(i + 1/2) / n_actuators`` of the domain and covers
    ``width`` of it (grid indices are truncated as in ControlGym, so with 256 points, 8
    actuators and width 0.125 actuator ``i`` covers indices ``32 i, ..., 32 i + 31``).

    Parameters
    ----------
    n_grid : int
        Number of grid points.
    n_actuators : int
        Number of actuators.
    width : float
        Width of one actuator as a fraction of the domain; ``width * n_actuators <= 1``.

    Returns
    -------
    ndarray, shape (n_grid, n_actuators)
        Column ``i`` is 1 inside actuator ``i`` and 0 elsewhere.
    """
    if not 0 < width * n_actuators <= 1:
        raise ValueError(
            f"actuators must fit in the domain: width * n_actuators = {width * n_actuators} "
            "must lie in (0, 1]"
        )
    shapes = np.zeros((n_grid, n_actuators))
    spacing = n_grid // n_actuators
    half = 0.5 * width * n_grid
    for i in range(n_actuators):
        centre = int((0.5 + i) * spacing)
        shapes[int(centre - half) : int(centre + half), i] = 1.0
    return shapes


class BurgersSolver:
    r"""ETDRK4 pseudo-spectral solver of the forced Burgers equation for a batch of systems.

    Parameters
    ----------
    nu : float
        Viscosity :math:`\nu > 0`.
    n_grid : int
        Number of grid points (even).
    length : float
        Length of the periodic domain.
    n_actuators : int
        Number of indicator actuators.
    actuator_width : float
        Width of one actuator as a fraction of the domain.
    control_dt : float
        Duration of one control step (the action is held over it).
    n_substeps : int
        ETDRK4 steps per control step; the integration step is ``control_dt / n_substeps``.
    contour_points : int
        Points of the contour integral that evaluates the ETDRK4 coefficients.
    backend : {"auto", "numpy", "torch"}
        Array library of the FFTs. numpy has the lower per-call overhead and wins for small
        batches; torch's FFT is about twice as fast for large ones. ``"auto"`` takes torch
        from ``TORCH_MIN_BATCH`` systems on. Both give the same numbers to rounding (~1e-16).

    Attributes
    ----------
    grid : ndarray, shape (n_grid,)
        Collocation points ``j * length / n_grid``.
    actuators : ndarray, shape (n_grid, n_actuators)
        Actuator shapes (see :func:`actuator_shapes`).
    """

    def __init__(
        self,
        nu: float = 1.0,
        n_grid: int = 256,
        length: float = 1.0,
        n_actuators: int = 8,
        actuator_width: float = 0.125,
        control_dt: float = 0.05,
        n_substeps: int = 50,
        contour_points: int = 32,
        backend: str = "auto",
    ) -> None:
        if backend not in ("auto", "numpy", "torch"):
            raise ValueError(f"backend must be 'auto', 'numpy' or 'torch', got {backend!r}")
        if nu <= 0:
            raise ValueError(f"viscosity nu must be positive, got {nu}")
        if n_grid < 4 or n_grid % 2:
            raise ValueError(f"n_grid must be an even integer >= 4, got {n_grid}")
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        self.nu, self.n_grid, self.length = float(nu), int(n_grid), float(length)
        self.backend = backend
        self.control_dt, self.n_substeps = float(control_dt), int(n_substeps)
        self.dt = self.control_dt / self.n_substeps
        self.grid: Array = np.arange(n_grid, dtype=np.float64) * (length / n_grid)
        self.actuators = actuator_shapes(n_grid, n_actuators, actuator_width)

        wavenumbers = 2 * np.pi * np.fft.rfftfreq(n_grid, length / n_grid)
        self._n_modes = wavenumbers.size
        self._n_fine = int(n_grid * _DEALIAS)
        # rfft(irfft(v, n_fine)**2) needs the factor n_fine / n_grid to be the spectrum of x**2
        # on the original grid's normalisation.
        self._advection = -0.5j * wavenumbers * _DEALIAS
        self._actuator_modes = np.fft.rfft(self.actuators, axis=0).T  # (n_actuators, n_modes)
        self._coefficients(-self.nu * wavenumbers**2, contour_points)
        self._torch_constants: tuple | None = None

    @property
    def n_actuators(self) -> int:
        """Number of actuators (the action dimension)."""
        return int(self.actuators.shape[1])

    def _coefficients(self, linear: NDArray[np.floating], contour_points: int) -> None:
        """ETDRK4 coefficients for the diagonal linear operator ``linear`` (Kassam--Trefethen)."""
        h = self.dt
        roots = np.exp(1j * np.pi * (np.arange(1, contour_points + 1) - 0.5) / contour_points)
        lr = h * linear[:, None] + roots[None, :]
        exp_lr = np.exp(lr)
        self._e = np.exp(h * linear)
        self._e2 = np.exp(h * linear / 2)
        self._q = h * np.real(np.mean((np.exp(lr / 2) - 1) / lr, axis=1))
        self._f1 = h * np.real(np.mean((-4 - lr + exp_lr * (4 - 3 * lr + lr**2)) / lr**3, axis=1))
        self._f2 = h * np.real(np.mean((2 + lr + exp_lr * (-2 + lr)) / lr**3, axis=1))
        self._f3 = h * np.real(np.mean((-4 - 3 * lr - lr**2 + exp_lr * (4 - lr)) / lr**3, axis=1))

    def _numpy_constants(self) -> tuple:
        return (
            np.fft,
            self._actuator_modes,
            self._e,
            self._e2,
            self._q,
            self._f1,
            self._f2,
            self._f3,
            self._advection,
        )

    def _torch(self) -> tuple:
        """The constants as torch tensors (built on first use; importing torch takes ~1 s)."""
        if self._torch_constants is None:
            import torch

            self._torch_constants = (torch.fft, *map(torch.from_numpy, self._numpy_constants()[1:]))
        return self._torch_constants

    def _advance(self, fft: Any, constants: tuple, v: Any, forcing: Any) -> Any:
        """``n_substeps`` ETDRK4 steps of the spectrum ``v`` (B, n_modes) under ``forcing``.

        The one stage loop of the solver, written in operations that numpy and torch share
        (no in-place updates, so torch's autograd runs through it). With the nonlinear term
        ``N(w) = a S(w) + F`` (``S`` the spectrum of the square on the 3/2 grid, ``a`` the
        advection factor, ``F`` the forcing, constant over the control step), the
        coefficients are multiplied into ``a`` and ``F`` once per control step, so a stage
        costs its FFT pair and two or three array operations.
        """
        e, e2, q, f1, f2, f3, advection = constants
        n_fine, n_modes = self._n_fine, self._n_modes
        qa, f1a, f2a, f3a = q * advection, f1 * advection, 2 * f2 * advection, f3 * advection
        qf, gf = q * forcing, (f1 + 4 * f2 + f3) * forcing

        def square(modes: Any) -> Any:  # S: the spectrum of x^2, computed on the 3/2 grid
            fine = fft.irfft(modes, n=n_fine)
            return fft.rfft(fine * fine)[:, :n_modes]

        for _ in range(self.n_substeps):
            ev = e2 * v
            sv = square(v)
            a = ev + qa * sv + qf
            sa = square(a)
            b = ev + qa * sa + qf
            sb = square(b)
            c = e2 * a + qa * (2 * sb - sv) + qf
            sc = square(c)
            v = e * v + f1a * sv + f2a * (sa + sb) + f3a * sc + gf
        return v

    def step(self, state: Array, action: Array) -> Array:
        """Advance every system of the batch by one control step.

        Parameters
        ----------
        state : ndarray, shape (B, n_grid)
            States at the start of the step.
        action : ndarray, shape (B, n_actuators)
            Actuator amplitudes, held constant over the step.

        Returns
        -------
        ndarray, shape (B, n_grid)
            States at the end of the step. A blow-up shows as non-finite values; the caller
            decides what a divergence means (the solver itself never raises on it).
        """
        use_torch = self.backend == "torch" or (
            self.backend == "auto" and len(state) >= TORCH_MIN_BATCH
        )
        if use_torch:
            import torch

            fft, actuator_modes, *constants = self._torch()
            x: Any = torch.from_numpy(np.ascontiguousarray(state, dtype=np.float64))
            u: Any = torch.from_numpy(np.asarray(action, dtype=np.complex128))
        else:
            fft, actuator_modes, *constants = self._numpy_constants()
            x, u = state, action
        with np.errstate(over="ignore", invalid="ignore"):
            v = self._advance(fft, tuple(constants), fft.rfft(x), u @ actuator_modes)
            out = fft.irfft(v, n=self.n_grid)
        return out.numpy() if use_torch else out

    def step_torch(self, state: Tensor, action: Tensor) -> Tensor:
        r"""One control step on torch tensors, differentiable in ``state`` and ``action``.

        The same ETDRK4 arithmetic as :meth:`step` (one shared stage loop), so the two agree
        to rounding (~1e-15 relative); gradients come from torch's autograd through the
        FFTs. Backpropagating through many control steps stores every substep's
        intermediates (about 5 MB per substep for 100 systems): wrap each control step in
        :func:`torch.utils.checkpoint.checkpoint` to keep only the states between steps.

        Parameters
        ----------
        state : Tensor, shape (B, n_grid), float64
            States at the start of the step.
        action : Tensor, shape (B, n_actuators), float64
            Actuator amplitudes, held constant over the step.

        Returns
        -------
        Tensor, shape (B, n_grid), float64
            States at the end of the step (non-finite on a blow-up; no exception).

        Raises
        ------
        TypeError
            If ``state`` or ``action`` is not a float64 tensor.
        """
        import torch

        for name, value in (("state", state), ("action", action)):
            if not isinstance(value, torch.Tensor) or value.dtype != torch.float64:
                raise TypeError(f"{name} must be a float64 torch.Tensor, got {value!r:.60}")
        fft, actuator_modes, *constants = self._torch()
        # u @ modes with u real: the real and imaginary parts of the forcing spectrum
        forcing = torch.complex(action @ actuator_modes.real, action @ actuator_modes.imag)
        v = self._advance(fft, tuple(constants), fft.rfft(state), forcing)
        return fft.irfft(v, n=self.n_grid)


def uniform(rng: np.random.Generator, n_grid: int) -> Array:
    """I.i.d. ``U[-1, 1]`` values at every grid point (the paper's training distribution)."""
    return rng.uniform(-1.0, 1.0, n_grid)


def bell(rng: np.random.Generator, grid: Array, low: float = 0.25, high: float = 0.75) -> Array:
    r"""The bell :math:`5 / \cosh(10 (\xi - \alpha))` with :math:`\alpha \sim U[low, high]`."""
    return 5.0 / np.cosh(10.0 * (grid - rng.uniform(low, high)))


def sech(grid: Array, length: float = 1.0) -> Array:
    r"""ControlGym's default initial state :math:`1 / \cosh(10 (\xi - L/2))`."""
    return 1.0 / np.cosh(10.0 * (grid - length / 2))
