"""The Burgers solver and env against ControlGym's trajectories and the exact solution."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from symctl.envs import BurgersSolver, BurgersTask, make_env
from symctl.envs.rewards import burgers_reward

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def ref():
    with np.load(DATA / "burgers_reference.npz") as f:
        return dict(f)


@pytest.mark.golden
@pytest.mark.parametrize("backend", ["numpy", "torch"])
@pytest.mark.parametrize("case", ["A", "B"])
def test_solver_reproduces_controlgym_states(ref, case, backend):
    solver = BurgersSolver(nu=float(ref[f"{case}_nu"]), backend=backend)
    states = ref[f"{case}_states"]
    x = states[:1]
    for t, action in enumerate(ref[f"{case}_actions"]):
        x = solver.step(x, action[None])
        np.testing.assert_allclose(
            x[0], states[t + 1], rtol=0, atol=1e-10 * np.abs(states[t + 1]).max()
        )


@pytest.mark.golden
def test_geometry_matches_reference(ref):
    task48, task256 = BurgersTask(n_sensors=48), BurgersTask(n_sensors=256)
    np.testing.assert_array_equal(task48.solver.actuators, ref["control_sup"])
    np.testing.assert_array_equal(task48.sensor_matrix, ref["C48"])
    np.testing.assert_array_equal(task256.sensor_matrix, ref["C256"])
    for case in "AB":
        for n, task in ((48, task48), (256, task256)):
            np.testing.assert_array_equal(
                task.observe(ref[f"{case}_states"]), ref[f"{case}_obs{n}_noisefree"]
            )


@pytest.mark.golden
@pytest.mark.parametrize("n_sensors", [48, 256])
@pytest.mark.parametrize("case", ["A", "B"])
def test_compat_mode_reproduces_controlgym_lag_and_rewards(ref, case, n_sensors):
    env = make_env(
        "burgers-fo",
        n_sensors=n_sensors,
        nu=float(ref[f"{case}_nu"]),
        sensor_noise_std=0.0,
        controlgym_compat=True,
    )
    obs, info = env.reset(seed=0, options={"initial_state": ref[f"{case}_x0"]})
    noisefree = ref[f"{case}_obs{n_sensors}_noisefree"]
    np.testing.assert_array_equal(obs, noisefree[0])
    for t, action in enumerate(ref[f"{case}_actions"]):
        obs, reward, terminated, truncated, info = env.step(action)
        scale = np.abs(noisefree[t]).max()
        # ControlGym's step t returns the observation of the state *before* the step
        np.testing.assert_allclose(obs, noisefree[t], rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(reward, ref[f"{case}_rewards"][t], rtol=1e-10)
        np.testing.assert_allclose(
            info["state"],
            ref[f"{case}_states"][t + 1],
            rtol=0,
            atol=1e-10 * np.abs(ref[f"{case}_states"][t + 1]).max(),
        )
        assert not terminated and truncated == (t == 19)


def _controlgym_noise(seed: int, n_sensors: int, n_state: int = 256, steps: int = 20):
    """ControlGym's sensor noise, rows as in ``obs{n}``: std 0.5 from ``default_rng(seed)``.

    Its reset draws ``n_sensors`` normals; each step first draws ``n_state`` normals for the
    process noise (covariance 0, so they are multiplied away) and then ``n_sensors``.
    """
    rng = np.random.default_rng(seed)
    rows = [rng.standard_normal(n_sensors)]
    for _ in range(steps):
        rng.standard_normal(n_state)
        rows.append(rng.standard_normal(n_sensors))
    return 0.5 * np.array(rows)


# row t of obs{n} observes states[PRE_STEP[t]]: the reset and step 0 both observe the initial state
PRE_STEP = np.r_[0, np.arange(20)]


@pytest.mark.golden
@pytest.mark.parametrize("n_sensors", [48, 256])
@pytest.mark.parametrize("case", ["A", "B"])
def test_stored_noisy_observations_replay_controlgym_noise(ref, case, n_sensors):
    """``obs{n}`` is rebuilt exactly from the states, ``C{n}`` and ``reset_seed``.

    This pins down ControlGym's noise convention: observation ``t + 1`` (from step ``t``) is
    ``C @ states[t]``, the state before the step, plus noise of std 0.5 drawn in the order
    of :func:`_controlgym_noise`.
    """
    c, states = ref[f"C{n_sensors}"], ref[f"{case}_states"]
    noise = _controlgym_noise(int(ref["reset_seed"]), n_sensors)
    expected = states[PRE_STEP] @ c.T + noise
    np.testing.assert_array_equal(ref[f"{case}_obs{n_sensors}"], expected)
    residual = ref[f"{case}_obs{n_sensors}"] - ref[f"{case}_obs{n_sensors}_noisefree"][PRE_STEP]
    assert residual.std() == pytest.approx(0.5, abs=0.05) and abs(residual.mean()) < 0.1
    # against the state *after* step 0 the residual is much more than the noise: that step
    # damps case A's uniform initial state and moves case B's bell (measured 0.74 to 1.5)
    after = ref[f"{case}_obs{n_sensors}"][1] - ref[f"{case}_obs{n_sensors}_noisefree"][1]
    assert after.std() > 0.7


@pytest.mark.golden
@pytest.mark.parametrize("n_sensors", [48, 256])
@pytest.mark.parametrize("case", ["A", "B"])
def test_compat_mode_noise_matches_controlgym_offset_and_distribution(ref, case, n_sensors):
    """symctl's sensor noise in compatibility mode, against the stored noisy observations.

    Gymnasium's ``np_random`` of a seed is the same generator as ``default_rng(seed)``
    (PCG64 on ``SeedSequence(seed)``), so the observation of ``reset(seed=reset_seed)``
    equals ControlGym's bit for bit. The later rows cannot: symctl draws only the
    ``n_sensors`` sensor normals per step, while ControlGym first draws ``n_state = 256``
    normals per step for its process noise, whose covariance is 0, and throws them away.
    From step 0 on the two streams are at different positions of the same generator (and
    the states themselves agree only to ~1e-10 relative); drawing and dropping 256 normals
    before the sensor noise of every step would align them. So the test checks the rest by
    convention: symctl's rows are the pre-step state plus ``0.5 *`` its own draws, and both
    symctl's and the stored rows sit noise of std 0.5 away from the same pre-step
    observations, with independent noise from step 0 on.
    """
    seed = int(ref["reset_seed"])
    env = make_env(
        "burgers-fo", n_sensors=n_sensors, nu=float(ref[f"{case}_nu"]), controlgym_compat=True
    )
    assert env.task.observation_noise_std == 0.5
    obs, info = env.reset(seed=seed, options={"initial_state": ref[f"{case}_x0"]})
    stored = ref[f"{case}_obs{n_sensors}"]
    np.testing.assert_array_equal(obs, stored[0])

    own = np.random.default_rng(seed)  # symctl's stream: n_sensors normals per row, no skips
    sensors = env.task.sensors
    np.testing.assert_array_equal(
        obs, info["state"][sensors] + 0.5 * own.standard_normal(n_sensors)
    )
    rows, before = [obs], info["state"]
    for action in ref[f"{case}_actions"]:
        obs, _, _, _, info = env.step(action)
        np.testing.assert_array_equal(obs, before[sensors] + 0.5 * own.standard_normal(n_sensors))
        rows.append(obs)
        before = info["state"]
    rows = np.array(rows)

    noisefree = ref[f"{case}_obs{n_sensors}_noisefree"][PRE_STEP]
    ours, theirs = rows - noisefree, stored - noisefree
    for residual in (ours, theirs):
        assert residual.std() == pytest.approx(0.5, abs=0.05) and abs(residual.mean()) < 0.1
    assert ours.std() == pytest.approx(theirs.std(), rel=0.1)
    # the streams part after the reset row: no later row coincides
    assert not any(np.array_equal(ours[t], theirs[t]) for t in range(1, 21))
    # and the difference of two independent noises has std 0.5 * sqrt(2)
    assert (ours[1:] - theirs[1:]).std() == pytest.approx(0.5 * np.sqrt(2), rel=0.1)


@pytest.mark.golden
def test_default_semantics_observe_and_reward_the_state_after_the_action(ref):
    env = make_env("burgers-po", nu=1.0, sensor_noise_std=0.0)
    env.reset(seed=0, options={"initial_state": ref["A_x0"]})
    for t, action in enumerate(ref["A_actions"][:5]):
        obs, reward, *_ = env.step(action)
        after = ref["A_states"][t + 1]
        np.testing.assert_allclose(obs, ref["A_obs48_noisefree"][t + 1], atol=1e-12)
        expected = -(100 * after @ after + 0.01 * action @ action)
        np.testing.assert_allclose(reward, expected, rtol=1e-10)
        assert reward == pytest.approx(float(burgers_reward(after[None], action[None])[0]))


def _cole_hopf(x, t, nu, a=1.2, b=1.0):
    """Exact solution u = -2 nu phi_x / phi with phi = a + b exp(-4 pi^2 nu t) cos(2 pi x)."""
    decay = b * np.exp(-4 * np.pi**2 * nu * t)
    return 4 * np.pi * nu * decay * np.sin(2 * np.pi * x) / (a + decay * np.cos(2 * np.pi * x))


def test_unforced_burgers_converges_to_cole_hopf_at_fourth_order():
    nu, steps = 0.05, 4
    errors = []
    for n_substeps in (1, 2, 4):
        solver = BurgersSolver(nu=nu, n_substeps=n_substeps)
        x = _cole_hopf(solver.grid, 0.0, nu)[None]
        for _ in range(steps):
            x = solver.step(x, np.zeros((1, 8)))
        exact = _cole_hopf(solver.grid, steps * solver.control_dt, nu)
        errors.append(np.abs(x[0] - exact).max())
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 1e-6, errors
    assert np.all(orders > 3.5), (errors, orders)  # ETDRK4 is fourth order


_SOLVER = BurgersSolver(nu=1.0)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    action=arrays(np.float64, (8,), elements=st.floats(-10, 10)),
)
def test_spatial_mean_changes_by_the_mean_forcing_only(seed, action):
    # Burgers conserves the spatial mean; the actuators change it by dt * mean(sum_i b_i u_i)
    x0 = np.random.default_rng(seed).uniform(-1, 1, (1, 256))
    x1 = _SOLVER.step(x0, action[None])
    forcing_mean = (_SOLVER.actuators @ action).mean()
    assert x1.mean() - x0.mean() == pytest.approx(_SOLVER.control_dt * forcing_mean, abs=1e-12)


def test_reference_kwargs_are_the_defaults():
    kwargs = json.loads((DATA / "burgers_reference_kwargs.json").read_text())["kwargs_common"]
    task = BurgersTask(n_sensors=kwargs["n_observation"])
    assert task.q_weight == kwargs["Q_weight"] and task.r_weight == kwargs["R_weight"]
    assert task.observation_noise_std**2 == kwargs["sensor_noise_cov"]
    assert task.solver.dt == kwargs["integration_time"]
    assert task.solver.control_dt == kwargs["sample_time"]
    assert task.n_actions == kwargs["n_action"] and task.state_shape == (kwargs["n_state"],)


@pytest.mark.parametrize("condition", ["uniform", "bell", "sech"])
def test_initial_conditions(condition):
    env = make_env("burgers-fo", initial_condition=condition)
    _, first = env.reset(seed=1)
    _, again = env.reset(seed=1)
    _, other = env.reset(seed=2)
    np.testing.assert_array_equal(first["state"], again["state"])
    x = first["state"]
    if condition == "uniform":
        assert np.all(np.abs(x) <= 1) and not np.array_equal(x, other["state"])
    elif condition == "bell":
        peak = env.task.solver.grid[np.argmax(x)]
        assert x.max() == pytest.approx(5, abs=0.05) and 0.24 <= peak <= 0.76
        assert not np.array_equal(x, other["state"])
    else:
        np.testing.assert_array_equal(x, other["state"])
        assert x.max() == pytest.approx(1.0)


@pytest.mark.parametrize("nu", [1.0, 0.01])
def test_torch_step_equals_the_numpy_step(nu):
    import torch

    solver = BurgersSolver(nu=nu, backend="numpy")
    rng = np.random.default_rng(3)
    x, u = rng.uniform(-1, 1, (3, 256)), rng.uniform(-10, 10, (3, 8))
    out = solver.step_torch(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    expected = solver.step(x, u)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-13 * np.abs(expected).max())
    with pytest.raises(TypeError, match="float64 torch.Tensor"):
        solver.step_torch(torch.from_numpy(x).float(), torch.from_numpy(u))
