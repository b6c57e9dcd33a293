"""Latent NMPC: closed loop on a known toy map, solver agreement, references, failures, batches."""

from __future__ import annotations

import casadi
import numpy as np
import pytest

from symctl.control import LatentPlant
from symctl.control.nmpc import LatentNMPC, NMPCMemory
from symctl.errors import MPCConfigError, ObservationError, UnknownNameError
from symctl.symbolic import LatentModel

# z1+ = 0.9 z1 + 0.2 z2 - 0.1 z1^3 + 0.5 u,  z2+ = -0.3 z1 + 1.05 z2 + 0.2 u
EXPONENTS = [[1, 0, 0], [0, 1, 0], [3, 0, 0], [0, 0, 1]]
COEFFICIENTS = [[0.9, -0.3], [0.2, 1.05], [-0.1, 0.0], [0.5, 0.2]]
START = np.array([1.5, -1.0])


@pytest.fixture(scope="module")
def toy():
    return LatentModel(EXPONENTS, COEFFICIENTS, n_state=2, n_control=1)


@pytest.fixture(scope="module")
def plant(toy):
    return LatentPlant.identity(toy, [-1.0], [1.0], q_weight=1.0, r_weight=0.01)


def _closed_loop(controller, latent, z, steps):
    """Cost ``sum |z_{t+1}|^2 + r |u_t|^2`` of the closed loop on the latent map itself."""
    state, cost, actions = None, 0.0, []
    for _ in range(steps):
        u, state = controller.predict(z, state)
        z = latent.step(z, u)
        cost += float(z @ z + 0.01 * u @ u)
        actions.append(u)
    return z, cost, np.array(actions)


class _Zero:
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros(1), state


def test_toy_map_is_open_loop_unstable(toy):
    a = np.asarray(toy.coefficients[:2]).T  # dF/dz at the origin
    assert np.max(np.abs(np.linalg.eigvals(a))) > 1.0


def test_closed_loop_reaches_the_target_without_failures(toy, plant):
    nmpc = LatentNMPC(plant, horizon=20)
    z, cost, actions = _closed_loop(nmpc, toy, START, 60)
    assert np.linalg.norm(z) < 1e-4
    assert nmpc.n_solves == len(nmpc.solve_times) == 60
    assert nmpc.n_failures == 0
    assert np.all(np.abs(actions) <= 1.0)
    assert np.all(np.isfinite(nmpc.solve_times))
    _, zero_cost, _ = _closed_loop(_Zero(), toy, START, 60)
    assert cost < 0.5 * zero_cost


def _six_state_model(seed):
    """A stable 6-state, 2-control cubic map with a few random nonlinear terms."""
    rng = np.random.default_rng(seed)
    n = 6
    powers = [e for e in np.ndindex(*(4,) * n) if 0 < sum(e) <= 3]
    exponents = np.array([[*e, 0, 0] for e in powers] + [[0] * n + [1, 0], [0] * n + [0, 1]])
    coefficients = np.zeros((len(exponents), n))
    a = rng.normal(size=(n, n))
    a *= 0.95 / np.max(np.abs(np.linalg.eigvals(a)))
    linear = [i for i, e in enumerate(powers) if sum(e) == 1]
    for i in linear:
        coefficients[i] = a[:, powers[i].index(1)]
    nonlinear = [i for i, e in enumerate(powers) if sum(e) > 1]
    coefficients[rng.choice(nonlinear, 2 * n, replace=False)] = rng.normal(0, 0.05, (2 * n, n))
    coefficients[-2:] = rng.normal(0, 0.5, (2, n))
    return LatentModel(exponents, coefficients, n_state=n, n_control=2)


def test_six_state_closed_loop_has_no_failures():
    # q I plus small dynamics curvature: clustered Hessian eigenvalues, on which CasADi's
    # eigen-clip stops without a status (21 of these 50 solves without the variable scaling)
    latent = _six_state_model(0)
    plant = LatentPlant.identity(latent, [-1.0, -1.0], [1.0, 1.0])
    nmpc = LatentNMPC(plant, horizon=20)
    z, state = np.random.default_rng(0).uniform(-1, 1, 6), None
    for _ in range(50):
        u, state = nmpc.predict(z, state)
        z = latent.step(z, u)
    assert nmpc.n_failures == 0, {s.status for s in nmpc.last_steps}
    assert np.linalg.norm(z) < 1e-6


