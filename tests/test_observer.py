"""The Kalman-filter observer between the sensors and the policy (``[ppo] observer``)."""

from __future__ import annotations

from itertools import pairwise
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg
from helpers import (
    ScalarPlant,
    ablation_step,
    assert_linearises_the_real_loop,
    central_jacobian,
    filtered_loop,
    real_warmup,
    reloads_the_same,
    scalar_steady_gain,
)

from symctl.config import ConfigError, config_from_dict
from symctl.controllers import ProportionalController
from symctl.data import TransitionBuffer
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.pipeline.control import analyze_run, run_plant
from symctl.pipeline.equations import export_equations
from symctl.rl import RescaleActions, train
from symctl.rl.observer import (
    FilteredController,
    LinearObserver,
    ObservedController,
    ObserverVecEnv,
    fit_observer,
)
from symctl.rl.wrappers import Residual
from symctl.runs import RunFileError, load_run


def _scalar_observer(**changes):
    """A random walk ``y' = y + 0.05 u`` seen through one sensor of noise variance 0.25."""
    arrays = {
        "directions": [[1.0]],
        "mean": [0.0],
        "scale": [1.0],
        "a": [[1.0]],
        "b": [[0.05]],
        "c": [0.0],
        "r": [[0.25]],
        "q": [[1e-4]],
        "y0": [0.1],
        "p0": [[0.5]],
    }
    return LinearObserver(**{**arrays, **changes})


def test_the_filter_is_the_textbook_kalman_recursion():
    observer = _scalar_observer()
    rng = np.random.default_rng(0)
    ys, us = rng.normal(size=(12, 3, 1)), rng.normal(size=(11, 3, 1))
    state = observer.start(ys[0])
    m, p = np.full(3, 0.1), 0.5  # the same recursion written out for one state
    gain = p / (p + 0.25)
    m, p = m + gain * (ys[0, :, 0] - m), (1 - gain) * p
    np.testing.assert_allclose(state[0][:, 0], m, rtol=0, atol=1e-15)
    for u, y in zip(us, ys[1:], strict=True):
        state = observer.advance(state, u, y)
        m, p = m + 0.05 * u[:, 0], p + 1e-4
        gain = p / (p + 0.25)
        m, p = m + gain * (y[:, 0] - m), (1 - gain) * p
        np.testing.assert_allclose(state[0][:, 0], m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(state[1][:, 0, 0], p, rtol=0, atol=1e-15)


def _synthetic_buffer(closed_loop_gain=None, noise=0.5, episodes=150, seed=0):
    """Episodes of ``s' = diag(1, 0.6) s + B u`` seen through 16 sensors with white noise.

    The first 50 episodes take random actions (warm-up); the rest random ones too or, with
    ``closed_loop_gain``, ``u = -gain * (the first sensor mode of the noisy observation)``.
    """
    rng = np.random.default_rng(seed)
    modes = np.linalg.qr(rng.normal(size=(16, 2)))[0].T * 4  # (2, 16), rows of norm 4
    a, b = np.diag([1.0, 0.6]), rng.normal(size=(2, 3)) * 0.2
    buffer = TransitionBuffer(16, 3, capacity=episodes * 20)
    for episode in range(episodes):
        s = rng.normal(size=2) * 0.5
        observations, actions = [], []
        for _ in range(21):
            observations.append(s @ modes + noise * rng.normal(size=16))
            if closed_loop_gain is None or episode < 50:
                u = rng.uniform(-1, 1, 3)
            else:
                u = -closed_loop_gain * (observations[-1] @ modes[0] / 16) * np.ones(3)
            actions.append(u)
            s = a @ s + b @ u
        buffer.add_episode(np.array(observations), np.array(actions[:-1]), warmup=episode < 50)
    return buffer


def test_the_fit_recovers_a_noisy_linear_system_where_least_squares_does_not():
    buffer = _synthetic_buffer()
    observer = fit_observer(buffer, 2, noise_std=0.5)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(observer.a).real), [0.6, 1.0], atol=0.05)
    # the same regression without instruments attenuates the persistent mode
    y = observer.measure(buffer.observations)
    features = np.c_[y, buffer.actions, np.ones(len(y))]
    plain = np.linalg.lstsq(features, observer.measure(buffer.next_observations), rcond=None)[0]
    slow_and_fast = np.sort(np.linalg.eigvals(plain[:2].T).real)
    assert slow_and_fast[0] < 0.5 and slow_and_fast[1] < 0.95  # (the truth: 0.6 and 1)
    # the measurement noise is the sensors' seen through the standardised projection
    expected = (observer.directions / observer.scale**2) @ observer.directions.T * 0.25
    np.testing.assert_allclose(observer.r, expected, rtol=1e-12)
    for covariance in (observer.q, observer.p0):
        assert np.all(np.linalg.eigvalsh(covariance) > 0)
    # the process noise is at least the floor's share of the mean measurement variance
    floor = 0.03 * np.trace(observer.r) / 2
    assert np.linalg.eigvalsh(observer.q).min() >= floor * (1 - 1e-12)


