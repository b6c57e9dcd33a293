"""Residual policies on the P controller (``[ppo] feedback_gain``)."""

from __future__ import annotations

import numpy as np
import pytest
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

from symctl.config import PRESETS, ConfigError, config_from_dict
from symctl.controllers import ProportionalController, ZeroController
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.pipeline.control import analyze_run, run_plant
from symctl.pipeline.equations import export_equations
from symctl.rl import RescaleActions, train
from symctl.rl.observer import (
    LinearObserver,
    ObservedController,
    ObserverVecEnv,
    fit_observer,
)
from symctl.rl.wrappers import FeedbackVecEnv, Residual, ResidualController, residual_for


def test_the_residual_adds_the_p_command_and_clips_to_the_bounds():
    task = make_task("burgers-po")[0]
    residual = residual_for(task, 5.0)
    p = ProportionalController.for_task(task, 5.0)
    obs = np.random.default_rng(0).normal(0.0, 0.5, (3, task.n_obs))
    np.testing.assert_array_equal(residual(obs, np.zeros((3, 8))), p.act(obs))
    pushed = residual(obs, np.full((3, 8), 9.0))
    np.testing.assert_array_equal(pushed, np.clip(p.act(obs) + 9.0, -10.0, 10.0))
    assert pushed.max() == 10.0  # the bound, not beyond
    assert residual_for(task, 0.0) is None


def test_a_zero_residual_runs_the_p_controller_in_the_env_and_as_a_controller():
    task = make_task("burgers-fo", episode_steps=4)[0]
    residual = residual_for(task, 5.0)
    env, plain = RescaleActions(FeedbackVecEnv(PDEVecEnv(task, 2), residual)), PDEVecEnv(task, 2)
    env.seed(3)
    plain.seed(3)
    obs, seen = env.reset(), plain.reset()
    p = ProportionalController.for_task(task, 5.0)
    for step in range(6):  # across an episode's end: the feedback answers the new first state
        np.testing.assert_array_equal(obs, seen)
        obs, rewards, dones, _ = env.step(np.zeros((2, task.n_actions)))
        seen, expected, _, _ = plain.step(p.act(seen))
        np.testing.assert_array_equal(rewards, expected)
        assert dones.tolist() == [step == 3] * 2
    case = evaluation_task("burgers-fo")
    zero = ResidualController(ZeroController(task.n_actions), residual)
    both = [evaluate(c, "burgers-fo", seeds=(42,), task=case) for c in (zero, p)]
    np.testing.assert_array_equal(both[0].rewards, both[1].rewards)


def test_the_filter_of_a_residual_env_advances_with_the_applied_action():
    task = make_task("burgers-po")[0]
    observer = fit_observer(real_warmup(task, 400), 2, task.observation_noise_std)
    residual = residual_for(task, 5.0)
    env = ObserverVecEnv(RescaleActions(FeedbackVecEnv(PDEVecEnv(task, 2), residual)), observer)
    raw = PDEVecEnv(task, 2)
    env.seed(5)
    raw.seed(5)
    env.reset()
    seen = raw.reset()
    state = observer.start(seen)
    residuals = np.array([[0.1] * 8, [-0.2] * 8])  # in [-1, 1]: physical 1 and -2
    for _ in range(3):
        obs, _, _, _ = env.step(residuals)
        applied = residual(seen, residuals * 10)
        seen, _, _, _ = raw.step(applied)
        state = observer.advance(state, applied, seen)
        np.testing.assert_allclose(obs, state[0], rtol=1e-6)


@pytest.mark.parametrize("preset", ["burgers-po-k5-residual", "burgers-fo-baseline-residual"])
def test_a_residual_run_acts_with_the_feedback_and_reloads_the_same(preset, tmp_path):
    result = train(ablation_step(preset), seed=0, fast=True)
    observed = ablation_step(preset).ppo.observer
    kind = ObservedController if observed else ResidualController
    assert isinstance(result.controller, kind) and result.controller.residual is not None
    case = "burgers-po" if "-po-" in preset else "burgers-fo"
    run = reloads_the_same(result, tmp_path / "run", case)
    assert isinstance(run.controller, kind) and run.controller.residual is not None
    task = evaluation_task(case)
    again = evaluate(run.controller, case, seeds=(42,), task=task)
    # the feedback is part of what the real env receives, not the policy's output alone
    policy = run.controller.policy
    alone = ObservedController(policy, run.controller.observer) if observed else policy
    without = evaluate(alone, case, seeds=(42,), task=task)
    assert not np.array_equal(without.rewards, again.rewards)
    if observed:  # the analysis linearises the policy with its filter and its feedback
        export_equations(tmp_path / "run")
        loop = analyze_run(tmp_path / "run", n_starts=4)["ppo_closed_loop"]
        assert loop["with_observer"] and np.shape(loop["jacobian"]) == (4, 4)
        assert_linearises_the_real_loop(loop, run_plant(tmp_path / "run").plant, run.controller)