def test_an_aborted_sqpmethod_is_a_counted_failure():
    # one sweep is too few for any non-diagonal block: sqpmethod stops inside an iteration
    # and its stats keep the previous call's status (here a success at the target)
    latent = _six_state_model(0)
    plant = LatentPlant.identity(latent, [-1.0, -1.0], [1.0, 1.0])
    nmpc = LatentNMPC(plant, horizon=5, solver_options={"max_iter_eig": 1})
    _, state = nmpc.predict(np.zeros(6))
    assert nmpc.last_steps[0].success
    plan = state[0].warm_start.x
    u, state = nmpc.predict(np.full(6, 0.5), state)
    assert nmpc.last_steps[0].status == "Aborted" and not nmpc.last_steps[0].success
    np.testing.assert_array_equal(u, plan[6:8])
    assert nmpc.n_failures == 1
    fresh = LatentNMPC(plant, horizon=5, solver_options={"max_iter_eig": 1})
    assert fresh.solve(np.full(6, 0.5))[0].status == "Aborted"  # no status was ever set


def test_sqpmethod_first_move_agrees_with_ipopt(plant):
    sqp = LatentNMPC(plant, horizon=15, tol=1e-10)
    ipopt = LatentNMPC(plant, horizon=15, solver="ipopt", tol=1e-10)
    saturated = False
    for z0 in (START, np.array([0.3, 0.2])):
        a, b = sqp.solve(z0)[0], ipopt.solve(z0)[0]
        assert a.success and b.success, (a.status, b.status)
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        np.testing.assert_allclose(a.cost, b.cost, rtol=1e-7)
        # an active bound holds to the last bit or so (the QP's arithmetic: -1 + 2.2e-16)
        saturated |= bool(np.any(np.abs(a.u) >= 1.0 - 1e-12))
    assert saturated and abs(a.u[0]) < 1.0 - 1e-6  # one bound active, one interior first move


def test_exact_cost_equals_latent_cost_for_identity_maps(plant):
    # identity decoder: Q_z = q I, so both costs are the same function
    latent = LatentNMPC(plant, horizon=10, tol=1e-10).solve(START)[0]
    exact = LatentNMPC(plant, horizon=10, cost="exact", tol=1e-10).solve(START)[0]
    np.testing.assert_allclose(exact.u, latent.u, atol=1e-8)
    np.testing.assert_allclose(exact.cost, latent.cost, rtol=1e-8)


def test_latent_weight_is_the_decoder_jacobian_at_the_reference(toy):
    # observations y = (z1, z2, z1 z2 + z2^2): a nonlinear decoder, a linear encoder
    y, z, u = casadi.SX.sym("y", 3), casadi.SX.sym("z", 2), casadi.SX.sym("u", 1)
    encode = casadi.Function("encode", [y], [y[:2]])
    decode = casadi.Function("decode", [z], [casadi.vertcat(z, z[0] * z[1] + z[1] ** 2)])
    control = casadi.Function("control", [u], [u])
    obs_ref = np.array([[0.0, 0.0, 0.0], [0.4, -0.3, -0.03]])
    plant = LatentPlant(toy, encode, decode, control, [-1.0], [1.0], 2.0, 0.05, obs_ref, [0.1])
    step = LatentNMPC(plant, horizon=1, tol=1e-12).solve([0.2, 0.1, 0.0])[0]
    assert step.success and abs(step.u[0]) < 1.0
    z1 = toy.step(np.array([0.2, 0.1]), step.u)
    dz = z1 - plant.latent_reference(1)
    weight = plant.state_weight(plant.latent_reference(1))
    assert not np.allclose(weight, weight[0, 0] * np.eye(2))
    expected = dz @ weight @ dz + 0.05 * (step.u[0] - 0.1) ** 2
    np.testing.assert_allclose(step.cost, expected, rtol=1e-10)


def test_step_counter_indexes_the_reference(toy):
    rows = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [-0.5, 0.0], [0.2, 0.1]])

    def nmpc(ref):
        return LatentNMPC(LatentPlant.identity(toy, [-1.0], [1.0], obs_ref=ref), horizon=3)

    full = nmpc(rows)
    y = np.array([0.1, -0.2])
    # the prediction z_k of step t is compared with row t + k: at step 0, rows[:2] is row 1
    np.testing.assert_array_equal(nmpc(rows[:2]).solve(y)[0].u, nmpc(rows[1:2]).solve(y)[0].u)
    at_two = full.solve(y, NMPCMemory(step=2))[0]
    np.testing.assert_array_equal(at_two.u, nmpc(rows[2:]).solve(y)[0].u)
    assert not np.allclose(at_two.u, full.solve(y)[0].u)
    past_end = full.solve(y, NMPCMemory(step=100))[0]
    np.testing.assert_array_equal(past_end.u, nmpc(rows[-1:]).solve(y)[0].u)

    first, state = full.predict(y)
    for _ in range(2):
        _, state = full.predict(y, state)
    assert [m.step for m in state] == [3]
    restarted, state = full.predict(y, state, episode_start=np.array([True]))
    assert [m.step for m in state] == [1]
    np.testing.assert_array_equal(restarted, first)


