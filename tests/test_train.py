"""Training: presets, the Dyna loop and the baseline at cut budgets, counting, run directories."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import ABLATION_STEPS, ablation_step, reloads_the_same, timeless

from symctl import artifacts
from symctl.cli import main
from symctl.config import PRESETS, RENAMED, config_from_dict, config_to_dict, load_config
from symctl.config._presets import ABLATION_STEPS as RETIRED_STEPS
from symctl.envs import make_task
from symctl.envs.vec import PDEVecEnv
from symctl.errors import ConfigError
from symctl.evaluation import evaluate, evaluation_task
from symctl.rl import (
    PAPER_PARAMETER_COUNTS,
    RescaleActions,
    TrainResult,
    make_ppo,
    parameter_counts,
    train,
)
from symctl.rl.observer import policy_controller
from symctl.rl.policy import (
    PersistentProjection,
    PolicyController,
    persistent_projection,
    set_projection,
)
from symctl.rl.train import _policy_env, _with_phase
from symctl.rl.wrappers import PhaseController, PhaseVecEnv
from symctl.runs import RunFileError, load_run, save_run


def test_presets_have_the_paper_budgets():
    budgets = {name: cfg.real_step_budget for name, cfg in PRESETS.items()}
    assert budgets["burgers-fo-baseline"] == budgets["burgers-po-baseline"] == 15_360
    assert budgets["burgers-fo-k5-paper"] == budgets["burgers-po-nu001-k5-paper"] == 2_400
    assert budgets["burgers-fo-k10-paper"] == 1_200
    assert budgets["ns-baseline"] == 97_280
    assert budgets["ns-k5-lat8-paper"] == budgets["ns-k5-lat4-paper"] == 1990 + 21 * 199
    assert PRESETS["burgers-fo-nu001-k5-paper"].env_overrides == {"nu": 0.01}
    assert len(PRESETS) == 23  # per case: the default, the paper's, linear id, model-free
    assert PRESETS["ns-k5-linear-id"].real_step_budget == budgets["ns-k5-lat8-paper"]
    assert ablation_step("ns-baseline-projected").real_step_budget == 1990 + 97_280
    projected = ablation_step("burgers-fo-baseline-projected")
    assert projected.real_step_budget == 200 + 15_360  # the warm-up for the projection
    assert ablation_step("burgers-po-k5-projected").real_step_budget == 2_400
    observed = ablation_step("burgers-fo-k5-observed")  # the k5 budget, a longer warm-up
    assert observed.real_step_budget == 1000 + 7 * 200 == 2_400
    conserved = PRESETS["burgers-po-nu001-k5-linear-id"]  # the observed step, 3 changes
    assert conserved.conserved_mean and conserved.surrogate.activation == "identity"
    assert conserved.ppo.n_epochs == 1
    assert conserved.real_step_budget == 2_400
    for name in ("burgers-fo-k5", "burgers-po-nu001-k5", "ns-k5"):  # the output-error fit
        config, linear = PRESETS[name], PRESETS[f"{name}-linear-id"]
        assert config.surrogate.fit == "output-error" and config.surrogate.threshold_every_refit
        assert config.surrogate.fresh_last_refit
        assert config.surrogate.state_degree == 1 and config.surrogate.activation == "identity"
        assert config.real_step_budget == linear.real_step_budget
        assert (config.ppo, config.conserved_mean) == (linear.ppo, linear.conserved_mean)


def test_old_preset_names_resolve_to_the_new_ones_with_a_notice(tmp_path, capsys):
    assert set(RENAMED.values()) <= set(PRESETS) and not set(RENAMED) & set(PRESETS)
    assert load_config("burgers-fo-nu001-k5-conserved") == PRESETS["burgers-fo-nu001-k5-linear-id"]
    assert "'burgers-fo-nu001-k5-conserved' is now called" in capsys.readouterr().err
    path = tmp_path / "old.toml"
    path.write_text('preset = "ns-k5-projected"\nn_collections = 3\n')
    config = load_config(path)
    assert config.surrogate == PRESETS["ns-k5-linear-id"].surrogate and config.name == "old"
    assert "'ns-k5-projected' is now called 'ns-k5-linear-id'" in capsys.readouterr().err
    assert load_config("burgers-fo-k5") == PRESETS["burgers-fo-k5"]  # a new name: no notice
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_trains_fast_and_writes_valid_metrics(preset, tmp_path):
    out = tmp_path / "run"
    assert main(["train", preset, "--out", str(out), "--seed", "1", "--fast"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["preset"] == preset and metrics["seed"] == 1 and metrics["fast"] is True
    config = PRESETS[preset].fast()
    assert metrics["fom_interactions"] == config.real_step_budget
    assert metrics["wall_time_s"] > 0  # measured (speed itself is a benchmark's business)
    windows = {"episode"} if preset.startswith("ns") else {"train", "extrapolation"}
    assert set(metrics["final"]["windows"]) == windows
    assert metrics["curve"][-1]["fom_interactions"] == metrics["fom_interactions"]
    for point in metrics["curve"]:
        for stats in point["windows"].values():
            assert set(stats) >= {"per_step_mean", "per_step_std", "sum_mean", "sum_std"}
    assert (out / "policy.pt").exists() and (out / "progress.csv").exists()
    assert (out / "surrogate").is_dir() == (config.method == "dyna")


def test_interaction_count_equals_the_real_steps_taken(po_trained):
    config = PRESETS["burgers-po-k5-paper"].fast()
    result = po_trained
    assert (
        result.fom_interactions
        == config.warmup_steps + config.n_collections * config.steps_per_collection
    )
    # every counted step is a stored transition (no reset is counted, nothing is lost) ...
    assert len(result.buffer) == result.fom_interactions
    # ... and PPO's own steps were all taken on the surrogate
    ppo_steps = config.n_collections * config.ppo_updates_per_collection * config.ppo.n_samples
    assert result.model.num_timesteps == ppo_steps
    baseline = train(PRESETS["burgers-po-baseline"], seed=0, fast=True)
    assert baseline.fom_interactions == 2 * 32 == baseline.model.num_timesteps


def test_a_projected_policy_sees_the_persistent_directions_of_its_warmup(tmp_path):
    result = train(ablation_step("burgers-po-baseline-projected"), seed=0, fast=True)
    config = ablation_step("burgers-po-baseline-projected").fast()
    assert result.fom_interactions == config.warmup_steps + 2 * 32  # warm-up counted
    assert result.model.num_timesteps == 2 * 32  # PPO itself trained on the rest
    extractor = result.model.policy.features_extractor
    assert isinstance(extractor, PersistentProjection) and extractor.features_dim == 2
    v = extractor.directions.double().numpy()
    np.testing.assert_allclose(v @ v.T, np.eye(2), atol=1e-6)  # filled: orthonormal rows
    obs = np.random.default_rng(0).standard_normal((5, 48)).astype(np.float32)
    expected = ((obs - extractor.mean.numpy()) / extractor.scale.numpy()) @ v.T
    features = extractor(torch.as_tensor(obs)).double().numpy()
    np.testing.assert_allclose(features, expected, rtol=1e-5, atol=1e-6)
    # 2 features instead of 48 observations into each hidden layer
    counts = parameter_counts(result.model)
    assert counts["without_log_std"] == PAPER_PARAMETER_COUNTS["burgers-po"] - 2 * 46 * 128
    reloads_the_same(result, tmp_path / "run", "burgers-po")  # the projection is saved too


def test_the_projection_is_the_persistent_mean_of_noisy_sensors_and_refuses_bad_input():
    # a conserved mean moved by the actions, seen by 64 sensors with noise 0.5
    rng = np.random.default_rng(1)
    mean = np.cumsum(0.05 * rng.uniform(-1, 1, 2001))
    obs = mean[:, None] + 0.5 * rng.standard_normal((2001, 64))
    directions, _, _ = persistent_projection(obs[:-1], obs[1:], 1)
    assert abs(directions[0] @ np.ones(64) / 8) > 0.95
    with pytest.raises(ValueError, match="1 <= k <= n_obs"):
        persistent_projection(obs[:-1], obs[1:], 65)
    config = PRESETS["burgers-po-k5-paper"].ppo  # no projection
    env = RescaleActions(PDEVecEnv(make_task("burgers-po")[0], config.n_envs))
    with pytest.raises(TypeError, match="no PersistentProjection"):
        set_projection(make_ppo(config, env, seed=0), directions, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"warmup_steps \(30\) must be a positive multiple"):
        config_from_dict(
            {"preset": "burgers-fo-baseline", "warmup_steps": 30, "ppo": {"projection": 2}}
        )
    with pytest.raises(ValueError, match="projection must be >= 0"):
        config_from_dict({"preset": "burgers-fo-baseline", "ppo": {"projection": -1}})
    wide = config_from_dict({"preset": "burgers-po-baseline", "ppo": {"projection": 49}})
    with pytest.raises(ValueError, match=r"projection \(49\) must not exceed .* \(48\)"):
        train(wide, seed=0, fast=True)  # refused before any real step is taken
    for surrogate, message in (
        ({"epochs": 0, "warm_start": True}, "never changes the model"),
        ({"epochs": 0, "init": "random", "warm_start": False}, "data-driven init"),
        ({"threshold_every_refit": True}, "needs warm_start = true"),
        ({"fresh_last_refit": True}, "needs warm_start = true"),
    ):
        with pytest.raises(ValueError, match=message):
            config_from_dict({"preset": "burgers-fo-k5-linear-id", "surrogate": surrogate})


@pytest.mark.slow
def test_two_seeded_fast_runs_give_identical_metrics():
    a = timeless(train(PRESETS["burgers-fo-k5-paper"], seed=3, fast=True).metrics())
    b = timeless(train(PRESETS["burgers-fo-k5-paper"], seed=3, fast=True).metrics())
    assert a == b
    c = timeless(train(PRESETS["burgers-fo-k5-paper"], seed=4, fast=True).metrics())
    assert c["final"] != a["final"]


def test_a_run_directory_reloads_and_evaluates_without_retraining(po_trained, tmp_path):
    result = po_trained
    run = reloads_the_same(result, tmp_path / "run", "burgers-po")
    assert run.config == result.config and run.fast and run.surrogate is not None
    (tmp_path / "run" / "policy.pt").write_bytes(b"not a tensor file")
    with pytest.raises(RunFileError, match="policy.pt"):
        load_run(tmp_path / "run")


@pytest.mark.parametrize(
    ("preset", "paper"),
    [
        ("burgers-po-k5-paper", "burgers-po"),
        ("burgers-fo-k5-paper", "burgers-fo"),
        ("ns-k5-lat8-paper", "ns"),
    ],
)
def test_parameter_counts_match_the_paper(preset, paper):
    config = PRESETS[preset]
    task, _ = make_task(config.env)
    env = RescaleActions(PDEVecEnv(task, config.ppo.n_envs))
    counts = parameter_counts(make_ppo(config.ppo, env, seed=0))
    assert counts["without_log_std"] == PAPER_PARAMETER_COUNTS[paper]
    assert counts["sb3"] == PAPER_PARAMETER_COUNTS[paper] + task.n_actions


def test_the_paper_ppo_settings_are_the_presets():
    burgers, ns = PRESETS["burgers-fo-k10-paper"], PRESETS["ns-k5-lat4-paper"]
    ppo = burgers.ppo
    assert (ppo.learning_rate, ppo.gamma, ppo.gae_lambda, ppo.clip_range) == (3e-4, 0.99, 0.95, 0.3)
    assert (ppo.n_epochs, ppo.batch_size, ppo.max_grad_norm, ppo.hidden) == (30, 128, 0.5, 128)
    assert ppo.n_samples == 256 and ns.ppo.n_samples == 128
    assert burgers.ppo_updates_per_collection == 9
    assert PRESETS["burgers-po-k5-paper"].ppo_updates_per_collection == 4
    assert ns.surrogate.architecture == "ns-lat4"
    assert PRESETS["ns-k5-lat8-paper"].surrogate.architecture == "ns-lat8"


def test_configs_round_trip_and_reject_unknown_keys(tmp_path):
    for config in PRESETS.values():
        assert config_from_dict(json.loads(json.dumps(config_to_dict(config)))) == config
    path = tmp_path / "my.toml"
    path.write_text(
        'preset = "burgers-fo-k5-paper"\nn_collections = 3\n[ppo]\nlearning_rate = 1e-4\n'
    )
    config = load_config(path)
    assert config.n_collections == 3 and config.ppo.learning_rate == 1e-4
    assert config.name == "my"  # a changed config is not labelled as the paper's preset
    assert config.surrogate == PRESETS["burgers-fo-k5-paper"].surrogate
    path.write_text('preset = "burgers-fo-k5-paper"\n[ppo]\nlearnig_rate = 1e-4\n')
    with pytest.raises(
        ValueError, match=r"unknown key 'learnig_rate' in \[ppo\]; did you mean 'learning_rate'"
    ):
        load_config(path)
    path.write_text("n_colections = 3\n")
    with pytest.raises(ValueError, match="did you mean 'n_collections'"):
        load_config(path)
    with pytest.raises(KeyError, match="did you mean 'burgers-fo-k5'"):
        load_config("burgers-fo-k6")


def test_a_trained_run_evaluates_from_the_command_line(po_baseline_run, tmp_path, capsys):
    out = po_baseline_run
    assert (
        main(
            ["evaluate", "--policy", str(out), "--seeds", "42", "--json", str(tmp_path / "e.json")]
        )
        == 0
    )
    data = json.loads((tmp_path / "e.json").read_text())
    assert data["controller"] == "ppo:burgers-po-baseline" and data["env"] == "burgers-po"
    final = json.loads((out / "metrics.json").read_text())["final"]["windows"]  # seed 42 too
    for window, stats in final.items():
        assert data["windows"][window]["per_step_mean"] == pytest.approx(stats["per_step_mean"])
    # a run directory is never overwritten
    assert main(["train", "burgers-po-baseline", "--out", str(out), "--fast"]) == 2


# -- the phase t / T on Navier-Stokes ------------------------------------------------------


class _Seen:
    """A controller that records the observations it is given and answers another's actions."""

    def __init__(self, policy):
        self.policy, self.observations = policy, []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.observations.append(np.array(observation))
        return self.policy.predict(observation, state, episode_start, deterministic)


