"""Report figures on real small objects: rollouts of the real PDEs, a quick surrogate, spectra."""

from __future__ import annotations

import copy

import matplotlib

matplotlib.use("Agg")

import matplotlib.figure
import matplotlib.image
import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from symctl.control import LatentPlant
from symctl.control.analysis import analyse, closed_loop_jacobian
from symctl.controllers import make_baseline
from symctl.data import TransitionBuffer
from symctl.evaluation import evaluate, evaluation_task
from symctl.pipeline.figures import (
    closed_loop_rollout,
    plot_eigenvalues,
    plot_latent_trajectories,
    plot_learning_curve,
    plot_reconstruction,
    plot_space_time,
    plot_velocity_field,
    reconstruction_error,
)
from symctl.surrogate import AESINDyC, Surrogate
from symctl.symbolic import LatentModel


class RandomController:
    """Actions U[-1, 1] from its own generator (the paper's warm-up data)."""

    def __init__(self, n_actions, seed=0, scale=1.0):
        self.n_actions, self.scale = n_actions, scale
        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        shape = (len(observation), self.n_actions)
        return self.scale * self.rng.uniform(-1, 1, shape), state


def saved(fig, tmp_path, name):
    """Save ``fig`` as PNG, check the file reads back as an image, close the figure."""
    assert isinstance(fig, matplotlib.figure.Figure)
    path = tmp_path / f"{name}.png"
    fig.savefig(path)
    plt.close(fig)
    assert path.stat().st_size > 5000
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and min(image.shape[:2]) > 100
    return image


@pytest.fixture(scope="module")
def burgers():
    return evaluation_task("burgers-fo")


@pytest.fixture(scope="module")
def ns():
    return evaluation_task("ns")


def buffer_of(task, controller, seeds, steps):
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=10**5)
    for seed in seeds:
        rollout = closed_loop_rollout(controller, task, seed, steps=steps)
        buffer.add_episode(rollout.observations, rollout.actions)
    return buffer


@pytest.fixture(scope="module")
def burgers_data(burgers):
    buffer = buffer_of(burgers, RandomController(burgers.n_actions), range(6), 20)
    return Surrogate("burgers-fo", epochs=2).fit(buffer).model_, buffer


@pytest.fixture(scope="module")
def ns_data(ns):
    buffer = buffer_of(ns, make_baseline("open-loop", ns), range(3), 10)
    model = AESINDyC("ns-lat8")  # untrained, normalised on the data
    model.set_normalisation(
        torch.tensor(buffer.observations, dtype=torch.float32),
        torch.tensor(buffer.actions, dtype=torch.float32),
    )
    return model, buffer


@pytest.fixture(scope="module")
def analysis():
    """analyse() of z1+ = 1.5 z1 - 0.5 z1^3, z2+ = 0.5 z2 + 0.2 u, plus a PPO loop."""
    exponents = np.array([[1, 0, 0], [3, 0, 0], [0, 1, 0], [0, 0, 1]])
    coefficients = np.array([[1.5, 0], [-0.5, 0], [0, 0.5], [0, 0.2]])
    plant = LatentPlant.identity(LatentModel(exponents, coefficients, 2, 1), [-1.0], [1.0])
    data = analyse(plant, region=([-2, -2], [2, 2])).to_dict()
    loop = closed_loop_jacobian(plant, lambda y: np.array([-0.5 * y[1]]), [0.0, 0.0])
    return data | {"run": "toy", "ppo_closed_loop": loop.to_dict()}


# -- rollouts --------------------------------------------------------------------------------


def test_rollout_replays_the_evaluation_episode_of_its_seed(burgers):
    zero = make_baseline("zero", burgers)
    rollout = closed_loop_rollout(zero, burgers, seed=42)
    assert rollout.states.shape == (101, 256) and rollout.observations.shape == (101, 256)
    assert rollout.actions.shape == (100, 8) and rollout.rewards.shape == (100,)
    assert not rollout.diverged and rollout.start_step == 0 and rollout.steps == 100
    scored = evaluate(zero, "burgers-fo", seeds=[42], task=burgers).rewards[0]
    np.testing.assert_array_equal(rollout.rewards, scored)
    noise = rollout.observations - rollout.states  # fully observed, sensor noise 0.5
    assert np.std(noise) == pytest.approx(burgers.observation_noise_std, rel=0.05)


