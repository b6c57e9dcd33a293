"""The leaderboard: every controller on the held-out test set, its file, its tables."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import Recorder, built_once

from symctl.cli import main
from symctl.config import PRESETS
from symctl.errors import UnknownNameError
from symctl.evaluation import evaluate, evaluation_task, paired_difference, summarize
from symctl.pipeline.leaderboard import (
    HEADLINE_COLUMNS,
    LEADERBOARD_FORMAT,
    README_END,
    README_START,
    headline_table,
    leaderboard_markdown,
    paired_from_values,
    read_leaderboard,
    read_values,
    run_cases,
    run_leaderboard,
    with_headline,
)
from symctl.results import provenance, read_result, write_result

ROOT = Path(__file__).resolve().parents[2]
MEMBERS = 6
ORACLE_MEMBERS = 4  # fewer than the quick look's: the gap is computed on the oracle's own


def _stand_in_oracle(directory: Path) -> Path:
    """An oracle directory whose open loops are P's own actions on the first test members.

    Replayed, they reproduce P's rewards exactly (the reward reads the true state), so P's
    gap closed is 1, zero control's 0, and whatever beats P beats this "oracle".
    """
    from symctl.controllers import make_baseline

    task = evaluation_task("burgers-po")
    recorder = Recorder(make_baseline("p", task))
    evaluate(recorder, "burgers-po", "test", task=task, members=ORACLE_MEMBERS)
    directory.mkdir(parents=True)
    np.savez(directory / "actions-burgers-po.npz", actions=np.stack(recorder.actions, axis=1))
    data = {
        "cases": {"burgers-po": {"problem": "burgers-nu1", "members": ORACLE_MEMBERS}},
        "problems": {"burgers-nu1": {"wall_time_per_ic_s": 0.0}},
    }
    write_result(directory / "oracle.json", ("symctl-oracle", 1), data, ["a", "stand-in"])
    return directory


@pytest.fixture(scope="session")
def board(po_pipeline, po_baseline_run, tmp_path_factory):
    """``symctl leaderboard`` on burgers-po with a Dyna and a model-free run, 6 members.

    Built once for the session (its tests may land on different xdist workers); no test
    writes into it.
    """

    def build(out: Path) -> None:
        oracle = _stand_in_oracle(out.parent / f"{out.name}-oracle")
        argv = ["leaderboard", "--runs", str(po_pipeline), str(po_baseline_run)]
        argv += ["--cases", "burgers-po", "--members", str(MEMBERS), "--out", str(out)]
        argv += ["--peer-ranks", "2", "--oracle", str(oracle)]  # one rank: no search on dev
        assert main(argv) == 0

    return built_once(tmp_path_factory, "po-leaderboard", build)


def test_the_leaderboard_file_follows_its_schema(board, po_pipeline):
    data = read_leaderboard(board / "leaderboard.json")
    assert (data["format"], data["format_version"]) == LEADERBOARD_FORMAT
    assert data["partial"] and data["members"] == {"burgers": MEMBERS, "ns": MEMBERS}
    assert data["provenance"]["command"].startswith("symctl leaderboard --runs")
    case = data["cases"]["burgers-po"]
    assert case["window"] == "train" and case["reference"] == "lqg"
    assert case["windows"] == {"train": [0, 20], "extrapolation": [20, 100]}
    names = list(case["controllers"])
    baselines = ["lqg", "lqr-privileged", "p-tuned", "p", "zero", "oracle", "dmdc-mpc"]
    assert names[:7] == baselines
    learned = [f"burgers-po-k5-paper/{c}" for c in ("ppo", "nmpc", "lmpc", "lqr")]
    assert names[7:] == ["burgers-po-baseline/ppo", *learned]  # presets in name order
    reference = case["controllers"]["lqg"]
    tuning = reference["tuning"]  # its process noise, picked off the test set
    assert tuning["parameter"] == "process_noise" and tuning["seeds"] != "test"
    assert reference["real_steps"] == tuning["real_steps"] > 0
    assert f"process noise {tuning['value']:g} tuned" in reference["description"]
    comparisons = 0
    lqg = read_values(board / "values.json")["cases"]["burgers-po"]["lqg"]
    for name, entry in case["controllers"].items():
        if "unavailable" in entry:
            continue
        for key in ("mean", "std", "ci95", "n", "paired_vs", "latency_ms", "real_steps"):
            assert key in entry, (name, key)
        assert entry["windows"]["train"]["mean"] == entry["mean"]  # the headline window
        n = ORACLE_MEMBERS if name == "oracle" else MEMBERS
        fits = 3 if name == "dmdc-mpc" else 1  # the peer's data seeds
        assert entry["n"] == fits * n and entry["ci95"][0] <= entry["mean"] <= entry["ci95"][1]
        for window, stats in entry["windows"].items():
            paired = stats["paired_vs"]
            if name == "lqg":
                assert paired is None
                continue
            comparisons += 1
            assert paired["reference"] == "lqg"
            reference = np.mean(lqg[window][0][:n])  # paired on the contender's members
            assert paired["diff"] == pytest.approx(stats["mean"] - reference, abs=1e-9)
            assert paired["p_holm"] >= paired["p_value"]
            expected = "not separated"
            if paired["p_holm"] < 0.05:
                expected = "beats" if paired["diff"] > 0 else "loses to"
            assert paired["verdict"] == expected
    assert comparisons == data["comparisons"]
    ppo = case["controllers"]["burgers-po-k5-paper/ppo"]
    assert (
        ppo["training_seeds"] == [0]
        and ppo["fast"]
        and ppo["latent_model"]
        in (
            "linear",
            "nonlinear",
        )
    )
    assert (
        ppo["real_steps"]
        == json.loads((po_pipeline / "metrics.json").read_text())["fom_interactions"]
    )
    tuned = case["controllers"]["p-tuned"]
    assert tuned["tuning"]["seeds"] == "dev" and tuned["real_steps"] == 9 * 5 * 100
    assert case["controllers"]["lqr-privileged"]["privileged"]
    peer = case["controllers"]["dmdc-mpc"]
    assert peer["kind"] == "peer" and peer["training_seeds"] == [0, 1, 2]
    assert peer["real_steps"] == 2400 and peer["tuning"]["value"] == 2  # a Dyna run's budget
    assert "Kalman filter" in peer["description"]


def test_the_oracle_is_replayed_and_every_controller_gets_its_gap_closed(board):
    data = read_leaderboard(board / "leaderboard.json")
    controllers = data["cases"]["burgers-po"]["controllers"]
    oracle, p = controllers["oracle"], controllers["p"]
    values = read_values(board / "values.json")["cases"]["burgers-po"]
    for window in ("train", "extrapolation"):  # P's actions replayed: P's rewards exactly
        assert values["oracle"][window][0] == values["p"][window][0][:ORACLE_MEMBERS]
        assert p["windows"][window]["gap_closed"] == pytest.approx(1.0, abs=1e-12)
        assert controllers["zero"]["windows"][window]["gap_closed"] == 0.0
    for name, entry in controllers.items():
        stats = entry["windows"]["train"]
        assert stats["gap_members"] == ORACLE_MEMBERS
        above = np.mean(np.array(values[name]["train"])[:, :ORACLE_MEMBERS]) > oracle["mean"]
        assert stats["beats_oracle"] == above and (stats["gap_closed"] > 1) == above, name
    assert controllers["lqr-privileged"]["beats_oracle"]  # P is no oracle: flagged
    assert oracle["paired_vs"]["reference"] == "lqg" and oracle["privileged"]
    assert "‼" in (board / "leaderboard.md").read_text()
    row = headline_table(data).splitlines()[2].split(" | ")  # the first row of the table
    zero_column = 4 + [t for t, _ in HEADLINE_COLUMNS].index("zero")
    assert row[zero_column].endswith("(0)") and row[zero_column + 1].endswith("(1)")  # zero, P
    # the learned controllers against the peer: a second family of comparisons
    assert data["peer_comparisons"] == 2 * 5  # two windows x five learned controllers
    vs = controllers["burgers-po-k5-paper/nmpc"]["windows"]["train"]["vs_peer"]
    fits = np.mean(values["dmdc-mpc"]["train"], axis=0)  # one training seed, three data seeds
    again = paired_difference(np.array(values["burgers-po-k5-paper/nmpc"]["train"][0]), fits)
    assert (vs["diff"], vs["ci95"]) == (again.mean, list(again.ci95))
    assert vs["p_holm"] >= again.p_value


def test_the_leaderboard_numbers_are_the_controllers_own_on_the_test_set(board):
    """Re-evaluate two controllers by hand: the same rewards, so the same statistics."""
    from symctl.controllers import PhysicsLQG, make_baseline

    case = read_leaderboard(board / "leaderboard.json")["cases"]["burgers-po"]["controllers"]
    task = evaluation_task("burgers-po")
    p = evaluate(make_baseline("p", task), "burgers-po", "test", task=task, members=MEMBERS)
    lqg = evaluate(PhysicsLQG(task), "burgers-po", "test", task=task, members=MEMBERS)
    p_train, lqg_train = p.rewards[:, :20].mean(axis=1), lqg.rewards[:, :20].mean(axis=1)
    assert case["p"]["mean"] == summarize(p_train).mean
    assert case["p"]["ci95"] == list(summarize(p_train).ci95)
    diff = paired_difference(p_train, lqg_train)
    assert case["p"]["paired_vs"]["ci95"] == list(diff.ci95)
    assert case["p"]["paired_vs"]["p_value"] == diff.p_value
    # values.json holds these rewards: any other comparison comes from it, without a rerun
    values = read_values(board / "values.json")
    assert values["cases"]["burgers-po"]["p"]["train"] == [p_train.tolist()]
    again = paired_from_values(values, "burgers-po", "train", "p", "lqg")
    assert again == diff
    ppo = paired_from_values(
        values, "burgers-po", "extrapolation", "burgers-po-k5-paper/ppo", "lqg"
    )
    paired = case["burgers-po-k5-paper/ppo"]["windows"]["extrapolation"]["paired_vs"]
    assert (ppo.mean, list(ppo.ci95)) == (paired["diff"], paired["ci95"])
    two = {"cases": {"c": {"a": {"w": [[1.0, 2.0]] * 2}, "b": {"w": [[1.0, 0.0]] * 3}}}}
    with pytest.raises(ValueError, match="2 training seeds and 'b' 3"):
        paired_from_values(two, "c", "w", "a", "b")


def test_the_markdown_renders_from_the_json_alone(board, tmp_path, capsys):
    source = tmp_path / "leaderboard.json"
    shutil.copy(board / "leaderboard.json", source)
    readme = tmp_path / "README.md"
    readme.write_text(f"# A project\n\n{README_START} -->\nold table\n{README_END}\n\nthe rest\n")
    assert main(["leaderboard", "--from", str(source), "--readme", str(readme)]) == 0
    assert (tmp_path / "leaderboard.md").read_text() == (board / "leaderboard.md").read_text()
    data = read_leaderboard(source)
    table = headline_table(data)
    assert capsys.readouterr().out == table
    text = readme.read_text()
    assert "old table" not in text and table in text and text.endswith("the rest\n")
    assert with_headline(text, data) == text  # regenerating changes nothing
    md = leaderboard_markdown(data)
    assert "## `burgers-po`" in md and "Partial" in md and "`burgers-po-k5-paper/nmpc`" in md
    rows = [line for line in table.splitlines() if line.startswith("| `burgers-po`")]
    assert len(rows) == 2  # one per learned preset (the Dyna run, the model-free run)
    with pytest.raises(ValueError, match="no leaderboard block"):
        with_headline("# no markers\n", data)


def test_bad_leaderboard_arguments_are_refused(board, tmp_path, capsys, po_pipeline):
    source = board / "leaderboard.json"
    assert main(["leaderboard", "--from", str(source), "--out", str(tmp_path)]) == 2
    assert "--from re-renders a leaderboard" in capsys.readouterr().err
    assert main(["leaderboard", "--cases", "ns"]) == 2
    assert "needs --out DIR" in capsys.readouterr().err
    with pytest.raises(UnknownNameError, match="evaluation case"):
        run_leaderboard(cases=["burgers"])
    with pytest.raises(ValueError, match=r"members must lie in \[1, 50\] for case 'ns', got 80"):
        run_leaderboard(cases=["burgers-po", "ns"], members=80)  # before burgers-po is run
    twin = tmp_path / "twin"
    shutil.copytree(po_pipeline, twin)
    with pytest.raises(ValueError, match=r"repeat a training seed \(\[0, 0\]\)"):
        run_leaderboard([po_pipeline, twin], cases=["burgers-po"], members=2)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="holds no run directory"):
        run_leaderboard([empty])


@pytest.mark.parametrize(
    ("preset", "cases"),
    [
        ("burgers-fo-k5-linear-id", ["burgers-fo"]),
        ("burgers-po-nu001-k5-linear-id", ["burgers-po-nu001", "burgers-po-bell"]),
        ("burgers-fo-nu001-k5", ["burgers-fo-nu001", "burgers-fo-bell"]),
        ("ns-k5-linear-id", ["ns"]),
    ],
)
def test_a_run_is_scored_on_its_own_case_and_on_the_bell_at_its_physics(preset, cases):
    info = SimpleNamespace(config=PRESETS[preset], directory=Path("run"))
    assert run_cases(info) == cases


def test_a_run_on_an_env_of_no_case_is_refused():
    from dataclasses import replace

    config = replace(PRESETS["burgers-fo-k5-paper"], env_overrides={"nu": 0.1})
    with pytest.raises(ValueError, match="none of the leaderboard's cases"):
        run_cases(SimpleNamespace(config=config, directory=Path("run")))


def test_a_result_carries_its_provenance(tmp_path):
    path = write_result(tmp_path / "sub" / "r.json", ("symctl-test", 3), {"x": 1.5}, ["a", "b c"])
    data = read_result(path, ("symctl-test", 3))
    assert data["x"] == 1.5
    prov = data["provenance"]
    assert prov["command"] == "a 'b c'"
    assert len(prov["git"]["commit"]) == 40 and isinstance(prov["git"]["dirty"], bool)
    assert prov["versions"]["numpy"] == np.__version__ and prov["versions"]["symctl"]
    assert prov["machine"]["cpus"] >= 1 and prov["date"].endswith("+00:00")
    with pytest.raises(ValueError, match="must not set"):
        write_result(tmp_path / "r.json", ("f", 1), {"provenance": 1})
    from symctl.artifacts import IncompatibleVersionError

    with pytest.raises(IncompatibleVersionError):
        read_result(path, ("symctl-test", 4))
    assert provenance("x")["command"] == "x"


def test_the_readme_headline_table_is_the_committed_leaderboard():
    data = read_leaderboard(ROOT / "results" / "leaderboard" / "leaderboard.json")
    readme = (ROOT / "README.md").read_text()
    assert README_START in readme
    assert with_headline(readme, data) == readme, (
        "regenerate it: symctl leaderboard --from results/leaderboard/leaderboard.json "
        "--readme README.md"
    )
    assert not data["partial"] and data["members"] == {"burgers": 100, "ns": 50}
    md = (ROOT / "results" / "leaderboard" / "leaderboard.md").read_text()
    assert md == leaderboard_markdown(data)