class _SeenModel:
    """A PPO model that records the observations its ``predict`` is given."""

    def __init__(self, model):
        self.model, self.policy, self.observations = model, model.policy, []

    def predict(self, observation, *args):
        self.observations.append(np.array(observation))
        return self.model.predict(observation, *args)


@pytest.fixture(scope="module")
def ns_task():
    """The cavity of the evaluation (199 steps; building one solves for its pressure map)."""
    return evaluation_task("ns")


def _untrained_ns_run(task, phase):
    """An ``ns-baseline-projected`` result at the cut budget, its policy built, not trained."""
    preset = ablation_step("ns-baseline-projected")
    config = replace(preset, ppo=replace(preset.ppo, phase=phase)).fast()
    env = _policy_env(PDEVecEnv(task, config.ppo.n_envs), task, config.ppo)
    model = make_ppo(config.ppo, _with_phase(env, task, config.ppo), seed=0)
    directions = np.linalg.qr(np.random.default_rng(0).normal(size=(task.n_obs, 6)))[0].T
    set_projection(model, directions, np.zeros(task.n_obs), np.ones(task.n_obs))
    controller = policy_controller(model, task, config.ppo)
    parameters = parameter_counts(model)
    return TrainResult(config, 0, True, model, controller, 0, 0.0, [], {}, parameters)


