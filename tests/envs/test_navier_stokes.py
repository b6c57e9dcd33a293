"""Tests of the lid-driven cavity solver against PDEControlGym's ``NavierStokes2D`` and the maths.

The golden data (``tests/data/ns_reference.npz``, described by ``ns_reference_kwargs.json``) were
made by the anchor environment, whose pressure solve is 2000 warm-started Jacobi sweeps.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from symctl.envs import make_env
from symctl.envs.navier_stokes import NavierStokesSolver, lid_schedule, reference_flow

DATA = Path(__file__).resolve().parent.parent / "data"


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(DATA / "ns_reference.npz") as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def cfg() -> dict:
    return json.loads((DATA / "ns_reference_kwargs.json").read_text())["cfg"]


def make(cfg: dict, pressure: str, cls: type = NavierStokesSolver) -> NavierStokesSolver:
    """The solver configured as the anchor environment in the json."""
    return cls(
        n=round(cfg["X"] / cfg["dx"]) + 1,
        length=cfg["X"],
        dt=cfg["dt"],
        viscosity=cfg["viscosity"],
        density=cfg["density"],
        pressure=pressure,
        pressure_iterations=cfg["maximum_pressure_iteration"],
    )


@pytest.fixture(scope="module")
def direct(cfg: dict) -> NavierStokesSolver:
    return make(cfg, "direct")


@pytest.fixture(scope="module")
def jacobi(cfg: dict) -> NavierStokesSolver:
    return make(cfg, "jacobi")


def run_golden(solver: NavierStokesSolver, golden: dict) -> tuple[float, float]:
    """Max over the 20 steps of the errors in (u, v) and p relative to the field's max abs."""
    state = np.broadcast_to(golden["init_uvp_constants"], (1, *solver.state_shape)).copy()
    np.testing.assert_array_equal(state[0, ..., :2], golden["U"][0])
    err_u = err_p = 0.0
    for k, lid in enumerate(golden["actions"]):
        state = solver.step(state, np.array([[lid]]))
        u_ref, p_ref = golden["U"][k + 1], golden["p"][k]
        err_u = max(err_u, np.abs(state[0, ..., :2] - u_ref).max() / np.abs(u_ref).max())
        err_p = max(err_p, np.abs(state[0, ..., 2] - p_ref).max() / np.abs(p_ref).max())
    return err_u, err_p


@pytest.mark.golden
def test_jacobi_reproduces_anchor(jacobi, golden):
    err_u, err_p = run_golden(jacobi, golden)  # measured: 0 and 0 (bit-identical)
    assert err_u < 1e-10 and err_p < 1e-10


@pytest.mark.golden
def test_direct_matches_anchor(direct, golden):
    # The direct mode is the limit of the sweeps; 2000 sweeps stop ~0.99318**2000 ~ 1e-6 short.
    err_u, err_p = run_golden(direct, golden)  # measured: 4.2e-7 and 4.5e-6
    assert err_u < 1e-5 and err_p < 1e-5