def test_warmup_steps_come_before_the_recorded_states(burgers):
    controller = RandomController(burgers.n_actions, seed=1)
    plain = closed_loop_rollout(make_baseline("zero", burgers), burgers, seed=7, steps=5)
    warm = closed_loop_rollout(controller, burgers, seed=7, warmup_steps=5)
    assert warm.start_step == 5 and warm.steps == burgers.episode_steps - 5
    assert warm.states.shape == (96, 256) and warm.actions.shape == (95, 8)
    np.testing.assert_array_equal(warm.states[0], plain.states[-1])  # after 5 zero steps
    assert np.abs(warm.actions).max() > 0.5


def test_a_divergence_stops_the_rollout_and_keeps_the_finite_part():
    task = evaluation_task("burgers-fo", divergence_bound=2.0)
    huge = RandomController(task.n_actions, scale=1e6)
    rollout = closed_loop_rollout(huge, task, seed=0)
    assert rollout.diverged and 0 < rollout.steps < task.episode_steps
    assert len(rollout.states) == len(rollout.observations) == rollout.steps + 1
    assert len(rollout.rewards) == rollout.steps
    assert np.abs(rollout.states).max() <= 2.0  # the diverging state is not recorded
    assert np.abs(rollout.actions).max() == 10.0  # the applied actions, clipped


def test_rollout_rejects_more_steps_than_an_episode(burgers):
    zero = make_baseline("zero", burgers)
    with pytest.raises(ValueError, match="episode_steps"):
        closed_loop_rollout(zero, burgers, seed=0, warmup_steps=20, steps=81)


# -- figures of the real PDEs ----------------------------------------------------------------


def test_space_time_of_burgers(burgers, tmp_path):
    rollout = closed_loop_rollout(make_baseline("p", burgers), burgers, seed=3)
    fig = plot_space_time(rollout, burgers)
    state_ax, action_ax = fig.axes[:2]
    assert state_ax.images[0].get_array().shape == (256, 101)
    assert action_ax.images[0].get_array().shape == (8, 100)
    low, high = state_ax.images[0].get_clim()
    assert high > 0 and low == -high  # symmetric about zero
    saved(fig, tmp_path, "burgers")


def test_space_time_and_velocity_field_of_navier_stokes(ns, tmp_path):
    rollout = closed_loop_rollout(make_baseline("constant", ns), ns, seed=3, steps=50)
    fig = plot_space_time(rollout, ns)
    error = fig.axes[0].lines[0].get_ydata()
    assert len(error) == 51 and np.all(np.isfinite(error)) and error[0] > 0
    saved(fig, tmp_path, "ns-space-time")
    saved(plot_velocity_field(rollout, ns, step=-1), tmp_path, "ns-field")
    saved(plot_velocity_field(rollout, ns, step=0, title="start"), tmp_path, "ns-field-0")


def test_velocity_field_needs_a_navier_stokes_task(burgers):
    rollout = closed_loop_rollout(make_baseline("zero", burgers), burgers, seed=0, steps=3)
    with pytest.raises(ValueError, match="NavierStokesTask"):
        plot_velocity_field(rollout, burgers)


# -- learning curves and spectra -------------------------------------------------------------


def _metrics(scale, interactions, method):
    def point(n, k):
        windows = {
            "train": {"per_step_mean": -scale / (k + 1), "per_step_std": 0.1 * scale},
            "extrapolation": {"per_step_mean": -2 * scale / (k + 1), "per_step_std": None},
        }
        return {"fom_interactions": n, "windows": windows, "diverged": 0}

    return {
        "method": method,
        "preset": "burgers-fo",
        "curve": [point(n, k) for k, n in enumerate(interactions)],
    }