def test_the_ns_presets_show_the_phase_and_the_ablation_is_the_papers_observation():
    assert all(c.ppo.phase for c in PRESETS.values() if c.env == "ns")
    assert not any(c.ppo.phase for c in PRESETS.values() if c.env != "ns")
    paper = load_config("benchmarks/ablations/ns-k5-projected-no-time.toml")
    timed = PRESETS["ns-k5-linear-id"]
    assert paper.name == "ns-k5-projected-no-time" and not paper.ppo.phase
    assert replace(paper, name=timed.name, ppo=replace(paper.ppo, phase=True)) == timed
    with pytest.raises(ValueError, match="time-invariant"):
        config_from_dict({"preset": "burgers-fo-k5-linear-id", "ppo": {"phase": True}})


def test_the_ns_policy_sees_the_phase_last_on_the_real_env_and_the_field_unchanged(ns_task):
    task = ns_task
    plain, timed = PDEVecEnv(task, 2), PhaseVecEnv(PDEVecEnv(task, 2), task.phase_steps)
    assert task.phase_steps == task.episode_steps == 199
    assert timed.observation_space.shape == (task.n_obs + 1,)
    plain.seed(5)
    timed.seed(5)
    obs, seen = plain.reset(), timed.reset()
    np.testing.assert_array_equal(seen, np.c_[obs, np.zeros(2)])
    actions = np.random.default_rng(0).uniform(0, 4, (199, 2, 1))
    for t, action in enumerate(actions, start=1):
        obs, _, dones, infos = plain.step(action)
        seen, _, done_too, infos_too = timed.step(action)
        np.testing.assert_array_equal(done_too, dones)
        assert dones.all() == (t == 199)
        np.testing.assert_array_equal(seen, np.c_[obs, np.full(2, 0 if t == 199 else t / 199)])
    for info, mine in zip(infos, infos_too, strict=True):  # the last step's own phase, 1
        np.testing.assert_array_equal(
            mine["terminal_observation"], np.r_[info["terminal_observation"], 1.0]
        )