def test_closed_loop_actions_do_not_instrument_themselves():
    # a policy's action carries the sensor noise; taken as exogenous it biases the model
    buffer = _synthetic_buffer(closed_loop_gain=3.0)
    observer = fit_observer(buffer, 2, noise_std=0.5)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(observer.a).real), [0.6, 1.0], atol=0.05)


def test_bad_observers_and_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"q must be finite with shape \(1, 1\)"):
        _scalar_observer(q=[[np.nan]])
    with pytest.raises(ValueError, match="b must be finite"):
        _scalar_observer(b=[[0.05, 1.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="q must be a symmetric positive semi-definite"):
        _scalar_observer(q=[[-1.0]])
    with pytest.raises(ValueError, match="scale must be positive"):
        _scalar_observer(scale=[0.0])
    observer = _scalar_observer()
    state = observer.start(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="finite observations of shape"):
        observer.advance(state, np.zeros((2, 1)), [[0.0], [np.nan]])
    with pytest.raises(ValueError, match=r"finite actions of shape \(2, 1\)"):
        observer.advance(state, np.zeros((3, 1)), np.zeros((2, 1)))
    observer.save(tmp_path / "observer.npz")
    again = LinearObserver.load(tmp_path / "observer.npz")
    for name in ("directions", "a", "b", "q", "p0"):
        np.testing.assert_array_equal(getattr(again, name), getattr(observer, name))
    np.savez(tmp_path / "other.npz", a=np.eye(1))
    with pytest.raises(ValueError, match="is not an observer: it lacks"):
        LinearObserver.load(tmp_path / "other.npz")
    with np.load(tmp_path / "observer.npz") as saved:  # the same arrays, compressed
        np.savez_compressed(tmp_path / "packed.npz", **{k: saved[k] for k in saved.files})
    with pytest.raises(ValueError, match="is compressed"):
        LinearObserver.load(tmp_path / "packed.npz")
    with pytest.raises(ValueError, match="need two arrays"):
        fit_observer(TransitionBuffer(16, 3), 2, 0.5)
    with pytest.raises(ValueError, match="process_floor must be a finite number >= 0"):
        fit_observer(_synthetic_buffer(episodes=4), 2, 0.5, process_floor=-0.1)
    with pytest.raises(ConfigError, match="observer = true filters the projection"):
        config_from_dict({"preset": "burgers-fo-k5-paper", "ppo": {"observer": True}})
    with pytest.raises(ValueError, match="noise_std must be a finite number"):
        fit_observer(_synthetic_buffer(episodes=4), 2, float("nan"))
    noiseless = {"ppo": {"observer": True}, "surrogate": {"observation_noise": False}}
    with pytest.raises(ConfigError, match="needs \\[surrogate\\] observation_noise = true"):
        config_from_dict({"preset": "burgers-fo-k5-linear-id", **noiseless})
    with pytest.raises(ConfigError, match="observer = true is for Dyna runs"):
        config_from_dict(
            {"preset": "burgers-fo-baseline", "ppo": {"observer": True, "projection": 2}}
        )


def test_the_env_wrapper_filters_and_restarts_at_episode_ends():
    task, _ = make_task("burgers-po", episode_steps=3)
    observer = fit_observer(real_warmup(task, 400), 2, task.observation_noise_std)
    env = ObserverVecEnv(RescaleActions(PDEVecEnv(task, 2)), observer)
    raw = PDEVecEnv(task, 2)  # the same members, stepped without the wrapper
    env.seed(7)
    raw.seed(7)
    obs = env.reset()
    state = observer.start(raw.reset())
    assert obs.shape == (2, 2) and obs.dtype == np.float32
    actions = np.array([[0.5] * 8, [-0.25] * 8])  # in [-1, 1]: physical 5 and -2.5
    for step in range(4):
        np.testing.assert_allclose(obs, state[0], rtol=1e-6)
        obs, _, dones, infos = env.step(actions)
        seen, _, raw_dones, raw_infos = raw.step(actions * 10)
        assert dones.tolist() == raw_dones.tolist() == [step == 2] * 2
        if step == 2:  # the terminal estimate: the filter of the terminal observation
            terminal = np.array([info["terminal_observation"] for info in raw_infos])
            final = observer.advance(state, actions * 10, terminal)[0]
            for i in range(2):
                np.testing.assert_allclose(infos[i]["terminal_observation"], final[i], rtol=1e-6)
            state = observer.start(seen)  # and a new episode starts the filter afresh
        else:
            state = observer.advance(state, actions * 10, seen)


def test_a_filter_fitted_to_random_steps_with_lqr_beats_the_p_controller():
    # the point of the observer: memory; a memoryless feedback is capped near P on nu = 1
    task = make_task("burgers-fo")[0]
    observer = fit_observer(real_warmup(task, 2400), 2, task.observation_noise_std)
    a, b = observer.a, observer.b
    cost = 100 * (observer.directions * observer.scale**2) @ observer.directions.T
    weight = 0.01 * np.eye(task.n_actions)
    s = scipy.linalg.solve_discrete_are(a, b, cost, weight)
    gain = np.linalg.solve(weight + b.T @ s @ b, b.T @ s @ a)

    class Lqr:
        def __init__(self, measure=None):
            self.measure = measure  # None: the input is the filter's estimate

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            z = obs if self.measure is None else self.measure(obs)
            return np.clip(-z @ gain.T, task.action_low, task.action_high), None

    case = evaluation_task("burgers-fo")
    filtered = evaluate(ObservedController(Lqr(), observer), "burgers-fo", task=case)
    p = evaluate(ProportionalController.for_task(case), "burgers-fo", task=case)
    memoryless = evaluate(Lqr(observer.measure), "burgers-fo", task=case)  # no filter
    reward = {
        name: result.windows["train"].per_step_mean
        for name, result in (("filtered", filtered), ("p", p), ("memoryless", memoryless))
    }
    assert reward["filtered"] > 1.5 * reward["p"]  # rewards are negative: 1.5x less cost
    assert reward["memoryless"] < reward["p"]


def test_an_observed_run_saves_reloads_and_evaluates_the_same(tmp_path):
    result = train(ablation_step("burgers-po-k5-observed"), seed=0, fast=True)
    assert isinstance(result.controller, ObservedController)
    run = reloads_the_same(result, tmp_path / "run", "burgers-po")
    assert isinstance(run.controller, ObservedController)
    # the analysis linearises the policy together with its filter's states
    export_equations(tmp_path / "run")
    loop = analyze_run(tmp_path / "run", n_starts=4)["ppo_closed_loop"]
    assert loop["with_observer"] and np.shape(loop["jacobian"]) == (4, 4)  # 2 latent, 2 filter
    assert_linearises_the_real_loop(loop, run_plant(tmp_path / "run").plant, run.controller)
    (tmp_path / "run" / "observer.npz").unlink()
    with pytest.raises(RunFileError, match="observer.npz"):
        load_run(tmp_path / "run")


def test_the_filtered_closed_loop_has_the_separation_principles_eigenvalues():
    from symctl.control.analysis import closed_loop_jacobian

    observer = _scalar_observer(a=[[0.9]], b=[[0.1]], q=[[0.01]], y0=[0.0])
    gain = observer.steady_gain()[0, 0]
    state = observer.start(np.zeros((1, 1)))  # the filter's own covariance converges to it
    for _ in range(200):
        state = observer.advance(state, np.zeros((1, 1)), np.zeros((1, 1)))
    prior = 0.81 * state[1][0, 0, 0] + 0.01
    assert gain == pytest.approx(prior / (prior + 0.25), rel=1e-10)
    loop = closed_loop_jacobian(ScalarPlant(), lambda y: -2 * y, [0.0], observer=observer)
    # an exact model: the controller's pole 0.9 - 0.1 * 2 and the estimator's 0.9 (1 - K)
    expected = sorted([0.7, 0.9 * (1 - gain)])
    np.testing.assert_allclose(sorted(loop.eigenvalues.real), expected, atol=1e-8)
    assert loop.jacobian.shape == (2, 2) and loop.stable
    # z' = 0.9 z - 0.2 y and y' = 0.7 y + K (z' - 0.7 y), the matrix itself; and the
    # differences of the filtered loop composed from the parts (a linear map: no truncation
    # error, rounding about 1e-16 / 1e-5)
    exact = [[0.9, -0.2], [0.9 * gain, 0.7 - 0.9 * gain]]
    assert gain == pytest.approx(scalar_steady_gain(0.9, 0.01, 0.25), rel=1e-12)
    np.testing.assert_allclose(loop.jacobian, exact, rtol=0, atol=1e-9)
    real = filtered_loop(ScalarPlant(), lambda y: -2 * y, observer)
    np.testing.assert_allclose(central_jacobian(real, loop.z, 1e-5), exact, rtol=0, atol=1e-9)


def test_the_filtered_closed_loop_is_linearised_with_the_filters_own_model():
    from symctl.control.analysis import closed_loop_jacobian

    # a filter whose model is not the plant's, a nonlinear policy, away from the origin
    a, b, c, q, r = 0.8, 0.15, 0.05, 0.01, 0.25
    observer = _scalar_observer(mean=[0.2], scale=[2.0], a=[[a]], b=[[b]], c=[c], q=[[q]])
    policy = lambda y: 3 * np.tanh(y)  # noqa: E731
    loop = closed_loop_jacobian(ScalarPlant(), policy, [0.5], observer=observer)
    y = (0.5 - 0.2) / 2  # the estimate at the noise-free measurement
    np.testing.assert_allclose(loop.z, [0.5, y], rtol=0, atol=1e-15)
    # z' = 0.9 z + 0.1 u with u = 3 tanh(y), and y' = (1 - K) (a y + b u + c) + K (z' - 0.2) / 2
    gain, du = scalar_steady_gain(a, q, r), 3 / np.cosh(y) ** 2
    exact = [
        [0.9, 0.1 * du],
        [gain * 0.9 / 2, (1 - gain) * (a + b * du) + gain * 0.1 * du / 2],
    ]
    # float64 throughout: the default step (6e-6) leaves an error of about 1e-10
    np.testing.assert_allclose(loop.jacobian, exact, rtol=0, atol=1e-8)
    real = filtered_loop(ScalarPlant(), policy, observer)
    np.testing.assert_allclose(central_jacobian(real, loop.z, 1e-5), exact, rtol=0, atol=1e-8)
    np.testing.assert_allclose(loop.residual, np.linalg.norm(real(loop.z) - loop.z), rtol=1e-12)


def test_the_composed_loop_steps_as_the_observed_controller_does():
    # the map the Jacobians are checked against is the controller's own closed loop
    observer = _scalar_observer(mean=[0.2], scale=[2.0], a=[[0.8]], b=[[0.15]], c=[0.05])
    feedback = Residual(SimpleNamespace(act=lambda obs: -2 * obs), np.array([-10.0]), [10.0])

    class Tanh:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return 3 * np.tanh(obs), None

    controller, plant = ObservedController(Tanh(), observer, feedback), ScalarPlant()
    real = filtered_loop(plant, lambda y: 3 * np.tanh(y), observer, feedback)
    z, state, states = np.array([1.0]), None, []
    for step in range(400):  # the filter's covariance settles long before step 390
        if step == 390:
            z = np.array([4.0])  # a kick: the steps compared are a transient, not a fixed point
        u, state = controller.predict(plant.decode(z)[None], state)
        states.append(np.r_[z, state[0][0][0]])  # the latent state and the filter's estimate
        z = plant.step()(z, u[0])
    for before, after in pairwise(states[390:]):
        np.testing.assert_allclose(real(before), after, rtol=0, atol=1e-12)
    assert np.ptp(np.array(states[390:]), axis=0).min() > 0.1


def test_a_filtered_controller_acts_on_the_reconstruction_of_the_estimate():
    observer = fit_observer(_synthetic_buffer(episodes=60), 2, noise_std=0.5)
    y = np.random.default_rng(3).normal(size=(4, 2))
    np.testing.assert_allclose(observer.measure(observer.reconstruct(y)), y, atol=1e-12)

    class Recorder:
        n_failures = 3

        def __init__(self):
            self.seen = []

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.seen.append(obs)
            return np.ones((len(obs), 3)), (state or 0) + 1

    inner = Recorder()
    controller = FilteredController(inner, observer)
    obs = _synthetic_buffer(episodes=2, seed=5).observations[:2]
    action, state = controller.predict(obs)
    np.testing.assert_allclose(inner.seen[0], observer.reconstruct(observer.start(obs)[0]))
    _, state = controller.predict(obs, state, np.array([False, True]))
    expected = observer.advance(observer.start(obs), action, obs)[0]
    expected[1] = observer.start(obs[1:])[0][0]  # member 1 starts a new episode
    np.testing.assert_allclose(inner.seen[1], observer.reconstruct(expected))
    assert state[2] == 2 and controller.n_failures == 3  # its own state and failures pass on
