"""LQR and the linear MPC on a toy latent model (observations are the latent states)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from symctl.control.linear import LinearMPC, LinearMPCState, LQRController
from symctl.control.plant import LatentPlant, linearise
from symctl.errors import MPCConfigError
from symctl.symbolic.latent_model import LatentModel

# z1+ = 0.9 z1 + 0.2 z2 - 0.1 z1^3 + 0.5 u,  z2+ = -0.3 z1 + 1.05 z2 + 0.2 u
EXPONENTS = np.array([[1, 0, 0], [0, 1, 0], [3, 0, 0], [0, 0, 1]])
COEFFICIENTS = np.array([[0.9, -0.3], [0.2, 1.05], [-0.1, 0.0], [0.5, 0.2]])
TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9}


def toy_plant(bound: float = 1.0, cubic: bool = True, **kwargs) -> LatentPlant:
    coefficients = COEFFICIENTS if cubic else COEFFICIENTS * [[1], [1], [0], [1]]
    latent = LatentModel(EXPONENTS, coefficients, n_state=2, n_control=1)
    return LatentPlant.identity(
        latent, [-bound], [bound], 1.0, kwargs.pop("r_weight", 0.01), **kwargs
    )


@pytest.fixture(scope="module")
def plant() -> LatentPlant:
    return toy_plant()


@pytest.fixture(scope="module")
def lin(plant):
    return linearise(plant, [0.0, 0.0])


def closed_loop(plant, controller, z0, steps=60):
    """Run ``controller`` on the nonlinear latent map; return the final state, cost and moves."""
    z, state, cost, moves = np.asarray(z0, float), None, 0.0, []
    for _ in range(steps):
        if controller is None:
            u = np.zeros(plant.n_actions)
        else:
            u, state = controller.predict(z, state)
        moves.append(u)
        cost += plant.q_weight * z @ z + plant.r_weight * u @ u
        z = plant.latent.step(z, u)
    return z, cost, np.array(moves)


def test_toy_model_is_open_loop_unstable(lin):
    assert np.max(np.abs(np.linalg.eigvals(lin.A))) > 1.0
    assert lin.residual == 0.0


def test_lqr_solves_the_riccati_equation_and_stabilises(plant, lin):
    lqr = LQRController(plant, lin)
    a, b, q, r, p = lin.A, lin.B, lin.Q, lin.R, lqr.riccati
    gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    np.testing.assert_allclose(lqr.gain, gain, atol=1e-10)
    np.testing.assert_allclose(a.T @ p @ a - p - a.T @ p @ b @ gain + q, 0.0, atol=1e-10)
    assert np.all(np.abs(np.linalg.eigvals(a - b @ lqr.gain)) < 1.0)


def test_lqr_action_is_the_clipped_feedback(plant, lin):
    lqr = LQRController(plant, lin)
    z = np.array([[0.01, -0.02], [5.0, 5.0], [-5.0, -5.0]])
    u, state = lqr.predict(z, state="kept")
    np.testing.assert_allclose(u[0], -lqr.gain @ z[0], atol=1e-12)
    np.testing.assert_array_equal(u[1:], np.sign(-lqr.gain @ z[1:].T).T)  # saturated at +-1
    assert u.shape == (3, 1) and state == "kept"
    assert lqr.predict(z[0])[0].shape == (1,)


@pytest.mark.parametrize("z", [[0.01, -0.02], [-0.05, 0.03], [0.1, 0.1]])
def test_linear_mpc_first_move_equals_lqr_for_small_states(plant, lin, z):
    lqr, mpc = LQRController(plant, lin), LinearMPC(plant, lin, horizon=10, **TIGHT)
    step = mpc.solve(z)
    assert step.success and step.status == "solved"
    np.testing.assert_allclose(step.u, lqr.predict(np.array(z))[0], atol=1e-6)


def brute_force_plan(lin, bounds, z0, refs, horizon, riccati):
    """Minimise the MPC cost by simulating the affine model (independent of the QP): (N, m)."""
    m = lin.B.shape[1]

    def cost(du):
        du, dz, total = du.reshape(horizon, m), np.asarray(z0) - lin.z_eq, 0.0
        for k in range(horizon):
            total += du[k] @ lin.R @ du[k]
            dz = lin.A @ dz + lin.B @ du[k] + lin.c
            err = dz - refs[k]
            total += err @ (riccati if k == horizon - 1 else lin.Q) @ err
        return total

    box = [(lo - ue, hi - ue) for lo, hi, ue in zip(*bounds, lin.u_eq, strict=True)] * horizon
    best = minimize(
        cost,
        np.zeros(horizon * m),
        method="L-BFGS-B",
        bounds=box,
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000},
    )
    return lin.u_eq + best.x.reshape(horizon, m)


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_linear_mpc_minimises_its_cost_with_residual_reference_and_bounds(form):
    # Linearised away from the equilibrium (c != 0), tracking a varying reference, saturating.
    obs_ref = np.column_stack([np.linspace(0.0, 0.4, 12), np.linspace(0.1, -0.3, 12)])
    plant = toy_plant(bound=0.4, obs_ref=obs_ref)
    lin = linearise(plant, [0.3, -0.1])
    assert lin.residual > 1e-3
    mpc = LinearMPC(plant, lin, horizon=6, form=form, **TIGHT)
    assert mpc.form == form
    z0, t = np.array([0.9, -0.7]), 3
    refs = np.stack([plant.reference(t + k) for k in range(1, 7)]) - lin.z_eq
    expected = brute_force_plan(
        lin, (plant.action_low, plant.action_high), z0, refs, 6, mpc.riccati
    )
    step = mpc.solve(z0, t)
    assert step.success
    np.testing.assert_allclose(step.plan, expected, atol=1e-5)
    assert np.abs(step.u).max() == pytest.approx(0.4)  # the bound is active
    assert np.abs(step.plan).min() < 0.39  # and not everywhere


def test_linear_mpc_tracks_an_achievable_reference():
    # On the linear model with a nearly free input, a reachable trajectory is followed exactly.
    rng = np.random.default_rng(0)
    inputs = rng.uniform(-0.5, 0.5, 30)
    linear = toy_plant(cubic=False)
    traj = [np.array([0.2, -0.1])]
    for u in inputs:
        traj.append(linear.latent.step(traj[-1], [u]))
    plant = toy_plant(cubic=False, r_weight=1e-8, obs_ref=np.array(traj))
    mpc = LinearMPC(plant, linearise(plant, [0.0, 0.0]), horizon=5, **TIGHT)
    for t in (0, 7):
        np.testing.assert_allclose(mpc.solve(traj[t], t).u, [inputs[t]], atol=1e-4)


@pytest.mark.parametrize("soft", [None, 0.5])
def test_closed_loop_regulates_the_nonlinear_map(plant, lin, soft):
    z0 = [0.3, -0.2]
    _, zero_cost, _ = closed_loop(plant, None, z0)
    mpc = LinearMPC(plant, lin, soft_state_bound=soft)
    for controller in (LQRController(plant, lin), mpc):
        z, cost, _ = closed_loop(plant, controller, z0)
        assert np.abs(z).max() < 1e-4
        assert cost < 0.5 * zero_cost
    assert mpc.n_solves == 60 and mpc.n_failures == 0
    assert len(mpc.solve_times_s) == 60 and all(t > 0 for t in mpc.solve_times_s)


def test_bounds_are_respected_and_mpc_differs_from_clipped_lqr():
    plant = toy_plant(bound=0.3)
    lin = linearise(plant, [0.0, 0.0])
    mpc, lqr = LinearMPC(plant, lin), LQRController(plant, lin)
    z0 = [2.0, -1.5]
    z_mpc, cost_mpc, u_mpc = closed_loop(plant, mpc, z0)
    z_lqr, cost_lqr, u_lqr = closed_loop(plant, lqr, z0)
    assert np.all(np.abs(u_mpc) <= 0.3 + 1e-12) and mpc.n_failures == 0
    assert np.abs(u_mpc).max() == pytest.approx(0.3)  # saturation happens
    assert np.abs(u_mpc - u_lqr).max() > 1e-2
    assert np.abs(z_mpc).max() < 1e-3 and np.abs(z_lqr).max() < 1e-3
    assert cost_mpc < cost_lqr


def test_plans_stay_within_bounds(plant, lin):
    mpc = LinearMPC(plant, lin, horizon=8)
    step = mpc.solve([3.0, 3.0])
    assert step.plan.shape == (8, 1)
    assert np.all(np.abs(step.plan) <= 1.0)


def test_soft_state_bounds_keep_the_qp_feasible_outside_the_box(plant, lin):
    free = LinearMPC(plant, lin, **TIGHT)
    loose = LinearMPC(plant, lin, soft_state_bound=[10.0, np.inf], **TIGHT)
    soft = LinearMPC(plant, lin, soft_state_bound=0.05)
    z0 = [0.6, 0.5]  # far outside |z| <= 0.05
    step = soft.solve(z0)
    assert step.success and step.status == "solved"
    assert np.all(np.isfinite(step.u)) and np.abs(step.u).max() <= 1.0
    assert np.abs(step.plan - free.solve(z0).plan).max() > 1e-3  # the soft bound matters
    np.testing.assert_allclose(loose.solve(z0).u, free.solve(z0).u, atol=1e-6)  # inactive
    # one actuator, two states: the condensed form, 20 moves and a slack per bounded
    # state and stage (the sparse form adds the 40 predicted states)
    assert soft.form == "condensed" and soft.n_variables == 20 + 40
    assert loose.n_variables == 20 + 20
    assert LinearMPC(plant, lin, soft_state_bound=0.05, form="sparse").n_variables == 100


def test_the_two_forms_plan_alike_with_references_soft_bounds_and_warm_starts():
    # The sparse and the condensed QP are one problem: along a closed loop with a moving
    # reference, an active soft state bound and shifted warm starts, the plans agree.
    obs_ref = np.column_stack([np.linspace(0.0, 0.4, 30), np.linspace(0.1, -0.3, 30)])
    plant = toy_plant(bound=0.5, obs_ref=obs_ref)
    lin = linearise(plant, [0.3, -0.1])
    forms = {
        f: LinearMPC(plant, lin, horizon=8, soft_state_bound=[0.05, np.inf], form=f, **TIGHT)
        for f in ("sparse", "condensed")
    }
    assert forms["sparse"].n_variables == 8 * 2 + 8 + 8 and forms["condensed"].n_variables == 16
    z, previous = np.array([0.9, -0.7]), {f: None for f in forms}
    for t in range(25):
        steps = {f: mpc.solve(z, t, previous[f]) for f, mpc in forms.items()}
        assert all(step.success for step in steps.values())
        np.testing.assert_allclose(steps["sparse"].plan, steps["condensed"].plan, atol=1e-6)
        if t == 0:  # the soft bound binds: both pay slack, the same
            slacks = [step.qp_x[-8:] for step in steps.values()]
            assert slacks[0].max() > 1e-2
            np.testing.assert_allclose(slacks[0], slacks[1], atol=1e-6)
        previous = steps
        z = plant.latent.step(z, steps["sparse"].u)


def test_the_form_follows_the_shape_and_a_bad_form_is_refused(plant, lin):
    assert LinearMPC(plant, lin).form == "condensed"  # 1 actuator, 2 states
    # three actuators on two states: the sparse form
    wide = LatentModel(
        np.eye(5, dtype=int),
        np.array([[0.9, 0.0], [0.1, 0.8], [0.5, 0.0], [0.0, 0.5], [0.2, 0.2]]),
        n_state=2,
        n_control=3,
    )
    wide_plant = LatentPlant.identity(wide, [-1.0] * 3, [1.0] * 3)
    assert LinearMPC(wide_plant, linearise(wide_plant, [0.0, 0.0])).form == "sparse"
    with pytest.raises(MPCConfigError, match="form must be"):
        LinearMPC(plant, lin, form="dense")


def test_a_failed_solve_falls_back_to_the_shifted_plan(plant, lin):
    failing = LinearMPC(plant, lin, max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    first = failing.solve([0.3, 0.2])
    assert not first.success and first.status == "maximum iterations reached"
    np.testing.assert_array_equal(first.u, lin.u_eq)  # no plan yet: u_eq
    good = LinearMPC(plant, lin).solve([0.3, 0.2])
    second = failing.solve([0.1, 0.1], previous=good)
    assert not second.success
    np.testing.assert_allclose(second.u, good.plan[1], atol=1e-12)
    np.testing.assert_allclose(second.plan[:-1], good.plan[1:], atol=1e-12)
    assert failing.n_solves == 2 and failing.n_failures == 2
    failing.reset_statistics()
    assert (failing.n_solves, failing.n_failures, failing.solve_times_s) == (0, 0, [])


def test_a_saturated_fallback_stays_in_bounds():
    plant = toy_plant(bound=0.2)
    lin = linearise(plant, [0.0, 0.0], [0.5])  # u_eq outside the bounds
    failing = LinearMPC(plant, lin, max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    u, _ = failing.predict(np.array([0.3, 0.2]))
    assert np.all(np.isfinite(u)) and u[0] == pytest.approx(0.2)
    assert failing.n_failures == 1


def test_batch_equals_single_calls_and_episode_start_resets(plant, lin):
    obs = np.array([[0.3, -0.2], [0.5, 0.5], [-0.1, 0.4]])
    batch_mpc, single_mpc = LinearMPC(plant, lin), LinearMPC(plant, lin)
    u, state = batch_mpc.predict(obs)
    singles = [single_mpc.predict(row) for row in obs]
    np.testing.assert_allclose(u, np.stack([a for a, _ in singles]), atol=1e-9)
    assert u.shape == (3, 1) and singles[0][0].shape == (1,)
    assert isinstance(state, LinearMPCState)
    np.testing.assert_array_equal(state.steps, [1, 1, 1])
    assert all(step.success for step in state.previous)

    u2, state = batch_mpc.predict(obs, state)
    np.testing.assert_array_equal(state.steps, [2, 2, 2])
    _, state = batch_mpc.predict(obs, state, episode_start=np.array([False, True, False]))
    np.testing.assert_array_equal(state.steps, [3, 1, 3])
    with pytest.raises(ValueError, match="batch of 3"):
        batch_mpc.predict(obs[:2], state)


def test_the_step_counter_selects_the_reference():
    obs_ref = np.column_stack([np.linspace(0.0, 0.5, 10), np.zeros(10)])
    plant = toy_plant(obs_ref=obs_ref)
    mpc = LinearMPC(plant, linearise(plant, [0.0, 0.0]), horizon=4, **TIGHT)
    z = np.array([0.1, 0.0])
    _, state = mpc.predict(z)
    _, state = mpc.predict(z, state)
    u, _ = mpc.predict(z, state)  # the third call of the episode: t = 2
    np.testing.assert_allclose(u, mpc.solve(z, 2).u, atol=1e-7)
    assert np.abs(mpc.solve(z, 2).u - mpc.solve(z, 0).u).max() > 1e-3


def test_bad_input_is_a_clear_error(plant, lin):
    lqr, mpc = LQRController(plant, lin), LinearMPC(plant, lin, horizon=3)
    for controller in (lqr, mpc):
        with pytest.raises(ValueError, match=r"shape \(2,\)"):
            controller.predict(np.zeros(3))
        with pytest.raises(ValueError, match="not finite"):
            controller.predict(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    for horizon in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="horizon"):
            LinearMPC(plant, lin, horizon=horizon)
    with pytest.raises(ValueError, match="finite latent state"):
        mpc.solve([0.0, np.inf])
    with pytest.raises(ValueError, match="finite latent state"):
        mpc.solve([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="soft_state_bound"):
        LinearMPC(plant, lin, soft_state_bound=[-1.0, 1.0])
    with pytest.raises(ValueError, match="soft_state_bound"):
        LinearMPC(plant, lin, soft_state_bound=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="Unrecognized settings"):
        LinearMPC(plant, lin, solver_options={"warm_start_typo": True})


def test_a_linearisation_of_another_plant_is_rejected(lin):
    other = LatentPlant.identity(
        LatentModel(np.eye(3, dtype=int), np.eye(3)[:, :1], n_state=1, n_control=2),
        [-1, -1],
        [1, 1],
    )
    with pytest.raises(ValueError, match=r"linearisation.z_eq has shape \(2,\)"):
        LQRController(other, lin)


def test_lqr_warns_away_from_an_equilibrium(plant):
    with pytest.warns(UserWarning, match="not an equilibrium"):
        LQRController(plant, linearise(plant, [0.5, 0.0]))