def test_a_saved_ns_policy_counts_its_steps_and_passes_the_phase_by_its_projection(
    ns_task, tmp_path
):
    timed = _untrained_ns_run(ns_task, phase=True)
    assert timed.model.observation_space.shape == (883,)
    run = load_run(save_run(timed, tmp_path / "run"))
    assert run.config.ppo.phase and isinstance(run.controller, PhaseController)
    np.testing.assert_array_equal(  # the policy read back acts as the one saved
        evaluate(run.controller, "ns", seeds=(42,), task=ns_task).rewards,
        evaluate(timed.controller, "ns", seeds=(42,), task=ns_task).rewards,
    )
    extractor = run.controller.policy.model.policy.features_extractor
    assert extractor.features_dim == run.config.ppo.projection + 1
    seen = run.controller.policy = _Seen(run.controller.policy)
    env = PDEVecEnv(ns_task, 2)
    obs, state, starts = env.reset(), None, np.ones(2, dtype=bool)
    for t in range(4):
        if t == 2:
            starts = np.array([True, False])  # member 0 starts over
        action, state = run.controller.predict(obs, state, starts)
        np.testing.assert_array_equal(seen.observations[-1][:, :-1], obs)
        phase = seen.observations[-1][:, -1]
        assert phase.tolist() == [(t if t < 2 else t - 2) / 199, t / 199]
        features = extractor(torch.as_tensor(seen.observations[-1], dtype=torch.float32))
        np.testing.assert_array_equal(features[:, -1].numpy(), phase.astype(np.float32))
        obs, _, _, _ = env.step(action)
        starts = np.zeros(2, dtype=bool)


