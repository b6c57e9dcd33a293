r"""Batched finite-difference solver of the 2D lid-driven cavity (physics only).

.. math::

    \partial_t \mathbf u + (\mathbf u \cdot \nabla) \mathbf u
        = -\tfrac{1}{\rho} \nabla p + \nu \Delta \mathbf u, \qquad
    \nabla \cdot \mathbf u = 0 \qquad \text{on } (0, L)^2,

no-slip walls except the lid :math:`y = L` (:math:`u = a(t)`, the action, :math:`v = 0`). The
scheme is PDEControlGym's ``NavierStokes2D``, a collocated Chorin projection on an ``n x n``
grid (:math:`h = L / (n - 1)`), laid out ``f[row, col]`` with row the ``y`` index (row ``-1``
is the lid): (1) explicit-Euler predictor in advective form with central differences on the
interior (derivative arrays are zero on the boundary), then the wall conditions; (2) pressure
:math:`\Delta_h p = \rho/\Delta t\; \nabla_h \cdot \mathbf u^*` by warm-started Jacobi sweeps
with Neumann copies; (3) corrector :math:`\mathbf u = \mathbf u^* - \Delta t/\rho\; \nabla_h p`,
then the wall conditions again. All of it acts on a batch of ``B`` systems; no Gymnasium.

**Direct pressure mode.** A sweep is the affine map :math:`p \mapsto G p + C r` on the
:math:`n^2` vector. On the interior it is :math:`J = I - L_N / 4` with :math:`L_N` the graph
Laplacian of the :math:`(n-2)^2` grid, so the spectrum of :math:`G` is
:math:`\tfrac12(\cos\frac{\pi i}{n-2} + \cos\frac{\pi j}{n-2})`, :math:`0 \le i, j < n - 2`, and
:math:`4n - 4` zeros: 1 is simple (constants), the rest lies in
:math:`[-\cos\frac{\pi}{n-2}, \tfrac12 (1 + \cos\frac{\pi}{n-2})]`, strictly inside the unit
circle (no checkerboard eigenvalue :math:`-1`). For ``n = 21`` the slowest mode decays as
:math:`0.99318^N \approx 10^{-6}` at :math:`N = 2000` sweeps: the literal sweeps stop that far
from their limit. With :math:`M = I - G` (singular, not symmetric), :math:`e` the ones and
:math:`w` the left null vector, :math:`N` sweeps from :math:`p_0` keep
:math:`w^\top p_N = w^\top p_0 + N w^\top c` exactly (:math:`c = C r`) and tend to
:math:`M p = c - (w^\top c / w^\top e)\, e`. The direct mode solves the non-singular bordered
system :math:`\bigl[\begin{smallmatrix} M & e \\ w^\top & 0 \end{smallmatrix}\bigr]
\bigl[\begin{smallmatrix} p \\ \lambda \end{smallmatrix}\bigr] = \bigl[\begin{smallmatrix} c \\
w^\top p_0 + N w^\top c \end{smallmatrix}\bigr]`. A least-squares solve of the inconsistent
:math:`M p = c` would remove :math:`w^\top c` orthogonally to the range of :math:`M` instead of
along :math:`e` as the sweeps do (:math:`w \ne e`), which is wrong by far more. The solution is
linear, :math:`p = P r + (w^\top p_0)\, e / (w^\top e)`: one batched matmul per step.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

__all__ = ["PRESSURE_MODES", "NavierStokesSolver", "lid_schedule", "reference_flow"]

Array = NDArray[np.float64]

PRESSURE_MODES = ("direct", "jacobi")


class NavierStokesSolver:
    r"""Collocated projection solver of the lid-driven cavity for a batch of systems.

    Parameters
    ----------
    n : int
        Grid points per direction (``n >= 4``); the spacing is ``length / (n - 1)``.
    length : float
        Side of the square domain.
    dt : float
        Time step; must satisfy the explicit limit ``dt <= 0.25 h**2 / viscosity``.
    viscosity : float
        Kinematic viscosity :math:`\nu > 0`.
    density : float
        Density :math:`\rho > 0`.
    pressure : {"direct", "jacobi"}
        ``"jacobi"`` runs the ``pressure_iterations`` warm-started sweeps literally;
        ``"direct"`` computes their exact limit with one precomputed dense operator.
    pressure_iterations : int
        Jacobi sweeps per step (they also set the drift of the mean pressure, kept by "direct").

    Attributes
    ----------
    state_shape : tuple of int
        ``(n, n, 3)``: channels ``(u, v, p)``.
    n_actuators : int
        1, the lid velocity.
    grid : ndarray, shape (n,)
        Coordinates ``j * h`` along either axis.
    dx, dy : float
        Grid spacing ``h``.
    """

    n_actuators: int = 1

    def __init__(
        self,
        n: int = 21,
        length: float = 1.0,
        dt: float = 1e-3,
        viscosity: float = 0.1,
        density: float = 1.0,
        pressure: str = "direct",
        pressure_iterations: int = 2000,
    ) -> None:
        if pressure not in PRESSURE_MODES:
            raise ValueError(
                f"unknown pressure mode {pressure!r}; known: {', '.join(PRESSURE_MODES)}"
            )
        iterations = pressure_iterations
        if int(n) != n or n < 4 or int(iterations) != iterations or iterations < 1:
            raise ValueError(
                f"need integers n >= 4, pressure_iterations >= 1; got {n}, {iterations}"
            )
        if min(length, dt, viscosity, density) <= 0:
            raise ValueError("length, dt, viscosity and density must all be positive")
        self.n, self.length, self.dt = int(n), float(length), float(dt)
        self.viscosity, self.density = float(viscosity), float(density)
        self.pressure, self.pressure_iterations = pressure, int(pressure_iterations)
        self.dx = self.dy = self.length / (self.n - 1)
        limit = 0.5 * 0.5 * min(self.dx, self.dy) ** 2 / self.viscosity
        if self.dt > limit:
            raise ValueError(
                f"dt = {self.dt} violates the explicit stability limit "
                f"0.25 * min(dx, dy)**2 / viscosity = {limit}; reduce dt or refine less"
            )
        self.state_shape = (self.n, self.n, 3)
        self.grid = np.arange(self.n) * self.dx
        if pressure == "direct":
            self._build_direct()

    # -- discrete operators on the last two axes (row = y, col = x); boundary entries are 0 --
    def ddx(self, f: Array) -> Array:
        """Central difference ``(f[:, j+1] - f[:, j-1]) / (2 dx)`` on interior points."""
        out = np.zeros_like(f)
        out[..., 1:-1, 1:-1] = (f[..., 1:-1, 2:] - f[..., 1:-1, :-2]) / (2 * self.dx)
        return out

    def ddy(self, f: Array) -> Array:
        """Central difference ``(f[i+1, :] - f[i-1, :]) / (2 dy)`` on interior points."""
        out = np.zeros_like(f)
        out[..., 1:-1, 1:-1] = (f[..., 2:, 1:-1] - f[..., :-2, 1:-1]) / (2 * self.dy)
        return out

    def laplacian(self, f: Array) -> Array:
        """Five-point Laplacian ``(sum of the 4 neighbours - 4 f) / (dx dy)`` on interior points."""
        out = np.zeros_like(f)
        out[..., 1:-1, 1:-1] = (
            f[..., 1:-1, :-2]
            + f[..., :-2, 1:-1]
            - 4 * f[..., 1:-1, 1:-1]
            + f[..., 1:-1, 2:]
            + f[..., 2:, 1:-1]
        ) / (self.dx * self.dy)
        return out

    def divergence(self, u: Array, v: Array) -> Array:
        """Discrete divergence ``ddx(u) + ddy(v)``, shape of ``u``, zero on the boundary."""
        return self.ddx(u) + self.ddy(v)

    @staticmethod
    def apply_walls(u: Array, v: Array, lid: Array) -> None:
        """Apply the wall conditions in place: lower, upper (lid), left, right; u then v each.

        ``lid`` has shape ``(B,)``; the left and right walls overwrite the lid corners with 0.
        """
        u[:, 0, :], v[:, 0, :] = 0.0, 0.0
        u[:, -1, :], v[:, -1, :] = lid[:, None], 0.0
        u[:, :, 0], v[:, :, 0] = 0.0, 0.0
        u[:, :, -1], v[:, :, -1] = 0.0, 0.0

    def _sweep(self, p: Array, scaled_rhs: Array, out: Array) -> Array:
        """One Jacobi sweep into ``out`` (``scaled_rhs = dx dy rhs``), then the Neumann copies."""
        out[..., 1:-1, 1:-1] = 0.25 * (
            p[..., 1:-1, :-2]
            + p[..., :-2, 1:-1]
            + p[..., 1:-1, 2:]
            + p[..., 2:, 1:-1]
            - scaled_rhs[..., 1:-1, 1:-1]
        )
        out[..., :, -1] = out[..., :, -2]
        out[..., 0, :] = out[..., 1, :]
        out[..., :, 0] = out[..., :, 1]
        out[..., -1, :] = out[..., -2, :]
        return out

    def sweep_matrices(self) -> tuple[Array, Array]:
        """Matrices of one sweep, ``p_new = G p + C rhs`` on the C-order flattened ``n*n`` grid.

        Returns
        -------
        G, C : ndarray, shape (n*n, n*n)
            Built by applying one sweep to unit vectors.
        """
        size = self.n * self.n
        units = np.eye(size).reshape(size, self.n, self.n)
        zeros = np.zeros_like(units)
        g = self._sweep(units, zeros, units.copy()).reshape(size, size).T
        c = self._sweep(zeros, self.dx * self.dy * units, zeros.copy()).reshape(size, size).T
        return g, c

    def _build_direct(self) -> None:
        """Precompute the exact limit of the Jacobi iteration (see the module docstring)."""
        size = self.n * self.n
        g, c = self.sweep_matrices()
        m = np.eye(size) - g
        w = scipy.linalg.null_space(m.T)
        if w.shape[1] != 1:
            raise RuntimeError(f"the sweep should have a simple eigenvalue 1, found {w.shape[1]}")
        w = w[:, 0] / w[:, 0].sum()  # normalise w^T e = 1
        bordered = np.block([[m, np.ones((size, 1))], [w[None, :], np.zeros((1, 1))]])
        inverse = np.linalg.inv(bordered)
        mean_mode = inverse[:size, size].copy()  # = e / (w^T e) = e
        solve = inverse[:size, :size] @ c + self.pressure_iterations * np.outer(mean_mode, w @ c)
        # p = rhs_int @ _rhs_to_p + (p0 @ _w)[:, None] * _mean_mode; C only reads interior rhs.
        from_interior = solve.reshape(size, self.n, self.n)[:, 1:-1, 1:-1].reshape(size, -1)
        self._rhs_to_p = np.ascontiguousarray(from_interior.T)  # (361, 441) at n = 21
        self._w, self._mean_mode = w, mean_mode

    def predict(self, u: Array, v: Array, lid: Array) -> tuple[Array, Array]:
        r"""Explicit-Euler predictor followed by the wall conditions.

        :math:`\mathbf u^* = \mathbf u + \Delta t\,(-(\mathbf u \cdot \nabla_h)\mathbf u
        + \nu \Delta_h \mathbf u)`, derivatives from :meth:`ddx`, :meth:`ddy`, :meth:`laplacian`.

        Parameters
        ----------
        u, v : ndarray, shape (B, n, n)
            Velocity components at the start of the step.
        lid : ndarray, shape (B,)
            Lid velocity.

        Returns
        -------
        u_star, v_star : ndarray, shape (B, n, n)
            New arrays; the inputs are not modified.
        """
        dt, nu = self.dt, self.viscosity
        with np.errstate(over="ignore", invalid="ignore"):
            u_star = u + dt * (-u * self.ddx(u) - v * self.ddy(u) + nu * self.laplacian(u))
            v_star = v + dt * (-u * self.ddx(v) - v * self.ddy(v) + nu * self.laplacian(v))
        self.apply_walls(u_star, v_star, lid)
        return u_star, v_star

    def solve_pressure(self, p: Array, rhs: Array) -> Array:
        r"""Pressure of :math:`\Delta_h p = r` warm-started from ``p``, in the configured mode.

        Parameters
        ----------
        p : ndarray, shape (B, n, n)
            Previous pressure (the initial guess of the sweeps). Not modified.
        rhs : ndarray, shape (B, n, n)
            Right-hand side :math:`r = \rho / \Delta t\; \nabla_h \cdot \mathbf u^*`; only
            its interior is read.

        Returns
        -------
        ndarray, shape (B, n, n)
            After ``pressure_iterations`` sweeps (``"jacobi"``) or their limit (``"direct"``).
        """
        with np.errstate(over="ignore", invalid="ignore"):
            if self.pressure == "jacobi":
                scaled = self.dx * self.dy * rhs
                current, spare = p.copy(), p.copy()
                for _ in range(self.pressure_iterations):
                    current, spare = self._sweep(current, scaled, spare), current
                return current
            batch = p.shape[0]
            flat = rhs[:, 1:-1, 1:-1].reshape(batch, -1) @ self._rhs_to_p
            flat += (p.reshape(batch, -1) @ self._w)[:, None] * self._mean_mode
            return flat.reshape(p.shape)

    def step(self, state: Array, action: Array) -> Array:
        """Advance every system of the batch by one time step.

        Parameters
        ----------
        state : ndarray, shape (B, n, n, 3)
            Fields ``(u, v, p)`` at the start of the step; ``p`` warm-starts the pressure solve.
            Not modified.
        action : ndarray, shape (B, 1)
            Lid velocity of each system.

        Returns
        -------
        ndarray, shape (B, n, n, 3)
            Corrected ``(u, v)`` and the new pressure. A blow-up shows as non-finite values;
            the solver never raises on it.
        """
        state = np.asarray(state, dtype=np.float64)
        if state.ndim != 4 or state.shape[1:] != self.state_shape:
            raise ValueError(f"state must have shape (B, {self.n}, {self.n}, 3), got {state.shape}")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (state.shape[0], 1):
            raise ValueError(f"action must have shape ({state.shape[0]}, 1), got {action.shape}")
        lid = action[:, 0]
        u, v, p = np.moveaxis(state, -1, 0).copy()  # contiguous fields difference faster
        dt, rho = self.dt, self.density
        u_star, v_star = self.predict(u, v, lid)
        with np.errstate(over="ignore", invalid="ignore"):
            p_new = self.solve_pressure(p, rho / dt * self.divergence(u_star, v_star))
            u_new = u_star - dt / rho * self.ddx(p_new)
            v_new = v_star - dt / rho * self.ddy(p_new)
        self.apply_walls(u_new, v_new, lid)
        return np.stack([u_new, v_new, p_new], axis=-1)


def lid_schedule(n_fields: int, dt: float) -> Array:
    r"""Lid velocities of the reference flow, :math:`a_k = 4 - 10\, k\, \Delta t`.

    Entry ``k`` is the lid carried by field ``k`` of the reference flow: the initial field has
    the lid ``4`` and step ``k`` (0-based, field ``k`` to field ``k + 1``) imposes the lid at the
    *end* of the step, ``4 - 10 (k + 1) dt``, as the stored ``U_ref`` shows.

    Returns
    -------
    ndarray, shape (n_fields,)
    """
    return 4.0 - 10.0 * dt * np.arange(n_fields, dtype=np.float64)


def reference_flow(solver: NavierStokesSolver, n_steps: int = 200) -> Array:
    """Compute the tracking target, the flow from rest driven by the lid ``4 - 10 t``.

    Parameters
    ----------
    solver : NavierStokesSolver
        Solver to run (one system).
    n_steps : int
        Number of fields returned, the initial field included (``n_steps - 1`` solver steps).

    Returns
    -------
    ndarray, shape (n_steps, n, n, 2)
        ``out[0]`` is the fluid at rest (``u = v = p = 0``) with the wall conditions for the
        lid ``4`` applied, i.e. ``u = 4`` on the lid row except its corners; ``out[k + 1]`` is
        the velocity ``(u, v)`` after step ``k``, which used the lid ``4 - 10 (k + 1) dt``
        (see :func:`lid_schedule`).
    """
    lids = lid_schedule(n_steps, solver.dt)
    state = np.zeros((1, *solver.state_shape))
    solver.apply_walls(state[..., 0], state[..., 1], lids[:1])
    out = np.empty((n_steps, solver.n, solver.n, 2))
    out[0] = state[0, ..., :2]
    for k in range(1, n_steps):
        state = solver.step(state, np.array([[lids[k]]]))
        out[k] = state[0, ..., :2]
    return out