def test_the_closed_loop_of_a_zero_residual_is_the_feedbacks():
    from symctl.control.analysis import closed_loop_jacobian

    residual = Residual(_Gain(-2.0), np.array([-10.0]), np.array([10.0]))
    zero = closed_loop_jacobian(ScalarPlant(), lambda y: [0.0], [0.0], feedback=residual)
    direct = closed_loop_jacobian(ScalarPlant(), lambda y: -2 * y, [0.0])
    np.testing.assert_allclose(zero.jacobian, direct.jacobian, atol=1e-9)
    np.testing.assert_allclose(zero.eigenvalues.real, [0.7], atol=1e-8)
    np.testing.assert_allclose(zero.jacobian, [[0.9 - 0.1 * 2]], rtol=0, atol=1e-9)


@pytest.mark.parametrize("z", [0.5, -8.0])  # the feedback inside its bounds, and clipped
def test_the_closed_loop_with_a_filter_and_a_feedback_is_that_loops_derivative(z):
    from symctl.control.analysis import closed_loop_jacobian

    # the plant z' = 0.9 z + 0.1 u, a filter with a model of its own, u = clip(-2 z + 3 tanh(y))
    a, b, c, q, r = 0.8, 0.15, 0.05, 0.01, 0.25
    observer = LinearObserver(
        directions=[[1.0]],
        mean=[0.2],
        scale=[2.0],
        a=[[a]],
        b=[[b]],
        c=[c],
        r=[[r]],
        q=[[q]],
        y0=[0.0],
        p0=[[0.5]],
    )
    residual = Residual(_Gain(-2.0), np.array([-10.0]), np.array([10.0]))
    policy = lambda y: 3 * np.tanh(y)  # noqa: E731
    loop = closed_loop_jacobian(ScalarPlant(), policy, [z], observer=observer, feedback=residual)
    y = (z - 0.2) / 2  # the estimate at the noise-free measurement
    u = -2 * z + 3 * np.tanh(y)
    # the command's derivatives, zero where the bound is active (z = -8: u = 13 > 10)
    du_dz, du_dy = (-2.0, 3 / np.cosh(y) ** 2) if abs(u) < 10 else (0.0, 0.0)
    # y' = (1 - K) (a y + b u + c) + K (z' - 0.2) / 2 with z' = 0.9 z + 0.1 u
    gain = scalar_steady_gain(a, q, r)
    exact = [
        [0.9 + 0.1 * du_dz, 0.1 * du_dy],
        [
            (1 - gain) * b * du_dz + gain * (0.9 + 0.1 * du_dz) / 2,
            (1 - gain) * (a + b * du_dy) + gain * 0.1 * du_dy / 2,
        ],
    ]
    # float64 throughout: the default step (6e-6, times |z| = 8 for the clipped point) leaves
    # an error of about 1e-10
    np.testing.assert_allclose(loop.jacobian, exact, rtol=0, atol=1e-8)
    real = filtered_loop(ScalarPlant(), policy, observer, residual)
    np.testing.assert_allclose(central_jacobian(real, loop.z, 1e-5), exact, rtol=0, atol=1e-8)
    np.testing.assert_allclose(loop.u, [np.clip(u, -10, 10)], rtol=0, atol=1e-12)


class _Gain:
    def __init__(self, k):
        self.k = k

    def act(self, obs):
        return self.k * np.asarray(obs)


def test_feedback_gain_is_refused_where_there_is_no_p_controller():
    with pytest.raises(ConfigError, match="feedback_gain .* env 'ns' has none"):
        config_from_dict({"preset": "ns-baseline", "ppo": {"feedback_gain": 5.0}})
    with pytest.raises(ConfigError, match="feedback_gain must be >= 0"):
        config_from_dict({"preset": "burgers-fo-k5-paper", "ppo": {"feedback_gain": -1.0}})
    assert ablation_step("burgers-po-nu001-k5-residual").ppo.feedback_gain == 5.0
    assert ablation_step("burgers-po-nu001-k5-residual").ppo.observer  # the observed step's


def test_retired_switches_load_at_their_off_value_and_are_refused_otherwise():
    """Runs saved before the retirement record every key: at its off value a retired key
    loads as before; any other value is refused, since symctl no longer runs it."""
    from symctl.config import RETIRED, config_to_dict

    config = PRESETS["burgers-fo-k5-paper"]
    saved = config_to_dict(config)
    for (section, key), (off, _) in RETIRED.items():
        saved[section][key] = off
    assert config_from_dict(saved) == config
    toml = {"preset": "burgers-fo-k5-paper", "ppo": {"reward_scale": 1}}  # a TOML integer
    assert config_from_dict(toml) == config_from_dict({"preset": "burgers-fo-k5-paper"})
    with pytest.raises(ConfigError, match="episode_steps was retired"):
        config_from_dict({"preset": "burgers-fo-k5-paper", "surrogate": {"episode_steps": False}})
    for (section, key), (off, _) in RETIRED.items():
        other = not off if isinstance(off, bool) else off + 1
        data = {"preset": "burgers-fo-k5-paper", section: {key: other}}
        with pytest.raises(ConfigError, match=rf"\[{section}\] {key} was retired .* drop"):
            config_from_dict(data)