def test_iteration_limit_fails_safely_to_the_clipped_reference(toy):
    plant = LatentPlant.identity(toy, [-1.0], [1.0], u_ref=3.0)
    nmpc = LatentNMPC(plant, horizon=10, max_iter=0)
    state = None
    for _ in range(3):
        u, state = nmpc.predict(START, state)
        np.testing.assert_array_equal(u, [1.0])  # u_ref = 3 clipped to the bound
    step = nmpc.last_steps[0]
    assert not step.success and step.status == "Maximum_Iterations_Exceeded"
    assert nmpc.n_failures == nmpc.n_solves == 3
    assert state[0].warm_start is None and state[0].step == 3


def test_diverging_prediction_applies_the_previous_plan(plant, capfd):
    nmpc = LatentNMPC(plant, horizon=2)
    _, state = nmpc.predict(START)
    plan = state[0].warm_start.x  # (z_0, u_0, z_1, u_1, z_2) shifted: u_0 is the plan's u_1
    huge = np.array([1e120, 0.0])  # z^3 overflows: NaN in the NLP
    u, state = nmpc.predict(huge, state)
    assert not nmpc.last_steps[0].success
    np.testing.assert_array_equal(u, plan[2:3])
    u, state = nmpc.predict(huge, state)  # the plan is used up: u_ref
    np.testing.assert_array_equal(u, [0.0])
    assert nmpc.n_failures == 2 and state[0].warm_start is None
    u, state = nmpc.predict(START, state)
    assert nmpc.last_steps[0].success and np.all(np.abs(u) <= 1.0)
    assert [m.step for m in state] == [4]
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the solver and CasADi's NaN warnings are silent


@pytest.mark.parametrize("solver", ["sqpmethod", "ipopt"])
def test_solvers_print_nothing(plant, solver, capfd):
    nmpc = LatentNMPC(plant, horizon=5, solver=solver)
    state = None
    for _ in range(3):
        _, state = nmpc.predict(START, state)
    assert nmpc.n_failures == 0
    assert capfd.readouterr() == ("", "")


def test_batch_gives_the_actions_of_single_calls(plant):
    obs = np.array([[1.5, -1.0], [0.2, 0.3], [-0.8, 0.5]])
    nmpc = LatentNMPC(plant, horizon=8)
    batch, state = nmpc.predict(obs)
    batch2, state = nmpc.predict(obs + 0.1, state)
    assert batch.shape == (3, 1) and len(state) == 3
    for i, y in enumerate(obs):
        single, memory = nmpc.predict(y)
        single2, _ = nmpc.predict(y + 0.1, memory)
        assert single.shape == (1,)
        np.testing.assert_array_equal(single, batch[i])
        np.testing.assert_array_equal(single2, batch2[i])


def test_bad_input_raises_clear_errors(plant):
    nmpc = LatentNMPC(plant, horizon=3)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        nmpc.predict(np.zeros(3))
    with pytest.raises(ObservationError, match="non-finite"):
        nmpc.predict(np.array([0.0, np.nan]))
    with pytest.raises(ObservationError, match="non-finite"):
        nmpc.predict(np.array([[0.0, 0.0], [np.inf, 0.0]]))
    with pytest.raises(ValueError, match="one NMPCMemory per observation"):
        nmpc.predict(np.zeros((2, 2)), state=(NMPCMemory(),))
    with pytest.raises(ValueError, match="episode_start must have 2 entries"):
        nmpc.predict(np.zeros((2, 2)), episode_start=[True])
    for horizon in (0, -1, 2.5, True):
        with pytest.raises(MPCConfigError, match="horizon must be an integer >= 1"):
            LatentNMPC(plant, horizon=horizon)
    with pytest.raises(MPCConfigError, match="max_iter"):
        LatentNMPC(plant, max_iter=-1)
    with pytest.raises(MPCConfigError, match="tol"):
        LatentNMPC(plant, tol=0.0)
    with pytest.raises(UnknownNameError, match="did you mean 'ipopt'"):
        LatentNMPC(plant, solver="ipop")
    with pytest.raises(UnknownNameError, match="unknown cost 'decoded'"):
        LatentNMPC(plant, cost="decoded")
    with pytest.raises(TypeError, match="LatentPlant"):
        LatentNMPC(plant.latent)
    with pytest.raises(TypeError):
        LatentNMPC(plant, horizn=3)
