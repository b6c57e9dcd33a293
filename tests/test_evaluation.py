"""The evaluation protocol, the classical baselines and the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from symctl.cli import main
from symctl.config import PRESETS
from symctl.controllers import (
    ConstantController,
    OpenLoopController,
    ProportionalController,
    ZeroController,
    make_baseline,
)
from symctl.envs import make_env, make_task
from symctl.errors import UnknownNameError
from symctl.evaluation import (
    CASES,
    SEEDS,
    TEST_SIZES,
    TUNING_SEEDS,
    case_lqg,
    evaluate,
    evaluation_task,
    held_out_generators,
    paired_difference,
    tune_constant,
    tune_lqg,
    tune_proportional,
)


def test_proportional_controller_averages_the_sensors_inside_each_actuator():
    task, _ = make_task("burgers-po")
    p = ProportionalController.for_task(task, gain=5.0)
    obs = np.random.default_rng(0).normal(size=48)
    action, state = p.predict(obs)
    assert state is None and action.shape == (8,)
    # 48 sensors at stride 5: actuator 0 covers grid 0..31, i.e. sensors 0, 5, ..., 30
    assert action[0] == pytest.approx(-5.0 * obs[:7].mean())
    expected = [
        -5.0 * obs[(task.sensors >= 32 * i) & (task.sensors < 32 * (i + 1))].mean()
        for i in range(8)
    ]
    np.testing.assert_allclose(action, expected, rtol=1e-12)


def test_open_loop_controller_keeps_its_step_counter_in_the_state():
    ctrl = OpenLoopController(lambda t: 3.0 - 5.0 * t, dt=1e-3)
    obs = np.zeros((2, 882))
    a0, state = ctrl.predict(obs)
    a1, state = ctrl.predict(obs, state)
    a2, state = ctrl.predict(obs, state, episode_start=np.array([True, False]))
    np.testing.assert_allclose(a0[:, 0], 3.0)
    np.testing.assert_allclose(a1[:, 0], 3.0 - 5e-3)
    np.testing.assert_allclose(a2[:, 0], [3.0, 3.0 - 1e-2])


def test_baseline_names_are_checked_per_pde():
    with pytest.raises(UnknownNameError, match="'p'"):
        make_baseline("p", make_task("ns")[0])
    assert isinstance(make_baseline("zero", make_task("ns")[0]), ZeroController)
    assert isinstance(make_baseline("constant", make_task("ns")[0]), ConstantController)


def test_evaluation_matches_a_hand_written_loop():
    task, _ = make_task("burgers-fo")
    p = ProportionalController.for_task(task)
    result = evaluate(p, "burgers-fo", seeds=(42, 123))
    assert result.rewards.shape == (2, 100) and result.diverged == 0
    for i, seed in enumerate((42, 123)):
        env = make_env("burgers-fo", episode_steps=100)
        obs, _ = env.reset(seed=seed)
        rewards = []
        for _ in range(100):
            obs, r, *_ = env.step(p.predict(obs)[0])
            rewards.append(r)
        np.testing.assert_allclose(result.rewards[i], rewards, rtol=1e-10)
    train = result.rewards[:, :20].mean(axis=1)
    assert result.windows["train"].per_step_mean == pytest.approx(train.mean())
    assert result.windows["train"].per_step_std == pytest.approx(train.std())
    extra = result.rewards[:, 20:].sum(axis=1)
    assert result.windows["extrapolation"].sum_mean == pytest.approx(extra.mean())
    assert result.windows["extrapolation"].steps == 80


def test_each_seed_draws_its_own_initial_condition_but_the_paper_protocol_shares_one():
    zero = ZeroController(8)
    corrected = evaluate(zero, "burgers-fo")
    paper = evaluate(zero, "burgers-fo", protocol="paper")
    assert corrected.seeds == SEEDS
    assert corrected.windows["train"].per_step_std > 0
    # zero control ignores the (seed-dependent) noise: one shared IC gives identical episodes
    assert paper.windows["train"].per_step_std == 0.0
    assert paper.windows["train"].steps == 19 and paper.windows["extrapolation"].steps == 79
    p = ProportionalController.for_task(make_task("burgers-fo")[0])
    assert evaluate(p, "burgers-fo", protocol="paper").windows["train"].per_step_std > 0


def test_paper_protocol_uses_the_pre_step_reward_sequence():
    zero = ZeroController(8)
    paper = evaluate(zero, "burgers-fo", seeds=(42,), protocol="paper")
    env = make_env("burgers-fo", episode_steps=100, controlgym_compat=True)
    _, info = env.reset(seed=42, options={"initial_state": paper_ic()})
    rewards = [env.step(np.zeros(8))[1] for _ in range(100)]
    np.testing.assert_allclose(paper.rewards[0], rewards, rtol=1e-12)
    assert paper.windows["train"].per_step_mean == pytest.approx(np.mean(rewards[1:20]))


def paper_ic():
    from gymnasium.utils import seeding

    return make_task("burgers-fo")[0].sample_initial_state(seeding.np_random(42)[0])


def test_bell_case_scores_only_the_controlled_steps():
    zero = ZeroController(8)
    result = evaluate(zero, "burgers-fo-bell", seeds=(5,))
    env = make_env("burgers-fo-bell", episode_steps=120)
    env.reset(seed=5)
    rewards = [env.step(np.zeros(8))[1] for _ in range(120)]
    np.testing.assert_allclose(result.rewards[0], rewards[20:], rtol=1e-10)


def test_diverged_episodes_are_counted_and_penalised_over_the_whole_window():
    push = ConstantController(np.full(8, 10.0))
    result = evaluate(push, "burgers-fo", seeds=(1, 2), divergence_bound=3.0)
    assert result.diverged == 2
    rewards = result.rewards
    assert np.all(np.isfinite(rewards))
    first = int(np.argmax(rewards[0] == rewards[0].min()))
    # after the divergence every step counts at the worst reward of the episode
    np.testing.assert_array_equal(rewards[0, first:], rewards[0].min())
    assert result.windows["extrapolation"].per_step_mean == pytest.approx(rewards[:, 20:].mean())


def test_navier_stokes_open_loop_beats_zero_lid_velocity():
    task, _ = make_task("ns")
    zero = evaluate(make_baseline("zero", task), "ns", seeds=(1, 2))
    open_loop = evaluate(make_baseline("open-loop", task), "ns", seeds=(1, 2))
    assert open_loop.windows["episode"].steps == 199
    assert open_loop.windows["episode"].per_step_mean > zero.windows["episode"].per_step_mean


def test_the_reference_lid_reproduces_the_reference_flow_from_its_first_field():
    from symctl.envs._base import BatchedPDE

    task = evaluation_task("ns")
    controller = make_baseline("reference-lid", task)
    batch = BatchedPDE(task, 1)
    start = np.zeros(task.state_shape)
    start[..., :2] = task.velocity_ref[0]
    obs, state = batch.reset(initial_state=start), None
    for k in range(task.episode_steps):
        action, state = controller.predict(obs, state)
        assert action[0, 0] == pytest.approx(4.0 - 10.0 * (k + 1) * task.solver.dt, abs=1e-12)
        out = batch.step(action, np.array([0]))
        obs = out["obs"]
        # no tracking error: the reward is the action cost alone
        assert out["reward"][0] == pytest.approx(-0.05 * (action[0, 0] - 2.0) ** 2, abs=1e-12)


def test_cli_evaluate_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "result.json"
    code = main(
        [
            "evaluate",
            "--env",
            "burgers-po",
            "--controller",
            "p",
            "--gain",
            "3",
            "--seeds",
            "42,123",
            "--json",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "extrapolation" in printed and "burgers-po" in printed
    data = json.loads(out.read_text())
    assert data["env"] == "burgers-po" and data["controller"] == "p"
    assert data["protocol"] == "corrected" and data["seeds"] == [42, 123]
    assert data["diverged"] == 0
    assert set(data["windows"]) == {"train", "extrapolation"}
    assert set(data["windows"]["train"]) >= {"per_step_mean", "per_step_std", "sum_mean", "sum_std"}
    p = ProportionalController.for_task(make_task("burgers-po")[0], gain=3.0)
    expected = evaluate(p, "burgers-po", seeds=(42, 123)).windows["train"].per_step_mean
    assert data["windows"]["train"]["per_step_mean"] == pytest.approx(expected)


def test_cli_rejects_a_controller_that_does_not_fit_the_pde(capsys):
    assert main(["evaluate", "--env", "ns", "--controller", "p"]) == 2
    assert "unknown baseline" in capsys.readouterr().err


def test_cli_rejects_bad_seeds():
    with pytest.raises(SystemExit):
        main(["evaluate", "--env", "ns", "--controller", "zero", "--seeds", "a,b"])


def test_divergence_during_the_warm_up_is_counted_not_a_crash():
    # the bell starts at 5; a bound of 4 is left during the 20 uncontrolled steps
    result = evaluate(ZeroController(8), "burgers-fo-bell", seeds=(1, 2), divergence_bound=4.0)
    assert result.diverged == 2
    assert np.all(np.isfinite(result.rewards))
    # every controlled step counts at the worst reward of the episode (the bell's cost)
    assert np.all(result.rewards <= -1e4)


def test_evaluation_rejects_compat_overrides_and_mismatched_tasks():
    with pytest.raises(ValueError, match="protocol='paper'"):
        evaluate(ZeroController(8), "burgers-fo", controlgym_compat=True)
    with pytest.raises(ValueError, match="evaluation_task"):
        evaluate(ZeroController(8), "burgers-fo", task=make_task("burgers-fo")[0])


def test_main_job_prints_every_case_and_writes_markdown(tmp_path, capsys):
    out = tmp_path / "baselines.md"
    assert main(["baselines", "--seeds", "42", "--markdown", str(out)]) == 0
    printed = capsys.readouterr().out
    for case in CASES:
        assert case in printed
    for controller in ("zero", "p", "constant", "open-loop"):
        assert f"| {controller} |" in out.read_text()
    assert out.read_text().startswith("<!-- generated by `symctl baselines")


# -- the dev and test sets of initial conditions -----------------------------------------------


def _first_training_states(task, seed: int, n_envs: int = 4, members: int = 64):
    """The first initial state of every real-env member a training run on ``task`` with
    ``seed`` seeds: its ``n_envs`` first envs take base seeds from fresh children of
    ``SeedSequence(seed)``, member ``i`` of one the generator of ``base + i``
    (:meth:`symctl.rl._run.Run.next_seed`), and evaluation during training the dev seeds."""
    from gymnasium.utils import seeding

    children = np.random.SeedSequence(seed).spawn(n_envs)
    bases = [int(child.generate_state(1)[0]) for child in children]
    seeds = [b + i for b in bases for i in range(members)] + list(SEEDS)
    return np.array([task.sample_initial_state(seeding.np_random(s)[0]).ravel() for s in seeds])


def test_the_test_set_is_held_out_from_every_training_seed_of_every_preset():
    for family, n in TEST_SIZES.items():
        case = "ns" if family == "ns" else "burgers-fo"
        generators = held_out_generators(case)
        assert len(generators) == n >= (50 if family == "ns" else 100)
        for g in generators:  # an integer seed's SeedSequence has no spawn key
            key = g.bit_generator.seed_seq.spawn_key
            assert len(key) == 2 and key[0] == (2 if family == "ns" else 1)
    # the tasks only draw initial states here: the Navier-Stokes ones need no pressure solve
    tasks = {"burgers-fo": make_task("burgers-fo")[0], "ns": make_task("ns", pressure="jacobi")[0]}
    tasks |= {case: make_task(CASES[case].preset)[0] for case in CASES if "bell" in case}
    held_out = {}
    for case in CASES:
        task = tasks["ns" if case == "ns" else case if "bell" in case else "burgers-fo"]
        held_out[case] = np.array(
            [task.sample_initial_state(g).ravel() for g in held_out_generators(case)]
        )
        assert len(np.unique(held_out[case].round(12), axis=0)) == len(held_out[case])
    # training draws uniform initial states (Burgers) or constant fields (Navier-Stokes)
    # whatever the viscosity or the sensors: every preset's env is one of the two
    assert {PRESETS[p].env.split("-")[0] for p in PRESETS} == {"burgers", "ns"}
    assert not any("bell" in PRESETS[p].env for p in PRESETS)
    for system in ("burgers-fo", "ns"):
        cases = [c for c in CASES if c.startswith(system.split("-")[0])]
        test_states = np.concatenate([held_out[c] for c in cases if "bell" not in c])
        for seed in range(10):
            drawn = _first_training_states(tasks[system], seed)
            gaps = np.abs(drawn[:, None, :] - test_states[None]).max(axis=2)
            assert gaps.min() > 1e-6, (system, seed)


@pytest.mark.slow
def test_common_random_numbers_make_paired_differences_exact(tmp_path, capsys):
    task = evaluation_task("burgers-po")
    p = ProportionalController.for_task(task)
    assert len(held_out_generators("burgers-po")) == 100
    a = evaluate(p, "burgers-po", "test", task=task, members=25)
    assert a.seed_set == "test" and a.seeds == tuple(range(25)) and a.rewards.shape == (25, 100)
    again = evaluate(p, "burgers-po", "test", task=task, members=25)
    np.testing.assert_array_equal(again.rewards, a.rewards)  # one batch size: bitwise
    # member i is the same episode whatever else is evaluated with it, to the last bits (the
    # batch size changes how the FFTs round): the first 10 on their own
    part = evaluate(p, "burgers-po", "test", task=task, members=10)
    np.testing.assert_allclose(part.rewards, a.rewards[:10], rtol=1e-12, atol=0)
    per_episode = a.rewards[:, :20].mean(axis=1)  # the train window of each episode
    itself = paired_difference(per_episode, per_episode)
    assert itself.mean == 0 and itself.ci95 == (0.0, 0.0)
    # the command line evaluates the same episodes (the cavity's 50: the cheaper set)
    out = tmp_path / "ns.json"
    argv = ["evaluate", "--env", "ns", "--controller", "open-loop", "--seeds", "test"]
    assert main([*argv, "--json", str(out)]) == 0
    ns_task = evaluation_task("ns")
    ns = evaluate(make_baseline("open-loop", ns_task), "ns", "test", task=ns_task)
    data = json.loads(out.read_text())
    assert data["seed_set"] == "test" and data["seeds"] == list(range(50))
    assert data["windows"] == ns.to_dict()["windows"]
    dev = evaluate(p, "burgers-po", "dev", task=task)
    assert dev.seed_set == "dev" and dev.seeds == SEEDS
    np.testing.assert_array_equal(dev.rewards, evaluate(p, "burgers-po", SEEDS, task=task).rewards)
    zero = evaluate(make_baseline("zero", task), "burgers-po", "dev", task=task)
    assert not np.array_equal(zero.rewards, dev.rewards)
    with pytest.raises(UnknownNameError, match="seed set"):
        evaluate(p, "burgers-po", "tests", task=task)
    with pytest.raises(ValueError, match="has 50 members"):
        held_out_generators("ns", 51)


def test_the_tuned_p_gain_is_the_best_of_its_grid_on_dev_only():
    tuned = tune_proportional("burgers-po", gains=(1.0, 5.0, 20.0))
    task = evaluation_task("burgers-po")
    for gain, score in tuned.scores.items():  # each score is that gain's evaluation on dev
        again = evaluate(
            ProportionalController.for_task(task, gain), "burgers-po", SEEDS, task=task
        )
        # the tuner runs the grid in one batch: the batch size changes the FFTs' last bits
        assert score == pytest.approx(again.windows["train"].per_step_mean, rel=1e-12, abs=0)
    assert tuned.value == max(tuned.scores, key=tuned.scores.get) and tuned.seeds == "dev"
    assert len(set(tuned.scores.values())) == 3  # the grid tells its gains apart
    assert tuned.to_dict()["grid"][1] == {"gain": 5.0, "per_step_mean": tuned.scores[5.0]}
    assert tuned.real_steps == 3 * len(SEEDS) * 100
    with pytest.raises(ValueError, match="not on the held-out test set"):
        tune_proportional("burgers-po", seeds="test")
    with pytest.raises(UnknownNameError, match="Burgers evaluation case"):
        tune_proportional("ns")
    with pytest.raises(ValueError, match="positive"):
        tune_proportional("burgers-po", gains=(0.0, 1.0))


def test_the_lqg_takes_process_noise_where_its_linearisation_is_wrong_and_none_elsewhere():
    # on the bell the zero-state linearisation misses the front: a filter that trusts it a
    # little less is better over both windows; at nu = 1 from uniform states it is exact up to
    # a small nonlinear term and any process noise only costs (reports/lqg-process-noise.md)
    picks = {}
    for case in ("burgers-fo-bell", "burgers-po"):
        tuned = tune_lqg(case, process_noise=(0.0, 0.01))
        task = evaluation_task(case)
        again = evaluate(case_lqg(case, task, 0.01), case, TUNING_SEEDS, task=task)
        assert tuned.scores[0.01] == pytest.approx(again.rewards.mean(), rel=1e-12, abs=0)
        assert tuned.value == max(tuned.scores, key=tuned.scores.get)
        warmup = CASES[case].warmup_steps
        assert tuned.real_steps == 2 * len(TUNING_SEEDS) * (again.rewards.shape[1] + warmup)
        picks[case] = tuned.value
    assert picks == {"burgers-fo-bell": 0.01, "burgers-po": 0.0}
    assert tuned.to_dict()["grid"][0] == {"process_noise": 0.0, "per_step_mean": tuned.scores[0.0]}
    with pytest.raises(ValueError, match="integer seeds"):
        tune_lqg("burgers-po", seeds="test")
    with pytest.raises(ValueError, match="at least one seed"):
        tune_lqg("burgers-po", seeds=())
    with pytest.raises(ValueError, match=">= 0"):
        tune_lqg("burgers-po", process_noise=(-0.01,))
    with pytest.raises(UnknownNameError, match="Burgers evaluation case"):
        tune_lqg("ns")


def test_the_tuned_lid_is_the_best_constant_of_its_grid_on_dev():
    tuned = tune_constant(lids=(0.0, 2.0, 3.0, 4.0))
    task = evaluation_task("ns")
    for lid, score in tuned.scores.items():
        again = evaluate(ConstantController([lid]), "ns", SEEDS, task=task)
        # the tuner runs all lids in one batch, whose size changes the solver's last bits
        assert score == pytest.approx(again.windows["episode"].per_step_mean, rel=1e-12, abs=0)
    assert tuned.parameter == "lid" and tuned.value == max(tuned.scores, key=tuned.scores.get)
    # the reference flow is driven by the lid 4 - 10 t (from 4 down to 2.01) and the action
    # cost pulls towards 2: the best constants lie between, neither none nor 4 is near them
    assert tuned.value in (2.0, 3.0)
    assert max(tuned.scores[0.0], tuned.scores[4.0]) < min(tuned.scores[2.0], tuned.scores[3.0])
    assert tuned.real_steps == 4 * len(SEEDS) * 199
    with pytest.raises(ValueError, match=r"within \[-1.0, 5.0\]"):
        tune_constant(lids=(6.0,))
    with pytest.raises(UnknownNameError, match="Navier-Stokes evaluation case"):
        tune_constant("burgers-fo")
