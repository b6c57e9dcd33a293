"""The Burgers linearisation at zero and the LQR/LQG built on it (symctl.controllers.physics)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from helpers import Recorder

from symctl.controllers import make_baseline
from symctl.controllers.physics import (
    ExtendedKalmanState,
    KalmanState,
    PhysicsEKF,
    PhysicsLQG,
    PhysicsLQR,
    burgers_linearisation,
    empirical_prior,
    initial_prior,
    lqr_gain,
)
from symctl.envs import BurgersTask
from symctl.errors import DivergenceError
from symctl.evaluation import SEEDS, evaluate, evaluation_task

WINDOWS = ("train", "extrapolation")


def one_step_error(nu: float, state_scale: float, action_scale: float, seed: int = 0) -> float:
    """Relative error of ``A x + B u`` against one step of the real solver."""
    task = BurgersTask(nu=nu, backend="numpy")
    lin = burgers_linearisation(task)
    rng = np.random.default_rng(seed)
    x = state_scale * rng.uniform(-1, 1, (1, 256))
    u = action_scale * rng.uniform(-1, 1, (1, 8))
    exact = task.solver.step(x, u)[0]
    return float(np.linalg.norm(exact - (lin.A @ x[0] + lin.B @ u[0])) / np.linalg.norm(exact))


@pytest.mark.parametrize("nu", [1.0, 0.01])
@pytest.mark.parametrize("state_scale, action_scale", [(0.0, 1e-4), (1e-6, 1e-6)])
def test_linearisation_reproduces_one_solver_step(nu, state_scale, action_scale):
    # what is left is the nonlinear term, relative size ~ amplitude (1e-5 at nu = 0.01 from a
    # 1e-4 random state, whose grid-scale modes survive the step and steepen)
    assert one_step_error(nu, state_scale, action_scale) < 1e-6


@pytest.mark.parametrize("nu", [1.0, 0.01])
def test_linear_part_is_the_solvers_own_to_rounding(nu):
    # at amplitude 1e-10 the nonlinear term is ~1e-14 relative, so this measures how far the
    # ETDRK4 map of the solver (contour-integral coefficients) is from the exact exponential
    assert one_step_error(nu, 1e-10, 1e-10) < 1e-10


def test_linearisation_is_built_from_the_task():
    task = BurgersTask(nu=0.3, n_sensors=48, n_actuators=4, actuator_width=0.25)
    lin = burgers_linearisation(task)
    assert lin.A.shape == (256, 256) and lin.B.shape == (256, 4) and lin.C.shape == (48, 256)
    np.testing.assert_array_equal(lin.C, task.sensor_matrix)
    np.testing.assert_allclose(lin.A, lin.A.T, atol=1e-15)
    # the mean is conserved by A, and B adds the step times the actuator mean
    np.testing.assert_allclose(lin.A.sum(axis=0), 1.0, atol=1e-13)
    np.testing.assert_allclose(
        lin.B.mean(axis=0), task.solver.control_dt * task.solver.actuators.mean(axis=0)
    )
    assert (lin.q_weight, lin.r_weight) == (task.q_weight, task.r_weight)


@pytest.mark.parametrize("nu", [1.0, 0.1])
def test_reduced_riccati_gives_the_full_lqr_gain(nu):
    # on a 32-point grid the full Riccati equation is cheap; at nu = 1 only 7 of the 32 modes
    # are live, at nu = 0.1 23 are
    task = BurgersTask(nu=nu, n_grid=32, n_sensors=32)
    lin = burgers_linearisation(task)
    q, r = lin.q_weight * np.eye(32), lin.r_weight * np.eye(8)
    p = scipy.linalg.solve_discrete_are(lin.A, lin.B, q, r)
    full = np.linalg.solve(r + lin.B.T @ p @ lin.B, lin.B.T @ p @ lin.A)
    np.testing.assert_allclose(lqr_gain(lin), full, atol=1e-9 * np.abs(full).max())


def test_initial_prior_is_the_moments_of_the_uniform_initial_state():
    task = BurgersTask()
    mean, cov = initial_prior(task)
    samples = np.stack([task.sample_initial_state(np.random.default_rng(s)) for s in range(400)])
    assert np.abs(samples.mean() - mean.mean()) < 0.01
    assert np.abs(samples.var(axis=0).mean() - np.diag(cov).mean()) < 0.01
    np.testing.assert_array_equal(cov, np.eye(256) / 3)
    with pytest.raises(ValueError, match="no built-in prior"):
        initial_prior(BurgersTask(initial_condition="bell"))


def test_privileged_lqr_needs_the_noise_free_full_state():
    with pytest.raises(ValueError, match="privileged"):
        PhysicsLQR(BurgersTask())
    with pytest.raises(ValueError, match="privileged"):
        PhysicsLQR(BurgersTask(n_sensors=48, sensor_noise_std=0.0))
    with pytest.raises(ValueError, match="noisy sensors"):
        PhysicsLQG(BurgersTask(sensor_noise_std=0.0))


def per_step(result):
    return np.array([result.windows[w].per_step_mean for w in WINDOWS])


@pytest.fixture(scope="module")
def dev_results():
    """Dev-seed results at nu = 1, and the actions of the LQG runs."""
    clean = evaluation_task("burgers-fo", sensor_noise_std=0.0)
    fo, po = evaluation_task("burgers-fo"), evaluation_task("burgers-po")
    lqg_fo, lqg_po = Recorder(PhysicsLQG(fo)), Recorder(PhysicsLQG(po))
    return {
        "lqr": evaluate(PhysicsLQR(clean), "burgers-fo", SEEDS, task=clean),
        "p": evaluate(make_baseline("p", fo), "burgers-fo", SEEDS, task=fo),
        "p-clean": evaluate(make_baseline("p", clean), "burgers-fo", SEEDS, task=clean),
        "p-po": evaluate(make_baseline("p", po), "burgers-po", SEEDS, task=po),
        "zero": evaluate(make_baseline("zero", fo), "burgers-fo", SEEDS, task=fo),
        "lqg-fo": evaluate(lqg_fo, "burgers-fo", SEEDS, task=fo),
        "lqg-po": evaluate(lqg_po, "burgers-po", SEEDS, task=po),
        "actions": {"lqg-fo": np.array(lqg_fo.actions), "lqg-po": np.array(lqg_po.actions)},
    }


def test_privileged_lqr_beats_p_on_the_dev_seeds(dev_results):
    """LQR on the true state (a noise-free FO task: it is privileged) against P (k = 5).

    P runs on the benchmark's noisy sensors, and also on the same noise-free state.
    """
    lqr = per_step(dev_results["lqr"])
    assert dev_results["lqr"].diverged == 0
    assert np.all(lqr > per_step(dev_results["p"]))
    assert np.all(lqr > per_step(dev_results["p-clean"]))


def test_lqg_beats_zero_and_p_on_the_dev_seeds(dev_results):
    for name, p in (("lqg-fo", "p"), ("lqg-po", "p-po")):
        result, actions = dev_results[name], dev_results["actions"][name]
        assert result.diverged == 0 and np.all(np.isfinite(result.rewards))
        assert actions.shape == (100, len(SEEDS), 8) and np.all(np.abs(actions) <= 10.0)
        assert np.all(per_step(result) > per_step(dev_results["zero"]))
        assert np.all(per_step(result) > per_step(dev_results[p]))


def dense_kalman_gains(lqg, steps):
    """The textbook filter on the full 256-dimensional covariance (Joseph form)."""
    lin, cov, gains = lqg.linearisation, lqg.prior_cov, []
    c, noise = lin.C, lqg.noise_var * np.eye(len(lin.C))
    for _ in range(steps):
        gain = cov @ c.T @ np.linalg.inv(c @ cov @ c.T + noise)
        keep = np.eye(256) - gain @ c
        cov = lin.A @ (keep @ cov @ keep.T + gain @ noise @ gain.T) @ lin.A.T
        gains.append(gain)
    return gains


@pytest.mark.parametrize("case", ["burgers-fo", "burgers-po"])
def test_live_mode_filter_is_the_dense_kalman_filter(case):
    lqg = PhysicsLQG(evaluation_task(case))
    for t, gain in enumerate(dense_kalman_gains(lqg, 6)):
        np.testing.assert_allclose(lqg.filter_gain(t), gain, atol=1e-10)


def test_filter_resets_at_episode_start_and_is_deterministic():
    task = evaluation_task("burgers-po")
    rng = np.random.default_rng(0)
    observations = rng.normal(size=(8, 3, 48))
    restart = np.array([False, True, False])

    def run(controller, start_at=None):
        state, actions = None, []
        for k, obs in enumerate(observations):
            episode_start = np.ones(3, bool) if k == 0 else np.zeros(3, bool)
            if k == start_at:
                episode_start = restart
            action, state = controller.predict(obs, state, episode_start)
            actions.append(action)
        return np.array(actions), state

    lqg = PhysicsLQG(task)
    first, state = run(lqg)
    again, _ = run(lqg)
    fresh, _ = run(PhysicsLQG(task))
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, fresh)
    assert isinstance(state, KalmanState) and state.steps.tolist() == [8, 8, 8]
    # member 1 restarts at step 3: from then on it acts as a new episode on the same data
    restarted, state = run(lqg, start_at=3)
    assert state.steps.tolist() == [8, 5, 8]
    # (the other members are filtered in a smaller batch from then on: equal to rounding)
    np.testing.assert_allclose(restarted[:, [0, 2]], first[:, [0, 2]], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(restarted[:3, 1], first[:3, 1])
    single = PhysicsLQG(task)
    alone, single_state = [], None
    for k, obs in enumerate(observations[3:, 1]):
        action, single_state = single.predict(obs, single_state, np.array([k == 0]))
        alone.append(action)
    np.testing.assert_allclose(restarted[3:, 1], np.array(alone), rtol=1e-12, atol=1e-12)
    assert not np.allclose(restarted[3:, 1], first[3:, 1])


def test_the_extended_filter_is_the_kalman_filter_at_the_zero_state():
    """At the zero field the solver's Jacobian is the linearisation: the two filters agree.

    A zero first observation leaves both estimates at the prior mean 0 and the action at 0;
    the EKF's covariance after that step (the solver's Jacobian by finite differences) is then
    the LQG's, and the next update from the same observation gives the same estimate.
    """
    task = evaluation_task("burgers-po-nu001")
    ekf, lqg = PhysicsEKF(task), PhysicsLQG(task)
    zero = np.zeros((2, task.n_obs))
    action, state = ekf.predict(zero)
    _, lqg_state = lqg.predict(zero)
    assert isinstance(state, ExtendedKalmanState)
    np.testing.assert_array_equal(action, 0.0)
    np.testing.assert_allclose(state.prediction, 0.0, atol=1e-14)
    live = np.asarray(lqg._live_cov)  # Sigma_1 of the linear filter
    np.testing.assert_allclose(state.covariance[0], live, rtol=1e-5, atol=1e-8 * np.abs(live).max())
    small = 0.01 * np.random.default_rng(0).normal(size=(2, task.n_obs))
    action, state = ekf.predict(small, state)
    lqg_action, lqg_state = lqg.predict(small, lqg_state)
    np.testing.assert_allclose(state.estimate, lqg_state.estimate, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(action, lqg_action, rtol=1e-5, atol=1e-9)


def test_the_extended_filter_beats_the_kalman_filter_on_a_bell_front():
    """On the bell case's steep front the linearisation's filter lags; the EKF follows it.

    First dev seed, train window: measured +155 per step (+42 to +199 over the five dev
    seeds; +78 on average over the test set, reports/headroom.md).
    """
    task = evaluation_task("burgers-fo-bell")
    prior = empirical_prior(task, 20)
    seeds = SEEDS[:1]
    ekf = evaluate(PhysicsEKF(task, *prior), "burgers-fo-bell", seeds, task=task)
    lqg = evaluate(PhysicsLQG(task, *prior), "burgers-fo-bell", seeds, task=task)
    assert ekf.diverged == lqg.diverged == 0
    gain = ekf.windows["train"].per_step_mean - lqg.windows["train"].per_step_mean
    assert gain > 50.0, gain


def test_the_extended_filter_refuses_bad_input_and_reports_divergence():
    task = evaluation_task("burgers-fo")
    with pytest.raises(ValueError, match="noisy sensors"):
        PhysicsEKF(evaluation_task("burgers-fo", sensor_noise_std=0.0))
    ekf = PhysicsEKF(task)
    _, state = ekf.predict(np.zeros((2, task.n_obs)))
    with pytest.raises(ValueError, match="batch of 2"):
        ekf.predict(np.zeros((3, task.n_obs)), state)
    with pytest.raises(ValueError, match="episode_start"):
        ekf.predict(np.zeros((2, task.n_obs)), state, np.ones(3, bool))
    with pytest.raises(DivergenceError, match="not finite"):
        ekf.predict(np.full((1, task.n_obs), 1e200))
    with pytest.raises(TypeError, match="depends on the state"):
        ekf.filter_gain(1)
