"""Contracts of the env layer: Gymnasium and SB3 APIs, seeding, batching, bad input, divergence."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import symctl
from symctl.envs import VectorPDEEnv, make_env, make_task, make_vec_env
from symctl.envs.vec import PDEVecEnv
from symctl.errors import ActionError, InitialStateError, UnknownNameError

# check_env warnings that follow from the design, each with its reason:
ALLOWED_WARNINGS = [
    # Actions are physical units (Burgers +-10, NS lid velocity [-1, 5]) so that MPC bounds and
    # RL agree; the RL side rescales to [-1, 1] with a wrapper.
    ".*symmetric and normalized space",
    # Observations are states plus unbounded Gaussian sensor noise; no finite box holds them.
    ".*A Box observation space (minimum|maximum) value is",
]


@pytest.mark.parametrize("env_id", ["symctl/Burgers-v0", "symctl/NavierStokes2D-v0"])
def test_check_env_passes_with_warnings_as_errors(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for pattern in ALLOWED_WARNINGS:
            warnings.filterwarnings("ignore", message=pattern)
        check_env(env, skip_render_check=True)


def _episode(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs, info["state"]]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out += [obs, np.array(reward), info["state"]]
    return out


@pytest.mark.parametrize("preset", ["burgers-po", "ns"])
def test_seeding_gives_bitwise_identical_episodes(preset):
    env = make_env(preset)
    actions = np.random.default_rng(0).uniform(0, 1, (5, env.task.n_actions))
    first, second = _episode(env, 7, actions), _episode(make_env(preset), 7, actions)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    other = _episode(env, 8, actions)
    assert not np.array_equal(first[0], other[0])


@pytest.mark.parametrize("preset", ["burgers-po", "ns"])
def test_batched_and_single_envs_agree(preset):
    n, seed = 3, 11
    venv = make_vec_env(preset, n)
    singles = [make_env(preset) for _ in range(n)]
    rng = np.random.default_rng(1)
    actions = rng.uniform(0, 2, (4, n, venv.task.n_actions))
    obs, infos = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
    for a in actions:
        obs, reward, _, _, infos = venv.step(a)
        for i, env in enumerate(singles):
            o, r, *_, info = env.step(a[i])
            np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-12 * (1 + np.abs(o).max()))
            np.testing.assert_allclose(reward[i], r, rtol=1e-12)
            np.testing.assert_allclose(infos["state"][i], info["state"], atol=1e-12 * 10)


def test_make_vec_uses_the_batched_entry_point_and_next_step_autoreset():
    venv = gym.make_vec("symctl/Burgers-v0", num_envs=2, episode_steps=2, n_sensors=48)
    assert isinstance(venv.unwrapped, VectorPDEEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    venv.reset(seed=0)
    zeros = np.zeros((2, 8))
    _, _, term, trunc, _ = venv.step(zeros)
    assert not trunc.any() and not term.any()
    _, _, term, trunc, infos = venv.step(zeros)
    assert trunc.all() and not term.any()  # time limits are truncation, never termination
    obs, reward, term, trunc, infos = venv.step(zeros)  # the autoreset step
    np.testing.assert_array_equal(reward, 0.0)
    np.testing.assert_array_equal(infos["t"], 0)
    assert not (term | trunc).any()


def test_reset_mask_resets_only_the_masked_members():
    venv = make_vec_env("burgers-po", 2)
    venv.reset(seed=0)
    obs1, *_ = venv.step(np.zeros((2, 8)))
    obs2, infos2 = venv.reset(seed=5, options={"reset_mask": np.array([False, True])})
    assert infos2["t"].tolist() == [1, 0]
    np.testing.assert_array_equal(obs2[0], obs1[0])  # the unmasked member is untouched
    single, _ = make_env("burgers-po").reset(seed=6)  # member 1 of a batch seeded 5
    np.testing.assert_array_equal(obs2[1], single)


def test_autoreset_step_ignores_the_action_and_starts_a_fresh_episode():
    venv = make_vec_env("burgers-fo", 1, episode_steps=1, sensor_noise_std=0.0)
    venv.reset(seed=3, options={"initial_state": np.zeros(256)})
    venv.step(np.zeros((1, 8)))  # truncates
    obs, reward, term, trunc, infos = venv.step(np.full((1, 8), 10.0))
    assert reward[0] == 0.0 and not (term[0] or trunc[0]) and infos["t"][0] == 0
    np.testing.assert_array_equal(obs[0], venv.task.observe(infos["state"])[0])
    assert np.abs(infos["state"][0]).max() <= 1.0  # a fresh uniform initial state, not forced


def test_vector_infos_carry_gymnasium_masks():
    venv = make_vec_env("burgers-po", 2)
    _, infos = venv.reset(seed=0)
    assert infos["_state"].all() and infos["_t"].all()
    *_, infos = venv.step(np.zeros((2, 8)))
    assert infos["_diverged"].all()


def test_per_member_initial_states():
    states = [np.full(256, 0.1), np.full(256, -0.2), np.full(256, 0.3)]
    venv = make_vec_env("burgers-fo", 3, sensor_noise_std=0.0)
    obs, infos = venv.reset(seed=0, options={"initial_state": states})  # a list of states
    np.testing.assert_array_equal(infos["state"], np.stack(states))
    # with a mask, the masked members take their own entries of a per-member array
    mask = np.array([False, True, True])
    _, infos = venv.reset(options={"initial_state": -np.stack(states), "reset_mask": mask})
    np.testing.assert_array_equal(infos["state"][1:], -np.stack(states)[1:])
    np.testing.assert_array_equal(infos["state"][0], states[0])
    ns = make_vec_env("ns", 2)
    _, infos = ns.reset(options={"initial_state": np.array([[1.0, 2, 3], [4, 5, 6]])})
    assert infos["state"][1, 0, 0].tolist() == [4.0, 5.0, 6.0]
    _, infos = ns.reset(options={"initial_state": [1.0, 2.0, 3.0]})  # one for all
    assert infos["state"][:, 5, 5].tolist() == [[1.0, 2.0, 3.0]] * 2


def test_batched_torch_backend_agrees_with_the_single_numpy_env():
    n = 32  # from 32 members on, backend="auto" steps the batch with torch's FFT
    venv = make_vec_env("burgers-po", n)
    single = make_env("burgers-po")
    rng = np.random.default_rng(2)
    obs, _ = venv.reset(seed=100)
    o, _ = single.reset(seed=100 + n - 1)
    np.testing.assert_array_equal(obs[-1], o)
    for _ in range(3):
        a = rng.uniform(-5, 5, (n, 8))
        obs, reward, *_ = venv.step(a)
        o, r, *_ = single.step(a[-1])
        np.testing.assert_allclose(obs[-1], o, rtol=0, atol=1e-12)
        np.testing.assert_allclose(reward[-1], r, rtol=1e-12)


def test_sb3_vecenv_resets_on_done_with_terminal_observation():
    task, _ = make_task("burgers-po", episode_steps=3)
    venv = PDEVecEnv(task, 2)
    venv.seed(4)
    first = venv.reset()
    single = make_env("burgers-po", episode_steps=3)
    o, _ = single.reset(seed=5)
    np.testing.assert_array_equal(first[1], o)
    for k in range(3):
        obs, rewards, dones, infos = venv.step(np.zeros((2, 8)))
        o, r, *_ = single.step(np.zeros(8))
        assert dones.tolist() == [k == 2, k == 2]
    np.testing.assert_allclose(infos[1]["terminal_observation"], o, atol=1e-12)
    assert infos[1]["TimeLimit.truncated"] is True
    assert infos[0]["t"] == 3  # the info describes the finished transition ...
    assert not np.array_equal(obs[1], o)  # ... while obs already starts the next episode


def test_sb3_vecenv_reports_divergence_and_refreshes_reset_infos():
    task, _ = make_task("burgers-fo", sensor_noise_std=0.0, divergence_bound=2.0)
    venv = PDEVecEnv(task, 2)
    venv.set_options([{"initial_state": np.full(256, 1.5)}, {"initial_state": np.zeros(256)}])
    venv.reset()
    assert venv.reset_infos[0]["t"] == 0
    np.testing.assert_array_equal(venv.reset_infos[0]["state"], 1.5)
    obs, rewards, dones, infos = venv.step(np.full((2, 8), 10.0))
    assert dones.tolist() == [True, False]
    assert infos[0]["diverged"] and infos[0]["TimeLimit.truncated"] is False
    assert np.isfinite(rewards).all() and "terminal_observation" in infos[0]
    assert np.abs(venv.reset_infos[0]["state"]).max() <= 1.0  # member 0 was reset
    with pytest.raises(ValueError, match="did you mean 'initial_state'"):
        venv.set_options({"initial_sate": np.zeros(256)})
        venv.reset()
    with pytest.raises(ActionError, match=r"\(2, 8\)"):
        venv.step(np.zeros(16))


def test_sb3_check_env_accepts_the_single_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3 repeats Gymnasium's advice on action scaling
        sb3_check_env(make_env("burgers-po"))


# ---- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "action",
    [np.zeros(7), np.zeros((1, 8)), np.full(8, np.nan), np.r_[np.inf, np.zeros(7)], "left"],
)
def test_bad_actions_raise_action_error(action):
    env = make_env("burgers-fo")
    env.reset(seed=0)
    with pytest.raises(ActionError, match="action must"):
        env.step(action)


def test_bad_vector_actions_raise_action_error():
    venv = make_vec_env("burgers-fo", 2)
    venv.reset(seed=0)
    with pytest.raises(ActionError, match=r"\(2, 8\)"):
        venv.step(np.zeros(8))


def test_unknown_preset_says_what_is_known():
    with pytest.raises(UnknownNameError, match="did you mean 'burgers-po'.*known: burgers-fo"):
        make_env("burgers-p0")


def test_unknown_constructor_argument_is_a_type_error_with_a_suggestion():
    with pytest.raises(TypeError, match="'n_sensor'.*did you mean 'n_sensors'"):
        gym.make("symctl/Burgers-v0", n_sensor=48)
    with pytest.raises(TypeError, match="'viscosty'.*did you mean 'viscosity'"):
        make_env("ns", viscosty=0.2)


@pytest.mark.parametrize(
    ("preset", "state"),
    [
        ("burgers-fo", np.zeros(255)),
        ("burgers-fo", np.full(256, np.nan)),
        ("ns", np.zeros((21, 21, 2))),
        ("ns", [1.0, 2.0]),
    ],
)
def test_wrong_initial_state_raises(preset, state):
    env = make_env(preset)
    with pytest.raises(InitialStateError, match="initial_state must"):
        env.reset(options={"initial_state": state})


def test_unknown_reset_option_is_rejected():
    with pytest.raises(ValueError, match="'initial_sate'.*did you mean 'initial_state'"):
        make_env("burgers-fo").reset(options={"initial_sate": np.zeros(256)})


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        make_env("burgers-fo").step(np.zeros(8))


def test_actions_are_clipped_to_the_physical_bounds():
    env, clipped = (
        make_env("burgers-fo", sensor_noise_std=0.0),
        make_env("burgers-fo", sensor_noise_std=0.0),
    )
    env.reset(seed=0)
    clipped.reset(seed=0)
    a = np.array([30.0, -30, 1, 2, 3, 4, 5, 6])
    _, r1, *_ = env.step(a)
    _, r2, *_ = clipped.step(np.clip(a, -10, 10))
    assert r1 == r2


# ---- divergence ------------------------------------------------------------------------------


def test_leaving_the_bound_terminates_with_a_finite_penalty():
    env = make_env("burgers-fo", sensor_noise_std=0.0, divergence_bound=2.0)
    obs, info = env.reset(seed=0, options={"initial_state": np.full(256, 1.5)})
    x_before = info["state"]
    obs, reward, terminated, truncated, info = env.step(np.full(8, 10.0))
    assert terminated and not truncated and info["diverged"]
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    np.testing.assert_array_equal(info["state"], x_before)  # the last finite state is kept
    # the penalty is no better than the cost of the last finite state
    assert reward <= -(100 * x_before @ x_before + 0.01 * 8 * 100)


class _ExplicitHeat:
    """Explicit Euler for x_t = x_xx: unstable for dt > h^2 / 2, so it really blows up."""

    def __init__(self, n=16, dt=1.0):
        h = 1.0 / (n + 1)
        self.matrix = np.eye(n) + dt * (np.eye(n, k=1) - 2 * np.eye(n) + np.eye(n, k=-1)) / h**2

    def step(self, state, action):
        with np.errstate(over="ignore", invalid="ignore"):
            x = state + action[:, :1]
            for _ in range(200):
                x = x @ self.matrix.T
        return x


class _BlowUpTask(symctl.envs.PDETask):
    def __init__(self):
        self.solver = _ExplicitHeat()
        self.state_shape, self.n_obs, self.episode_steps = (16,), 16, 10
        self.action_low, self.action_high = np.array([-1.0]), np.array([1.0])
        self.divergence_bound = np.inf  # only non-finite values count

    def observe(self, state):
        return state

    def reward(self, state, action, t):
        return symctl.envs.rewards.quadratic_reward(state, action, 1.0, 0.0)

    def sample_initial_state(self, rng):
        return rng.uniform(-1, 1, 16)


def test_the_penalty_is_never_better_than_the_steps_before():
    class _Shift:
        def step(self, state, action):
            return state + action[:, :1]

    task = _BlowUpTask()
    task.solver = _Shift()
    env = symctl.envs.PDEEnv(task)
    env.reset(seed=0, options={"initial_state": np.zeros(16)})
    _, first, *_ = env.step(np.array([1.0]))  # reward -16 (x = 1 everywhere)
    task.solver = _ExplicitHeat()
    _, penalty, terminated, _, info = env.step(np.array([-0.01]))
    assert terminated and info["diverged"]
    # nine remaining steps, each at least as bad as the worst step seen (the first one)
    assert penalty <= 9 * first


def test_a_real_blow_up_ends_the_episode_without_nan():
    env = symctl.envs.PDEEnv(_BlowUpTask())
    obs, info = env.reset(seed=0)
    x0 = info["state"]
    obs, reward, terminated, truncated, info = env.step(np.array([0.5]))
    assert terminated and info["diverged"] and not truncated
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    # all 10 steps of the episode charged at the cost of the last finite state
    assert reward == pytest.approx(10 * -float(x0 @ x0), rel=1e-12)


@pytest.mark.parametrize("preset", ["burgers-fo", "ns"])
def test_observation_reward_equals_the_reward_when_everything_is_observed(preset):
    task, _ = make_task(preset, **({"sensor_noise_std": 0.0} if preset != "ns" else {}))
    rng = np.random.default_rng(0)
    states = np.stack([task.sample_initial_state(rng) for _ in range(3)])
    actions = rng.uniform(0, 1, (3, task.n_actions))
    t = np.array([0, 5, 17])
    np.testing.assert_allclose(
        task.observation_reward(task.observe(states), actions, t),
        task.reward(states, actions, t),
        rtol=1e-12,
    )


def test_partial_observation_reward_estimates_the_full_state_cost():
    task, _ = make_task("burgers-po")
    x = np.full((1, 256), 0.3)  # a flat state: 48 sensors see the same value everywhere
    a = np.ones((1, 8))
    t = np.zeros(1, np.int64)
    np.testing.assert_allclose(task.observation_reward(task.observe(x), a, t), task.reward(x, a, t))
