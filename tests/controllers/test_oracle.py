"""The optimal-control oracle: gradients, optimum and replay (symctl.controllers.oracle)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from symctl.controllers import (
    ActionSequence,
    ProportionalController,
    ReplayError,
    burgers_oracle,
    burgers_step_costs,
    held_out_states,
    navier_stokes_oracle,
)
from symctl.envs import BurgersTask
from symctl.envs._base import BatchedPDE
from symctl.errors import ActionError, ObservationError
from symctl.evaluation import evaluate, evaluation_task

STEPS = 5


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The solver's small operations run fastest on one thread (more threads wait)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def task():
    """nu = 1, full noise-free state, five steps: a short case the oracle solves in seconds."""
    return BurgersTask(nu=1.0, sensor_noise_std=0.0, episode_steps=STEPS, backend="numpy")


@pytest.fixture(scope="module")
def initial_states():
    return held_out_states("burgers-fo", 3)


def closed_loop_costs(task, controller, x0):
    """Per-member mean cost of ``controller`` from ``x0`` over the task's episode."""
    batch = BatchedPDE(task, len(x0))
    obs = batch.reset(initial_state=list(x0))
    total = np.zeros(len(x0))
    for _ in range(task.episode_steps):
        action, _ = controller.predict(obs)
        out = batch.step(action)
        obs, total = out["obs"], total - out["reward"]
    return total / task.episode_steps


def numpy_costs(task, x0, actions):
    """Per-member mean cost of ``actions`` (members, steps, n) on the numpy solver."""
    x, total = x0, np.zeros(len(x0))
    for k in range(actions.shape[1]):
        x = task.solver.step(x, actions[:, k])
        total -= task.reward(x, actions[:, k], np.zeros(len(x0), np.int64))
    return total / actions.shape[1]


def test_torch_gradient_matches_central_differences_of_the_numpy_solver(task, initial_states):
    rng = np.random.default_rng(0)
    x0, actions = initial_states[:2], rng.uniform(-3, 3, (2, STEPS, task.n_actions))
    u = torch.from_numpy(actions).requires_grad_()
    burgers_step_costs(task, torch.from_numpy(x0), u).mean(dim=1).sum().backward()
    # Directional derivatives along random directions: the central difference with h = 1e-4
    # has a truncation error ~ h^2 |J'''| / 6 (about 1e-8 relative here) and a rounding error
    # ~ eps |J| / h (about 1e-12 relative), so 1e-6 leaves room and still catches any
    # wrong term of the adjoint (those are O(1) relative).
    h = 1e-4
    for _ in range(3):
        d = rng.standard_normal(actions.shape)
        finite = (
            numpy_costs(task, x0, actions + h * d) - numpy_costs(task, x0, actions - h * d)
        ) / (2 * h)
        exact = np.einsum("ikj,ikj->i", u.grad.numpy(), d)
        np.testing.assert_allclose(exact, finite, rtol=1e-6)


def test_oracle_beats_zero_and_the_p_controller(task, initial_states):
    result = burgers_oracle(
        task, initial_states, {"train": (0, 3), "extrapolation": (3, STEPS)}, max_iterations=6
    )
    assert result.actions.shape == (3, STEPS, task.n_actions)
    assert np.all(np.abs(result.actions) <= 10.0)
    oracle = -result.window_means(0, STEPS)
    zero = numpy_costs(task, initial_states, np.zeros_like(result.actions))
    p = closed_loop_costs(task, ProportionalController.for_task(task), initial_states)
    np.testing.assert_allclose(
        oracle, numpy_costs(task, initial_states, result.actions), rtol=1e-12
    )
    assert np.all(oracle < p) and np.all(oracle < zero)
    for stage in result.stages:
        assert np.all(np.diff(stage.objective) <= 0)  # L-BFGS-B never accepts an ascent
        assert stage.objective[-1] <= min(stage.starts.values())


def test_replay_through_evaluate_gives_the_optimisers_rewards():
    case, members = "burgers-fo-bell", 2  # the bell: the states after the 20-step warm-up
    task = evaluation_task(case)
    x0 = held_out_states(case, members)
    actions = np.random.default_rng(1).uniform(-10, 10, (members, 100, task.n_actions))
    with torch.no_grad():
        costs = burgers_step_costs(task, torch.from_numpy(x0), torch.from_numpy(actions), False)
    replay = evaluate(ActionSequence(actions), case, seeds="test", members=members)
    assert replay.diverged == 0
    np.testing.assert_allclose(replay.rewards, -costs.numpy(), rtol=1e-10, atol=0)


def test_navier_stokes_oracle_replays_through_evaluate():
    task = evaluation_task("ns")
    x0 = held_out_states("ns", 1)
    result = navier_stokes_oracle(task, x0, knots=3, max_iterations=1)
    stage = result.stages[0]
    assert result.actions.shape == (1, 199, 1)
    assert stage.objective[-1] <= stage.starts["3-5t"]
    replay = evaluate(ActionSequence(result.actions), "ns", seeds="test", members=1)
    np.testing.assert_allclose(replay.rewards, result.rewards, rtol=1e-10, atol=0)


def test_action_sequence_replays_rows_and_counts_steps():
    actions = np.arange(2 * 3 * 1, dtype=float).reshape(2, 3, 1)
    sequence = ActionSequence(actions)
    obs = np.zeros((2, 4))
    a0, state = sequence.predict(obs, None, np.ones(2, bool))
    a1, state = sequence.predict(obs, state, np.zeros(2, bool))
    np.testing.assert_array_equal(a0, actions[:, 0])
    np.testing.assert_array_equal(a1, actions[:, 1])
    restarted, _ = sequence.predict(obs, state, np.array([True, False]))
    np.testing.assert_array_equal(restarted[:, 0], [actions[0, 0, 0], actions[1, 2, 0]])


def test_action_sequence_refuses_bad_input():
    sequence = ActionSequence(np.zeros((2, 3, 1)))
    with pytest.raises(ObservationError, match="replays 2 members, got a batch of 3"):
        sequence.predict(np.zeros((3, 4)))
    with pytest.raises(ReplayError, match="step 3 asked of a sequence of 3 steps"):
        sequence.predict(np.zeros((2, 4)), np.full(2, 3))
    with pytest.raises(ActionError, match="shape"):
        ActionSequence(np.zeros((2, 3)))
    with pytest.raises(ActionError, match="finite"):
        ActionSequence(np.full((2, 3, 1), np.nan))