def test_the_switch_restores_the_papers_observation_and_old_configs_read_as_off(ns_task, tmp_path):
    paper = _untrained_ns_run(ns_task, phase=False)
    assert paper.model.observation_space.shape == (882,)
    assert paper.model.policy.features_extractor.features_dim == paper.config.ppo.projection
    directory = save_run(paper, tmp_path / "run")
    # a config written before the key existed: it reads as off and acts as the one saved
    stored = json.loads((directory / "config.json").read_text())
    del stored["ppo"]["phase"]
    (directory / "config.json").write_text(json.dumps(stored))
    manifest = artifacts.read_manifest(directory)
    files = {**manifest.files, **artifacts.record_files(directory, ["config.json"])}
    artifacts.write_manifest(directory, artifacts.Manifest(manifest.preset, files))
    run = load_run(directory)
    assert not run.config.ppo.phase and run.config == paper.config
    assert isinstance(run.controller, PolicyController)
    again = evaluate(run.controller, "ns", seeds=(42,), task=ns_task)
    np.testing.assert_array_equal(
        again.rewards, evaluate(paper.controller, "ns", seeds=(42,), task=ns_task).rewards
    )
    seen = run.controller.model = _SeenModel(run.controller.model)
    obs = PDEVecEnv(ns_task, 2).reset()
    run.controller.predict(obs, None, np.ones(2, dtype=bool))
    np.testing.assert_array_equal(seen.observations[-1], obs.astype(np.float32))  # the field