class InconsistentLeastSquares(NavierStokesSolver):
    """Pressure from the pseudo-inverse of ``M = I - G`` applied to the inconsistent ``c``.

    The mean mode is then fixed exactly as in the direct mode (``w^T p = w^T p0 + N w^T c``), so
    the only difference is how the part of ``c`` outside the range of ``M`` is removed.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        g, self.c_matrix = self.sweep_matrices()
        m = np.eye(g.shape[0]) - g
        w = scipy.linalg.null_space(m.T)[:, 0]
        self.w = w / w.sum()
        self.m_pinv = np.linalg.pinv(m)

    def solve_pressure(self, p, rhs):
        c = rhs.reshape(len(rhs), -1) @ self.c_matrix.T
        target = p.reshape(len(p), -1) @ self.w + self.pressure_iterations * (c @ self.w)
        q = c @ self.m_pinv.T
        q += (target - q @ self.w)[:, None]
        return q.reshape(p.shape)


@pytest.mark.golden
def test_plain_least_squares_is_worse(cfg, golden):
    err_u, _ = run_golden(make(cfg, "jacobi", InconsistentLeastSquares), golden)  # measured: 9.0e-4
    assert err_u > 1e-4


@pytest.mark.golden
def test_reference_flow_direct(direct, golden):
    flow = reference_flow(direct)
    assert flow.shape == golden["U_ref"].shape
    np.testing.assert_array_equal(flow[0], golden["U_ref"][0])  # rest, lid row u = 4
    err = np.abs(flow - golden["U_ref"]).max() / np.abs(golden["U_ref"]).max()
    assert err < 1e-7  # measured 1.5e-9


@pytest.mark.golden
def test_reference_flow_jacobi(jacobi, golden):
    flow = reference_flow(jacobi)  # about 3 s
    err = np.abs(flow - golden["U_ref"]).max() / np.abs(golden["U_ref"]).max()
    assert err < 1e-10  # measured 1.3e-14


@pytest.mark.golden
def test_lid_time_convention(direct, golden):
    # Field k carries the lid 4 - 10 k dt: step k imposes the lid of the end of the step.
    lids = lid_schedule(200, direct.dt)
    np.testing.assert_allclose(golden["U_ref"][:, -1, 1:-1, 0], lids[:, None] * np.ones(19))
    short = reference_flow(direct, 3)
    np.testing.assert_allclose(short[1:, -1, 5, 0], [3.99, 3.98])


def random_states(rng: np.random.Generator, golden: dict, batch: int) -> np.ndarray:
    """Distinct physical states from the golden run, perturbed."""
    picks = rng.choice(np.arange(1, 20), size=batch, replace=False)
    states = np.concatenate([golden["U"][picks + 1], golden["p"][picks, ..., None]], axis=-1)
    states[..., :2] += 0.01 * rng.standard_normal(states[..., :2].shape)
    return states


@pytest.mark.parametrize("mode", ["direct", "jacobi"])
def test_batch_equals_members(mode, direct, jacobi, golden):
    solver = direct if mode == "direct" else jacobi
    rng = np.random.default_rng(3)
    states, actions = random_states(rng, golden, 3), rng.uniform(1, 4, (3, 1))
    batched = solver.step(states, actions)
    members = np.concatenate([solver.step(states[i : i + 1], actions[i : i + 1]) for i in range(3)])
    scale = np.abs(batched).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(batched - members) <= 1e-13 * scale)
    assert not np.allclose(batched[0], batched[1])  # the members really differ


@pytest.mark.parametrize("mode", ["direct", "jacobi"])
def test_step_does_not_mutate_and_keeps_walls(mode, direct, jacobi, golden):
    solver = direct if mode == "direct" else jacobi
    states = random_states(np.random.default_rng(4), golden, 2)
    before, actions = states.copy(), np.array([[1.5], [3.0]])
    out = solver.step(states, actions)
    np.testing.assert_array_equal(states, before)
    np.testing.assert_array_equal(out[:, -1, 1:-1, 0], np.broadcast_to(actions, (2, 19)))
    for edge in (out[:, 0, :, :2], out[:, :, 0, :2], out[:, :, -1, :2], out[:, -1, :, 1]):
        np.testing.assert_array_equal(edge, 0.0)


def test_blow_up_does_not_raise(direct):
    state = 1e160 * np.random.default_rng(7).standard_normal((2, *direct.state_shape))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = direct.step(state, np.array([[1.0], [2.0]]))
    assert not np.isfinite(out).all()


def test_invalid_configuration():
    with pytest.raises(ValueError, match="unknown pressure mode"):
        NavierStokesSolver(pressure="multigrid")
    with pytest.raises(ValueError, match="stability limit"):
        NavierStokesSolver(dt=0.007)  # limit 0.25 * 0.05**2 / 0.1 = 0.00625
    NavierStokesSolver(dt=0.00625, pressure="jacobi")
    with pytest.raises(ValueError, match="action must have shape"):
        NavierStokesSolver(pressure="jacobi").step(np.zeros((2, 21, 21, 3)), np.zeros(2))


def test_the_phase_scale_is_the_reference_flows_whatever_the_episode():
    # the policy's phase t / phase_steps means the same step of U_ref in every episode length
    short = make_env("ns", episode_steps=10).task
    assert short.phase_steps == len(short.velocity_ref) - 1 == 199
    assert make_env("burgers-po").task.phase_steps is None  # time-invariant


def test_sweep_spectrum(jacobi):
    """Spectrum of one sweep: 1 simple, the rest strictly inside the unit circle, no -1."""
    g, _ = jacobi.sweep_matrices()
    eigenvalues = np.linalg.eigvals(g)
    m = jacobi.n - 2
    cosines = np.cos(np.pi * np.arange(m) / m)
    predicted = np.concatenate(
        [(cosines[:, None] + cosines[None, :]).ravel() / 2, np.zeros(4 * m + 4)]
    )
    np.testing.assert_allclose(np.sort(eigenvalues.real), np.sort(predicted), atol=1e-7)
    assert np.abs(eigenvalues.imag).max() < 1e-7
    assert np.sum(np.abs(eigenvalues - 1) < 1e-9) == 1
    others = np.abs(eigenvalues[np.abs(eigenvalues - 1) >= 1e-9])
    assert others.max() == pytest.approx((1 + np.cos(np.pi / m)) / 2, abs=1e-9)  # 0.99318
    assert eigenvalues.real.min() == pytest.approx(-np.cos(np.pi / m), abs=1e-9)  # -0.98636
    m_matrix = np.eye(len(g)) - g
    assert np.abs(m_matrix - m_matrix.T).max() > 0.1  # not symmetric: w differs from e


def test_mean_pressure_invariant(jacobi):
    """N sweeps keep ``w^T p_N = w^T p_0 + N w^T c`` exactly, for any start and right side."""
    g, c_matrix = jacobi.sweep_matrices()
    w = scipy.linalg.null_space((np.eye(len(g)) - g).T)[:, 0]
    rng = np.random.default_rng(5)
    p0, rhs = rng.standard_normal((2, 21, 21)), rng.standard_normal((2, 21, 21))
    p = p0.copy()
    for _ in range(7):
        p = (p.reshape(2, -1) @ g.T + rhs.reshape(2, -1) @ c_matrix.T).reshape(p.shape)
    expected = p0.reshape(2, -1) @ w + 7 * (rhs.reshape(2, -1) @ c_matrix.T) @ w
    np.testing.assert_allclose(p.reshape(2, -1) @ w, expected, rtol=1e-12)


def test_projection_divergence(direct):
    r"""The corrected velocity keeps the divergence this collocated scheme allows, no more.

    The direct pressure solves the compact Laplacian exactly up to the Neumann solvability
    condition, :math:`L_5 p = r - \bar r` (:math:`\bar r` the interior mean), while the corrector
    applies the wide Laplacian :math:`D \cdot D p` of the central differences. Hence, exactly,

    .. math:: \nabla_h \cdot \mathbf u = \tfrac{\Delta t}{\rho} (L_5 - D \cdot D) p
              + \overline{\nabla_h \cdot \mathbf u^*},

    and away from the walls :math:`L_5 - D \cdot D = -\tfrac{1}{4 h^2}(\delta_x^4 + \delta_y^4)`
    (undivided fourth differences): an :math:`O(h^2)` residual, not machine zero.
    """
    rng = np.random.default_rng(6)
    dt, rho, h = direct.dt, direct.density, direct.dx
    state = np.zeros((1, *direct.state_shape))
    direct.apply_walls(state[..., 0], state[..., 1], np.array([4.0]))
    inner, deep = (slice(1, -1), slice(1, -1)), (slice(2, -2), slice(2, -2))
    for _ in range(50):
        lid = rng.uniform(1, 4, (1, 1))
        u_star, v_star = direct.predict(state[..., 0], state[..., 1], lid[:, 0])
        state = direct.step(state, lid)
        u, v, p = state[..., 0], state[..., 1], state[..., 2]
        div_star = direct.divergence(u_star, v_star)[0]
        div = direct.divergence(u, v)[0]
        mean = div_star[inner].mean()
        wide = direct.ddx(direct.ddx(p)) + direct.ddy(direct.ddy(p))
        predicted = dt / rho * (direct.laplacian(p) - wide)[0] + mean
        scale = np.abs(div_star).max()
        np.testing.assert_allclose(div[inner], predicted[inner], rtol=0, atol=1e-10 * scale)
        q = p[0]
        fourth_x = (
            q[2:-2, 4:] - 4 * q[2:-2, 3:-1] + 6 * q[2:-2, 2:-2] - 4 * q[2:-2, 1:-3] + q[2:-2, :-4]
        )
        fourth_y = (
            q[4:, 2:-2] - 4 * q[3:-1, 2:-2] + 6 * q[2:-2, 2:-2] - 4 * q[1:-3, 2:-2] + q[:-4, 2:-2]
        )
        bound = dt / (4 * rho * h**2) * (np.abs(fourth_x) + np.abs(fourth_y)) + abs(mean)
        assert np.all(np.abs(div[deep]) <= bound * (1 + 1e-9) + 1e-12 * scale)
        # The projection removes a good part of the predictor's divergence (measured: rms
        # ratio 0.63-0.75, max ratio 0.60-0.67 over the run), but not all of it.
        rms, rms_star = np.sqrt(np.mean(div[inner] ** 2)), np.sqrt(np.mean(div_star[inner] ** 2))
        assert rms <= 0.8 * rms_star
        assert np.abs(div).max() <= 0.75 * scale
        assert np.abs(div).max() > 1e-2


@pytest.mark.golden
@pytest.mark.parametrize(("pressure", "rtol"), [("jacobi", 1e-10), ("direct", 1e-5)])
def test_env_reproduces_anchor_observations_and_rewards(golden, pressure, rtol):
    env = make_env("ns", pressure=pressure)
    obs, info = env.reset(seed=0, options={"initial_state": golden["init_uvp_constants"]})
    np.testing.assert_allclose(obs, golden["obs_flat"][0], rtol=0, atol=1e-6)
    for k, lid in enumerate(golden["actions"]):
        obs, reward, terminated, truncated, info = env.step(np.array([lid]))
        assert info["t"] == k + 1 and not (terminated or truncated)
        # the anchor returned float32 observations
        np.testing.assert_allclose(obs, golden["obs_flat"][k + 1], rtol=0, atol=1e-5)
        np.testing.assert_allclose(reward, golden["rewards"][k], rtol=rtol)
        np.testing.assert_allclose(
            info["state"][..., :2],
            golden["U"][k + 1],
            rtol=0,
            atol=10 * rtol * np.abs(golden["U"][k + 1]).max(),
        )