def test_learning_curve_with_baseline_and_paper_points(tmp_path):
    run = _metrics(1.0, [400, 800, 1200], "dyna")
    fig = plot_learning_curve(run)
    assert fig.axes[0].get_yscale() == "linear"
    saved(fig, tmp_path, "curve-run")
    baseline = _metrics(500.0, [2000, 20000, 200000], "ppo")
    paper = {"AE+SINDy-C": (-5.0, 1200), "PPO": (-3.0, 100000)}
    fig = plot_learning_curve(run, baseline=baseline, paper=paper)
    ax = fig.axes[0]
    assert ax.get_yscale() == "symlog" and ax.get_xscale() == "symlog"  # spans > 2 decades
    labels = ax.get_legend_handles_labels()[1]
    assert "paper (its protocol)" in labels and "ppo: train" in labels
    saved(fig, tmp_path, "curve-all")
    with pytest.raises(ValueError, match="curve"):
        plot_learning_curve({"curve": []})


def test_eigenvalue_plot_shows_every_spectrum(analysis, tmp_path):
    assert len(analysis["equilibria"]) == 3
    assert any(e["closed_loop_eigenvalues"] is None for e in analysis["equilibria"])
    fig = plot_eigenvalues(analysis)
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "PPO closed loop" in labels and "unit circle" in labels
    assert sum("open loop" in label for label in labels) == 3
    saved(fig, tmp_path, "eigenvalues")
    fallback = {**analysis["equilibria"][0], "reason": "none found"}
    fallback["eigenvalues"] = [*fallback["eigenvalues"], [None, 0.0]]
    fig = plot_eigenvalues({"equilibria": [], "fallback": fallback})
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert any(label.startswith("target (no equilibrium) open loop") for label in labels)
    saved(fig, tmp_path, "eigenvalues-fallback")


# -- the surrogate ---------------------------------------------------------------------------


def test_reconstruction_error_is_the_normalised_error_over_the_buffer(burgers_data):
    model, buffer = burgers_data
    errors = reconstruction_error(model, buffer)
    assert set(errors) == {"state", "control"}
    assert all(np.isfinite(e) and e > 0 for e in errors.values())
    x = np.asarray(buffer.observations)
    with torch.no_grad():
        x_hat = model.decode(model.encode(torch.tensor(x, dtype=torch.float32))).double().numpy()
    expected = ((x - x_hat) ** 2).sum() / ((x - x.mean(axis=0)) ** 2).sum()
    assert errors["state"] == pytest.approx(expected, rel=1e-4)


def test_reconstruction_figures(burgers_data, ns_data, tmp_path):
    model, buffer = burgers_data
    fig = plot_reconstruction(model, buffer, n=2)
    assert len(fig.axes) == 2 and len(fig.axes[0].lines) == 2
    error = reconstruction_error(model, buffer)["state"]
    assert f"{error:.3g}" in fig.get_suptitle()
    saved(fig, tmp_path, "reconstruction-burgers")
    fig = plot_reconstruction(*ns_data, n=2)
    assert [ax.images[0].get_array().shape for ax in fig.axes[:4]] == [(21, 21)] * 4
    saved(fig, tmp_path, "reconstruction-ns")


def test_latent_trajectories(burgers_data, ns_data, tmp_path):
    model, buffer = burgers_data
    fig = plot_latent_trajectories(model, buffer)
    assert len(fig.axes) == 2 and "episode 5" in fig.get_suptitle()
    solid, dashed = fig.axes[0].lines[:2]
    assert len(solid.get_xdata()) == len(dashed.get_xdata()) == 21
    saved(fig, tmp_path, "latent-burgers")
    saved(plot_latent_trajectories(*ns_data, episode=0), tmp_path, "latent-ns")
    with pytest.raises(ValueError, match="not in the buffer"):
        plot_latent_trajectories(model, buffer, episode=99)


def test_a_diverging_latent_rollout_is_cut_and_labelled(burgers_data):
    model, buffer = burgers_data
    wild = copy.deepcopy(model)
    with torch.no_grad():
        wild.xi.mul_(50.0)
    fig = plot_latent_trajectories(wild, buffer)
    dashed = fig.axes[0].lines[1]
    assert len(dashed.get_xdata()) < 21 and np.all(np.abs(dashed.get_ydata()) <= 1e6)
    assert "diverged" in fig.axes[0].get_legend_handles_labels()[1][1]
    plt.close(fig)