def _output_error_config():
    """The nu = 0.01 FO output-error preset with smaller fits (the fast budget cuts them)."""
    base = PRESETS["burgers-fo-nu001-k5"]
    surrogate = replace(base.surrogate, epochs=30, refit_epochs=10, horizon=5, threshold=0.2)
    return replace(base, name="fo-nu001-k5-output-error", surrogate=surrogate)


def test_ppo_last_trains_on_the_deployed_sparse_model_which_the_plant_uses(tmp_path, capsys):
    from symctl.control.nmpc import LatentNMPC
    from symctl.pipeline.control import build_controller, run_plant
    from symctl.symbolic.latent_model import LatentModel

    config = _output_error_config()
    result = train(config, seed=0, fast=True)
    metrics = result.metrics()
    fast = config.fast()
    # one more round of PPO updates than collections, on the sparse model, then evaluated
    rounds = fast.n_collections + 1
    assert result.model.num_timesteps == rounds * fast.ppo_updates_per_collection * 32
    assert metrics["curve"][-1]["after_final_updates"] is True
    assert metrics["final"]["windows"] == metrics["curve"][-1]["windows"]
    mask = np.asarray(metrics["threshold"]["ppo_trained_on_mask"])
    assert mask.shape == tuple(result.surrogate.model_.mask.shape)
    np.testing.assert_array_equal(mask, result.surrogate.model_.mask.numpy())
    assert 0 < mask[:, 1:].sum() < mask[:, 1:].size  # thresholding removed terms
    fits = metrics["surrogate_fits"]
    assert len(fits) == 1 + config.fast().n_collections
    # the caps: warm-started refits in the loop, the last one a fresh fit of the whole buffer
    n = config.fast().n_collections
    assert [f["epochs"] for f in fits] == [2] + [1] * (n - 1) + [2]
    out = tmp_path / "run"
    save_run(result, out)
    assert main(["equations", str(out), "--format", "json"]) == 0
    printed = json.loads(capsys.readouterr().out)["terms"]
    latent = LatentModel.from_json((out / "latent_model.json").read_bytes())
    plant = run_plant(out).plant
    np.testing.assert_array_equal(plant.latent.coefficients, latent.coefficients)
    # the printed equations are what the NMPC evaluates, term by term: the coefficients of
    # its latent map, recovered by least squares on the library's monomials at random points
    nmpc = build_controller(
        "nmpc", run_plant(out), 5, None, evaluation_task("burgers-fo", nu=0.01)
    ).policy
    assert isinstance(nmpc, LatentNMPC)
    points = np.random.default_rng(0).normal(size=(64, latent.n_state + latent.n_control))
    f = nmpc.plant.latent_map()
    values = np.array([f(p[: latent.n_state], p[latent.n_state :]).full().ravel() for p in points])
    monomials = np.prod(points[:, None, :] ** latent.exponents[None], axis=2)
    recovered = np.linalg.lstsq(monomials, values, rcond=None)[0]
    evaluated = {
        (tuple(latent.exponents[row]), eq + 1): recovered[row, eq]
        for row, eq in zip(*np.nonzero(np.abs(recovered) > 1e-9), strict=True)
    }
    shown = {(tuple(t["exponents"]), t["equation"]): t["coefficient"] for t in printed}
    assert set(shown) == set(evaluated) and len(shown) == latent.active_terms
    for term, coefficient in shown.items():
        assert evaluated[term] == pytest.approx(coefficient, rel=1e-9, abs=1e-12), term
    active = latent.coefficients != 0
    assert not np.any(active & (mask == 0))  # every printed term is one PPO trained with
    np.testing.assert_array_equal(active[:, 1:], mask[:, 1:] > 0)
    # the analysis finds the family of equilibria along the conserved mean
    assert main(["analyze", str(out)]) == 0
    analysis = json.loads((out / "analysis.json").read_text())
    assert analysis["conserved_states"] == [0] and analysis["equilibria"]
    assert [1.0, 0.0] in analysis["equilibria"][0]["eigenvalues"]
    # the conserved mean is exact in the deployed model: the zero field rests at zero action
    model = result.surrogate.model_
    with torch.no_grad():
        rest = model.predict(torch.zeros(1, model.architecture.n_obs), torch.zeros(1, 8))
    assert torch.count_nonzero(rest) == 0


def test_a_run_resumed_from_its_last_checkpoint_ends_as_the_uninterrupted_one(tmp_path):
    """With thresholding at every refit the run's end needs the last refit's dense model and
    thresholding record: the last checkpoint holds both, so nothing is thresholded twice."""
    config = _output_error_config()
    whole = train(config, seed=2, fast=True, log_dir=tmp_path)
    assert (tmp_path / f"checkpoint-{config.fast().n_collections:05d}" / "surrogate-dense").is_dir()
    resumed = train(config, seed=2, fast=True, log_dir=tmp_path, resume=True)
    assert timeless(whole.metrics())["threshold"] == timeless(resumed.metrics())["threshold"]
    for a, b in (
        (whole.surrogate.model_, resumed.surrogate.model_),
        (whole.dense_model, resumed.dense_model),
    ):
        for key, value in a.state_dict().items():
            assert torch.equal(value, b.state_dict()[key]), key


def test_every_ablation_configuration_loads():
    """The configurations under benchmarks/ablations/ stay runnable as the presets change."""
    root = Path(__file__).resolve().parents[1] / "benchmarks" / "ablations"
    paths = sorted(root.glob("*.toml"))
    assert len(paths) >= 50
    for path in paths:
        assert load_config(path).name, path.name


def test_the_ablation_steps_are_files_on_top_of_a_preset_and_their_old_names_say_so():
    steps = sorted(ABLATION_STEPS.glob("*.toml"))
    assert {p.stem for p in steps} == set(RETIRED_STEPS)
    for path in steps:
        config = load_config(path)
        assert config.name == path.stem and config.name not in PRESETS
        base = tomllib.loads(path.read_text())["preset"]
        assert base in PRESETS  # one of the presets, not another step
    observed = ablation_step("burgers-po-k5-observed")  # the linear-id preset, less 3 changes
    linear_id = PRESETS["burgers-po-k5-linear-id"]
    assert not observed.conserved_mean and observed.surrogate.activation == "sigmoid"
    assert (
        replace(
            observed,
            name=linear_id.name,
            conserved_mean=True,
            surrogate=replace(observed.surrogate, activation="identity"),
            ppo=replace(observed.ppo, n_epochs=1),
        )
        == linear_id
    )
    with pytest.raises(ConfigError, match="steps/burgers-po-k5-observed.toml"):
        load_config("burgers-po-k5-observed")
    with pytest.raises(ConfigError, match="no longer a preset"):
        config_from_dict({"preset": "ns-baseline-projected"})
