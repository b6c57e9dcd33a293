"""Bad input everywhere a user can reach it: the command line, config files and dicts, env
actions and initial states, controllers. Each gets a typed error with a one-line message.

Every bad input is paired with a valid one, so that a check cannot pass by rejecting
everything: a bad command line starts from a valid one and breaks one thing in it (the valid
form must parse), and the property tests draw a known mix of valid inputs, which must be
accepted and give the valid result, and of inputs broken in one known way, which must raise
that way's error and message.
"""

from __future__ import annotations

import functools
import hashlib
import math
import re
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import copy_run
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from symctl.cli import build_parser, main
from symctl.config import (
    PRESETS,
    PPOConfig,
    SurrogateConfig,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    load_config,
)
from symctl.controllers import (
    ConstantController,
    OpenLoopController,
    ProportionalController,
    ZeroController,
)
from symctl.envs import PDEEnv, VectorPDEEnv, make_env, make_task
from symctl.envs.vec import PDEVecEnv
from symctl.errors import (
    ActionError,
    ConfigError,
    InitialStateError,
    ObservationError,
    UnknownNameError,
)
from symctl.surrogate.autoencoder import ACTIVATIONS, ZERO_AT_ZERO

# ---- the command line ------------------------------------------------------------------------
#
# An entry is (template, good, bad, message): the command line is the template with its slot
# ``_`` replaced by the arguments ``good`` (a valid command line) or ``bad`` (the same with one
# thing broken), and ``message`` is what the error must say about that thing. ``{run}`` is a
# copy of a trained run (``symctl train``: what ``equations`` needs), ``{pipeline}`` a copy of
# a run through every stage (what ``analyze``, ``benchmark`` and ``report`` need).


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit status and stderr of ``symctl argv`` (argparse's errors exit through SystemExit)."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return int(code), capsys.readouterr().err


def _argv(template: str, part: str, places: dict[str, str]) -> list[str]:
    """``template`` with its slot ``_`` replaced by the words of ``part``, places filled in."""
    words = [w for word in template.split() for w in (part.split() if word == "_" else [word])]
    return [word.format(**places) for word in words]


def _parses(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The command of ``argv``, which the parser must accept (the command does not run)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit:
        pytest.fail(f"the parser rejects the valid {argv}: {capsys.readouterr().err}")
    assert args.func.__name__ == f"_cmd_{args.command}"
    return args.command


def _ids(entries: list[tuple[str, str, str, str]]) -> list[str]:
    """Test ids: the bad command line, the broken part in angle brackets."""
    return [
        " ".join(f"<{bad}>" if word == "_" else word for word in template.split())
        for template, _, bad, _ in entries
    ]


GOOD_TOML = """preset = "burgers-fo-k5-paper"
n_collections = 3
[ppo]
learning_rate = 1e-3
[surrogate]
threshold = 0.5
"""
BAD_TOMLS = {  # each breaks one line of GOOD_TOML
    "bad": ("[ppo]", "[ppo"),
    "typed": ("learning_rate = 1e-3", 'learning_rate = "fast"'),
    "typo": ("n_collections = 3", "n_colections = 3"),
    "range": ("threshold = 0.5", "threshold = -0.5"),
}


@pytest.fixture
def places(tmp_path: Path, po_run: Path, po_pipeline: Path) -> dict[str, str]:
    """``{run}``, ``{pipeline}``: copies of the shared runs; ``{new}``: a run directory to
    write; ``{file}``: a file that is no run; ``{dir}``: an empty directory; ``{missing}``:
    nothing; ``{tmp}``: a directory with ``good.toml`` and the ``BAD_TOMLS``."""
    (tmp_path / "a-file").write_text("not a run\n")
    (tmp_path / "empty").mkdir()
    (tmp_path / "good.toml").write_text(GOOD_TOML)
    for name, (line, broken) in BAD_TOMLS.items():
        assert line in GOOD_TOML
        (tmp_path / f"{name}.toml").write_text(GOOD_TOML.replace(line, broken))
    return {
        "run": str(copy_run(po_run, tmp_path, "run")),
        "pipeline": str(copy_run(po_pipeline, tmp_path, "pipeline")),
        "new": str(tmp_path / "new-run"),
        "file": str(tmp_path / "a-file"),
        "dir": str(tmp_path / "empty"),
        "missing": str(tmp_path / "missing"),
        "tmp": str(tmp_path),
    }


def _snapshot(root: Path) -> dict[str, str]:
    """Every file and directory below ``root`` with a digest of its content."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
        for p in sorted(root.rglob("*"))
    }


NOT_A_RUN = r"is not a run directory \(no such directory\)$"
NO_MANIFEST = r"empty has no MANIFEST\.json: the run did not finish"
NO_EQUATIONS = r"run has no latent_model\.json \(equations has not run\); run `symctl equations "
ONE_OF = r"give one of --controller \(a classical baseline\) and --policy DIR$"

USER_ERRORS = [  # main prints one line "symctl: error: ..." and returns 2
    ("evaluate --policy _", "{run}", "{missing}", "missing " + NOT_A_RUN),
    ("evaluate --policy _", "{run}", "{file}", r"a-file is not a run directory"),
    ("evaluate --policy _", "{run}", "{dir}", NO_MANIFEST),
    ("evaluate --controller zero _", "--env burgers-fo", "", r"--controller needs --env$"),
    (
        "evaluate --env ns --controller _",
        "zero",
        "p",
        r"unknown baseline for \w+ 'p'; known: constant, open-loop, reference-lid, zero$",
    ),
    ("evaluate --env ns _", "--controller zero", "", ONE_OF),
    ("evaluate --env burgers-po --policy {run} _", "", "--controller zero", ONE_OF),
    (
        "train _ --out {new}",
        "burgers-po-k5-paper",
        "no-such-preset",
        r"unknown training preset 'no-such-preset'; known: burgers-",
    ),
    (
        "train _ --out {new}",
        "burgers-po-k5-paper",
        "burgers-po-k6",
        r"did you mean 'burgers-po-k5'\?",
    ),
    ("train _ --out {dir}", "{tmp}/good.toml", "{missing}.toml", r"missing\.toml: No such file"),
    ("train _ --out {dir}", "{tmp}/good.toml", "{tmp}/bad.toml", r"bad\.toml is not a valid TOML"),
    (
        "train _ --out {dir}",
        "{tmp}/good.toml",
        "{tmp}/typed.toml",
        r"\[ppo\] learning_rate must be a finite number, got 'fast'$",
    ),
    (
        "train _ --out {dir}",
        "{tmp}/good.toml",
        "{tmp}/typo.toml",
        r"unknown key 'n_colections' in \[top level\]; did you mean 'n_collections'\?$",
    ),
    (
        "train _ --out {dir}",
        "{tmp}/good.toml",
        "{tmp}/range.toml",
        r"\[surrogate\] threshold must be >= 0\.0, got -0\.5$",
    ),
    (
        "run _ --out {dir}",
        "{tmp}/good.toml",
        "{tmp}/typed.toml",
        r"\[ppo\] learning_rate must be a finite number, got 'fast'$",
    ),
    ("equations _", "{run}", "{missing}", "missing " + NOT_A_RUN),
    ("equations _", "{run}", "{file}", r"a-file is not a run directory"),
    ("equations {run} _", "--threshold 0.2 --display-only", "--display-only", "needs a threshold"),
    ("analyze _", "{pipeline}", "{dir}", NO_MANIFEST),
    ("benchmark _", "{pipeline}", "{missing}", "missing " + NOT_A_RUN),
    ("report _", "{pipeline}", "{file}", r"a-file is not a run directory"),
    # a run directory used wrongly
    (
        "benchmark {pipeline} --controllers _",
        "zero,p",
        "zero,nope",
        r"unknown controller 'nope'; known: ",
    ),
    ("benchmark _ --controllers nmpc", "{pipeline}", "{run}", NO_EQUATIONS),
    ("analyze _", "{pipeline}", "{run}", NO_EQUATIONS),
    ("report _", "{pipeline}", "{run}", NO_EQUATIONS),
    (
        "evaluate --policy {run} --env _",
        "burgers-po",
        "ns",
        r"eval_case 'ns' runs another system than env 'burgers-po'",
    ),
    (
        "evaluate --policy {run} --env _",
        "burgers-po",
        "burgers-fo",
        r"eval_case 'burgers-fo' runs another system than env 'burgers-po'",
    ),
    (
        "train burgers-po-k5-paper --fast --out _",
        "{new}",
        "{run}",
        r"run is not empty; a run directory is never overwritten",
    ),
]

_EVALUATE = "evaluate --env burgers-fo --controller zero"
ARGPARSE_ERRORS = [  # argparse prints the usage and "symctl COMMAND: error: ...", exits with 2
    (f"{_EVALUATE} --seeds _", "42,123", "-1", r"argument --seeds: seeds must be >= 0, got '-1'$"),
    (f"{_EVALUATE} --seeds _", "42,123", "1,x", r"argument --seeds: --seeds takes integers like"),
    (f"{_EVALUATE} --seeds _", "42", ",", r"argument --seeds: --seeds needs at least one seed$"),
    (
        "evaluate --env burgers-fo --controller p --gain _",
        "2.5",
        "nan",
        r"argument --gain: must be a finite number, got 'nan'$",
    ),
    (
        f"{_EVALUATE} --json _",
        "{tmp}/out.json",
        "{missing}/x.json",
        r"argument --json: directory '\S*missing' does not exist$",
    ),
    (
        f"{_EVALUATE} --json _",
        "{tmp}/out.json",
        "{dir}",
        r"argument --json: \S*empty is a directory; give a file name$",
    ),
    (f"{_EVALUATE} --protocol _", "paper", "nope", r"argument --protocol: invalid choice: 'nope'"),
    (
        "evaluate --env _ --controller zero",
        "burgers-fo",
        "nope",
        r"argument --env: invalid choice: 'nope' \(choose from 'burgers-fo', ",
    ),
    (
        "evaluate --env burgers-fo --controller _",
        "zero",
        "lqr",
        r"argument --controller: invalid choice: 'lqr' \(choose from 'zero', ",
    ),
    (
        "train burgers-fo-k5-paper --out _",
        "{new}",
        "{file}",
        r"argument --out: \S*a-file exists and is not a directory$",
    ),
    (
        "train burgers-fo-k5-paper --out {new} --seed _",
        "3",
        "-1",
        r"argument --seed: must be >= 0, got -1$",
    ),
    (
        "train burgers-fo-k5-paper --out {new} --seed _",
        "3",
        "1.5",
        r"argument --seed: expected an integer, got '1\.5'$",
    ),
    (
        "train burgers-fo-k5-paper _",
        "--out {new}",
        "",
        r"the following arguments are required: --out$",
    ),
    (
        "run burgers-fo-k5-paper --out _",
        "{new}",
        "{file}",
        r"argument --out: \S*a-file exists and is not a directory$",
    ),
    (
        "run burgers-fo-k5-paper --out {new} --threshold _",
        "0.1",
        "-0.1",
        r"argument --threshold: must be a finite number >= 0, got '-0\.1'$",
    ),
    (
        "equations {run} --threshold _",
        "0.2",
        "inf",
        r"argument --threshold: must be a finite number >= 0, got 'inf'$",
    ),
    (
        "equations {run} --threshold _",
        "0.2",
        "-1",
        r"argument --threshold: must be a finite number >= 0, got '-1'$",
    ),
    ("equations {run} --precision _", "5", "-3", r"argument --precision: must be >= 0, got -3$"),
    (
        "equations {run} --format _",
        "text",
        "pdf",
        r"argument --format: invalid choice: 'pdf' \(choose from 'latex', 'text', 'markdown', "
        r"'json'\)$",
    ),
    ("analyze {pipeline} --starts _", "8", "0", r"argument --starts: must be >= 1, got 0$"),
    ("analyze {pipeline} --seed _", "2", "-2", r"argument --seed: must be >= 0, got -2$"),
    ("benchmark {pipeline} --horizon _", "5", "0", r"argument --horizon: must be >= 1, got 0$"),
    ("benchmark {pipeline} --horizon _", "5", "-5", r"argument --horizon: must be >= 1, got -5$"),
    (
        "benchmark {pipeline} --seeds _",
        "42",
        "-3",
        r"argument --seeds: seeds must be >= 0, got '-3'$",
    ),
    ("report {pipeline} _", "", "--bogus", r"unrecognized arguments: --bogus$"),
    (
        "baselines --markdown _",
        "{tmp}/table.md",
        "{missing}/table.md",
        r"argument --markdown: directory '\S*missing' does not exist$",
    ),
    (
        "baselines --markdown _",
        "{tmp}/table.md",
        "{dir}",
        r"argument --markdown: \S*empty is a directory; give a file name$",
    ),
    ("_", "baselines", "no-such-command", r"argument command: invalid choice: 'no-such-command'"),
]


@pytest.mark.parametrize(("template", "good", "bad", "message"), USER_ERRORS, ids=_ids(USER_ERRORS))
def test_a_user_error_is_one_line_and_status_2(template, good, bad, message, places, capsys):
    _parses(_argv(template, good, places), capsys)
    before = _snapshot(Path(places["tmp"]))
    code, err = _cli(_argv(template, bad, places), capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("symctl: error: "), err
    assert "Traceback" not in err
    assert re.search(message, lines[0]), lines[0]
    assert _snapshot(Path(places["tmp"])) == before  # the failed command wrote nothing


@pytest.mark.parametrize(
    ("template", "good", "bad", "message"), ARGPARSE_ERRORS, ids=_ids(ARGPARSE_ERRORS)
)
def test_a_bad_argument_is_an_argparse_error(template, good, bad, message, places, capsys):
    command = _parses(_argv(template, good, places), capsys)
    code, err = _cli(_argv(template, bad, places), capsys)
    assert code == 2 and "Traceback" not in err, err
    assert err.startswith("usage: symctl"), err
    last = err.strip().splitlines()[-1]
    assert re.match(rf"symctl( {command})?: error: {message}", last), last


def test_the_valid_config_file_loads(places):
    config = load_config(Path(places["tmp"]) / "good.toml")
    preset = PRESETS["burgers-fo-k5-paper"]
    assert config == replace(
        preset,
        name="good",
        n_collections=3,
        ppo=replace(preset.ppo, learning_rate=1e-3),
        surrogate=replace(preset.surrogate, threshold=0.5),
    )


# ---- config files and dicts ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "error", "message"),
    [
        ({"ppo": {"learning_rate": "fast"}}, ConfigError, r"^\[ppo\] learning_rate must be a fin"),
        ({"surrogate": {"lr": "fast"}}, ConfigError, r"^\[surrogate\] lr must be a finite num"),
        ({"surrogate": {"epochs": 2.5}}, ConfigError, r"\[surrogate\] epochs must be an integer"),
        ({"surrogate": {"epochs": 3.0}}, ConfigError, "epochs must be an integer, got 3.0"),
        ({"n_collections": True}, ConfigError, "n_collections must be an integer, got True"),
        ({"surrogate": {"warm_start": 1}}, ConfigError, "warm_start must be true or false"),
        ({"ppo": {"reward_scale": 1e-3}}, ConfigError, r"\[ppo\] reward_scale was retired"),
        ({"name": 3}, ConfigError, "name must be a string"),
        ({"ppo": {"learning_rate": -1e-3}}, ConfigError, r"\[ppo\] learning_rate must be > 0"),
        ({"ppo": {"learning_rate": math.nan}}, ConfigError, "learning_rate must be a finite"),
        ({"ppo": {"gamma": 1.5}}, ConfigError, "gamma must be <= 1"),
        ({"ppo": {"n_envs": 0}}, ConfigError, r"\[ppo\] n_envs must be >= 1"),
        ({"ppo": {"batch_size": 1}}, ConfigError, "batch_size must be >= 2"),
        ({"ppo": {"n_samples": 100, "n_envs": 16}}, ConfigError, "multiple of n_envs"),
        ({"surrogate": {"threshold": -0.1}}, ConfigError, "threshold must be >= 0"),
        ({"surrogate": {"sparsity": -1}}, ConfigError, "sparsity must be >= 0"),
        ({"warmup_low": 2.0, "warmup_high": 1.0}, ConfigError, "must not exceed warmup_high"),
        ({"warmup_steps": 30}, ConfigError, r"multiple of the episode length \(20"),
        ({"warmup_steps": 0}, ConfigError, "warmup_steps .0. must be a positive multiple"),
        ({"steps_per_collection": -20}, ConfigError, "steps_per_collection must be >= 1"),
        ({"ppo": {"learnin_rate": 1e-3}}, ConfigError, "in \\[ppo\\]; did you mean 'learning_ra"),
        ({"surrogate": {"threshhold": 0.1}}, ConfigError, "did you mean 'threshold'"),
        ({"horzion": 3}, ConfigError, r"in \[top level\]"),
        ({"ppo": 3}, ConfigError, r"\[ppo\] must be a table"),
        ({"env_overrides": [1, 2]}, ConfigError, "env_overrides must be a table"),
        ({"env_overrides": {"nuu": 0.1}}, ConfigError, "did you mean 'nu'"),
        ({"env_overrides": {"nu": "low"}}, ConfigError, "nu must be a finite number"),
        ({"env_overrides": {"episode_steps": 0}}, ConfigError, "episode_steps must be >= 1"),
        ({"env_overrides": {"controlgym_compat": True}}, ConfigError, "not a training setting"),
        ({"eval_case": "ns"}, ConfigError, "runs another system"),
        ({"preset": 5}, ConfigError, "preset must be a string"),
        ({"preset": "burgers-fo-k6"}, UnknownNameError, "did you mean 'burgers-fo-k5'"),
        ({"method": "dina"}, UnknownNameError, "did you mean 'dyna'"),
        ({"env": "burger-fo"}, UnknownNameError, "unknown env preset"),
        ({"surrogate": {"architecture": "x"}}, UnknownNameError, "surrogate architecture"),
        ({"surrogate": {"activation": "sigmod"}}, UnknownNameError, "did you mean 'sigmoid'"),
    ],
)
def test_a_bad_config_names_the_table_and_the_key(data, error, message):
    with pytest.raises(error, match=message):
        config_from_dict(data)


def test_integers_are_accepted_as_numbers_and_kept_as_floats():
    config = config_from_dict({"ppo": {"learning_rate": 1}, "surrogate": {"threshold": 0}})
    assert config.ppo.learning_rate == 1.0 and isinstance(config.ppo.learning_rate, float)
    assert isinstance(config.surrogate.threshold, float)
    assert config_from_dict(config_to_dict(config)) == config


def test_dataclasses_check_types_without_a_file():
    with pytest.raises(ConfigError, match=r"\[ppo\] n_epochs must be an integer"):
        PPOConfig(n_epochs=2.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"\[surrogate\] lr must be > 0"):
        replace(SurrogateConfig(), lr=0.0)
    with pytest.raises(ConfigError, match="ppo must be a table"):
        TrainConfig(ppo={"n_envs": 2})  # type: ignore[arg-type]


def test_a_toml_file_error_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("n_collections = = 3\n")
    with pytest.raises(ConfigError, match="broken.toml is not a valid TOML file"):
        load_config(path)
    path.write_bytes(b"\xff\xfe n = 1\n")
    with pytest.raises(ConfigError, match="not a valid TOML file"):
        load_config(path)
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "missing.toml")


def test_fast_keeps_collections_whole_episodes():
    ns = config_from_dict(
        {"env": "ns", "eval_case": "ns", "warmup_steps": 7, "steps_per_collection": 7}
        | {"env_overrides": {"episode_steps": 7}, "surrogate": {"architecture": "ns-lat8"}}
    )
    fast = ns.fast()
    assert fast.warmup_steps % 10 == 0 and fast.steps_per_collection % 10 == 0
    for config in PRESETS.values():
        assert config_from_dict(config_to_dict(config.fast())) == config.fast()


# the property: any dict of the TOML layout gives a valid config or a typed error. Besides
# the arbitrary dicts, each test draws dicts built to be valid, which must give their config,
# and valid dicts with one known thing broken, which must give its error.

_TOP = [f.name for f in fields(TrainConfig) if f.name not in ("ppo", "surrogate")]
_PPO = [f.name for f in fields(PPOConfig)]
_SURROGATE = [f.name for f in fields(SurrogateConfig)]
_TASK_ARGS = ["nu", "n_sensors", "episode_steps", "initial_condition", "sensor_noise_std", "n"]

_ANY_VALUE = st.one_of(
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from([*PRESETS, "burgers-fo", "burgers-po", "ns", "dyna", "model-free"]),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
    st.none(),
)
_NAMES = {  # the strings a field may hold, a typo among them
    "env": ["burgers-fo", "burgers-po", "ns", "burgers-fo-bell"],
    "eval_case": ["burgers-fo", "burgers-po", "ns", "burgers-po-bell"],
    "method": ["dyna", "model-free", "dina"],
    "architecture": ["burgers-fo", "burgers-po", "ns-lat8", "ns-lat9"],
    "activation": ["sigmoid", "tanh", "relu", "sigmod"],
    "init": ["random", "predictive"],
    "initial_condition": ["uniform", "bell", "sech"],
}


def _typed(name: str, kind: str) -> st.SearchStrategy:
    """Values of a field's type, mostly in range, so that valid configs are common."""
    if kind == "float":
        return st.one_of(
            st.sampled_from([1e-4, 3e-4, 0.1, 0.5, 0.95, 1.0]),
            st.floats(-0.5, 2.0),
            st.integers(0, 3),
        )
    if kind == "int":
        return st.one_of(st.sampled_from([1, 2, 4, 16, 20, 40, 64, 200]), st.integers(-2, 300))
    if kind == "bool":
        return st.booleans()
    if kind == "str":
        return st.sampled_from(_NAMES.get(name, ["custom", "x"]))
    return st.nothing()


def _typed_table(cls: type) -> st.SearchStrategy:
    options = {
        f.name: _typed(f.name, str(f.type)) for f in fields(cls) if f.type != "dict[str, Any]"
    }
    options = {k: v for k, v in options.items() if k not in ("ppo", "surrogate")}
    return st.fixed_dictionaries({}, optional=options)


_TYPED_CONFIGS = st.fixed_dictionaries(
    {},
    optional={
        "preset": st.sampled_from(sorted(PRESETS)),
        "ppo": _typed_table(PPOConfig),
        "surrogate": _typed_table(SurrogateConfig),
        "env_overrides": st.fixed_dictionaries(
            {},
            optional={"nu": _typed("nu", "float"), "episode_steps": st.sampled_from([5, 10, 20])},
        ),
    },
).flatmap(lambda nested: _typed_table(TrainConfig).map(lambda top: {**top, **nested}))


def _table(keys: list[str], values: st.SearchStrategy) -> st.SearchStrategy:
    typo = st.sampled_from(keys).map(lambda k: k[:-1] + "x")
    return st.dictionaries(st.one_of(st.sampled_from(keys), typo), values, max_size=4)


def _config_dicts(values: st.SearchStrategy) -> st.SearchStrategy:
    return st.fixed_dictionaries(
        {},
        optional={
            "preset": st.one_of(st.sampled_from(sorted(PRESETS)), values),
            "ppo": st.one_of(_table(_PPO, values), values),
            "surrogate": st.one_of(_table(_SURROGATE, values), values),
            "env_overrides": st.one_of(_table(_TASK_ARGS, values), values),
        },
    ).flatmap(lambda nested: _table(_TOP, values).map(lambda top: {**top, **nested}))


def _valid_config_dict(preset: str | None) -> st.SearchStrategy[dict[str, Any]]:
    """Dicts over ``preset`` (or the defaults) with values in range, built to be valid.

    What the checks tie to other settings keeps the preset's value or a multiple of it: the
    warm-up and collection lengths (whole episodes), the sample count (a multiple of the env
    count); the observer, the projection, the conserved mean and the initialisation are left
    alone, and so are the epochs of a preset that keeps its initialisation (``epochs = 0``).
    """
    base = PRESETS[preset] if preset is not None else TrainConfig()
    activations = set(ACTIVATIONS)
    if base.conserved_mean and base.surrogate.fit == "output-error":
        activations &= set(ZERO_AT_ZERO)  # the zero field stays at zero where act(0) = 0
    envs = st.integers(1, 16).flatmap(
        lambda n: st.integers(2, 32).map(lambda k: {"n_envs": n, "n_samples": n * k})
    )
    ppo = st.fixed_dictionaries(
        {},
        optional={
            "learning_rate": st.floats(1e-6, 1.0),
            "gamma": st.floats(0.5, 1.0),
            "gae_lambda": st.floats(0.0, 1.0),
            "clip_range": st.floats(0.01, 1.0),
            "max_grad_norm": st.one_of(st.floats(0.01, 10.0), st.integers(1, 10)),
            "n_epochs": st.integers(1, 50),
            "batch_size": st.integers(2, 512),
            "hidden": st.integers(1, 256),
            "log_std_init": st.floats(-3.0, 1.0),
        },
    )
    weights = ("reconstruction", "sparsity", "consistency", "multistep")
    surrogate = st.fixed_dictionaries(
        {},
        optional={
            "activation": st.sampled_from(sorted(activations)),
            **{name: st.floats(0.0, 10.0) for name in weights},
            "threshold": st.one_of(st.floats(0.0, 2.0), st.just(0)),
            "lr": st.floats(1e-6, 1.0),
            "batch_size": st.integers(1, 512),
            "horizon": st.integers(1, 20),
            "threshold_rounds": st.integers(1, 5),
            "buffer_capacity": st.integers(0, 10_000),
            **({"epochs": st.integers(1, 200)} if base.surrogate.epochs else {}),
        },
    )
    top = st.fixed_dictionaries(
        {},
        optional={
            "name": st.text(max_size=8),
            "n_collections": st.integers(1, 50),
            "baseline_updates": st.integers(1, 100),
            "eval_every": st.integers(1, 10),
            "ppo_updates_per_collection": st.integers(0, 10),
            "warmup_steps": st.integers(1, 3).map(lambda k: k * base.warmup_steps),
            "steps_per_collection": st.integers(1, 3).map(lambda k: k * base.steps_per_collection),
        },
    )
    bounds = st.lists(st.floats(-5.0, 5.0), min_size=2, max_size=2).map(sorted)
    head = {} if preset is None else {"preset": preset}
    return st.tuples(
        top,
        st.one_of(st.just({}), bounds.map(lambda b: {"warmup_low": b[0], "warmup_high": b[1]})),
        st.tuples(ppo, st.one_of(st.just({}), envs)).map(lambda t: t[0] | t[1]),
        surrogate,
    ).map(
        lambda t: (
            head
            | t[0]
            | t[1]
            | ({"ppo": t[2]} if t[2] else {})
            | ({"surrogate": t[3]} if t[3] else {})
        )
    )


_VALID_CONFIGS = st.sampled_from([None, *sorted(PRESETS)]).flatmap(
    functools.cache(_valid_config_dict)
)

# (table or None for the top level, key, value, error, message): one thing broken
_RANGE_BREAKS = [
    ("ppo", "learning_rate", -1e-3, ConfigError, r"^\[ppo\] learning_rate must be > 0\.0, got -0"),
    ("ppo", "gamma", 1.5, ConfigError, r"^\[ppo\] gamma must be <= 1\.0, got 1\.5$"),
    ("ppo", "n_envs", 0, ConfigError, r"^\[ppo\] n_envs must be >= 1, got 0$"),
    ("ppo", "batch_size", 1, ConfigError, r"^\[ppo\] batch_size must be >= 2, got 1$"),
    ("surrogate", "threshold", -0.1, ConfigError, r"^\[surrogate\] threshold must be >= 0\.0, "),
    ("surrogate", "horizon", 0, ConfigError, r"^\[surrogate\] horizon must be >= 1, got 0$"),
    (None, "eval_every", 0, ConfigError, r"^eval_every must be >= 1, got 0$"),
    (None, "steps_per_collection", 0, ConfigError, r"^steps_per_collection must be >= 1, got 0"),
    (None, "warmup_low", 1e9, ConfigError, r"^warmup_low \(1000000000\.0\) must not exceed "),
]
_BREAKS = [
    *_RANGE_BREAKS,
    ("ppo", "learning_rate", "fast", ConfigError, r"^\[ppo\] learning_rate must be a finite num"),
    ("ppo", "hidden", 2.5, ConfigError, r"^\[ppo\] hidden must be an integer, got 2\.5$"),
    ("ppo", "observer", 1, ConfigError, r"^\[ppo\] observer must be true or false, got 1$"),
    ("ppo", "learnin_rate", 1e-3, ConfigError, r"in \[ppo\]; did you mean 'learning_rate'\?$"),
    ("surrogate", "lr", math.nan, ConfigError, r"^\[surrogate\] lr must be a finite number, got"),
    ("surrogate", "epochs", 3.0, ConfigError, r"^\[surrogate\] epochs must be an integer, got 3"),
    ("surrogate", "activation", "sigmod", UnknownNameError, "did you mean 'sigmoid'"),
    (None, "n_collections", True, ConfigError, r"^n_collections must be an integer, got True$"),
    (None, "name", 3, ConfigError, r"^name must be a string, got 3$"),
    (None, "method", "dina", UnknownNameError, "did you mean 'dyna'"),
    (None, "horzion", 3, ConfigError, r"^unknown key 'horzion' in \[top level\]"),
    (None, "preset", 5, ConfigError, r"^preset must be a string, got 5$"),
    (None, "preset", "burgers-fo-k6", UnknownNameError, "did you mean 'burgers-fo-k5'"),
    (None, "ppo", 3, ConfigError, r"^\[ppo\] must be a table of keys, got 3$"),
    (None, "env_overrides", [1, 2], ConfigError, r"^env_overrides must be a table, got \[1, 2\]"),
    ("env_overrides", "nuu", 0.1, ConfigError, r"^unknown key 'nuu' in \[env_overrides\] of env"),
]


def _broken(valid: dict[str, Any], fault: tuple) -> tuple[str, dict[str, Any], tuple]:
    """The valid dict with the fault's one change; the expectation keeps the valid dict."""
    table, key, value, error, message = fault
    data = dict(valid)
    if table is None:
        data[key] = value
    else:
        data[table] = {**data.get(table, {}), key: value}
    return ("broken", data, (error, message, valid))


def _labelled(label: str, strategy: st.SearchStrategy) -> st.SearchStrategy:
    return strategy.map(lambda data: (label, data, None))


def _config_cases(anything: st.SearchStrategy, faults: list[tuple]) -> st.SearchStrategy:
    """A third each: ``anything`` (a config or a typed error), valid dicts, broken ones."""
    broken = st.tuples(_VALID_CONFIGS, st.sampled_from(faults)).map(lambda t: _broken(*t))
    return st.one_of(_labelled("any", anything), _labelled("valid", _VALID_CONFIGS), broken)


def _check_config(config: TrainConfig) -> None:
    """What every config must satisfy: its types, the round trip, the cut budget."""
    for table in (config, config.ppo, config.surrogate):
        for f in fields(table):
            value = getattr(table, f.name)
            if f.type == "float":
                assert isinstance(value, float) and math.isfinite(value)
            if f.type == "int":
                assert isinstance(value, int) and not isinstance(value, bool)
    assert config_from_dict(config_to_dict(config)) == config  # the run directory's round trip
    assert config.fast().real_step_budget <= config.real_step_budget or config.method != "dyna"


def _check_config_or_typed_error(data: dict) -> TrainConfig | None:
    try:
        config = config_from_dict(data)
    except (ConfigError, UnknownNameError) as err:
        assert str(err) and "\n" not in str(err)  # one line for the CLI
        return None
    _check_config(config)
    return config


def _check_config_case(label: str, data: dict, expected: tuple | None) -> None:
    """The valid dicts give their config, the broken ones their error, any other either."""
    if label == "any":
        _check_config_or_typed_error(data)
    elif label == "broken":
        error, message, valid = expected
        config_from_dict(valid)  # accepted before the one change
        with pytest.raises(error, match=message) as raised:
            config_from_dict(data)
        assert type(raised.value) is error and "\n" not in str(raised.value)
    else:
        config = config_from_dict(data)  # a valid dict is accepted
        _check_config(config)
        base = PRESETS.get(data.get("preset"), TrainConfig())
        assert config.name == data.get("name", base.name)
        tables = {"ppo": config.ppo, "surrogate": config.surrogate}
        for key, value in data.items():
            if key in tables:
                for name, setting in value.items():
                    assert getattr(tables[key], name) == setting, (key, name)
            elif key != "preset":
                assert getattr(config, key) == value, key


_A_VALID_DICT = {"preset": "ns-k5-lat4-paper", "ppo": {"n_envs": 2, "n_samples": 6}, "name": "x"}


@settings(max_examples=400, deadline=None)
@given(case=_config_cases(_config_dicts(_ANY_VALUE), _BREAKS))
@example(case=("valid", _A_VALID_DICT, None))
def test_any_config_dict_gives_a_config_or_a_typed_error(case):
    _check_config_case(*case)


_TYPE_ERROR = r"must be (a finite number|an integer|true or false|a string|a table)"


@settings(max_examples=300, deadline=None)
@given(case=_config_cases(_TYPED_CONFIGS, _RANGE_BREAKS))
@example(case=("valid", _A_VALID_DICT, None))
def test_well_typed_config_dicts_give_a_config_or_a_range_error(case):
    label, data, _ = case
    if label == "any":  # well typed: the error, if any, is about a range or a name
        try:
            config_from_dict(data)
        except (ConfigError, UnknownNameError) as err:
            assert not re.search(_TYPE_ERROR, str(err)), err
    _check_config_case(*case)


# ---- env actions and initial states ----------------------------------------------------------
#
# Each property draws a labelled case (label, value, message): a valid value, which must be
# accepted and give the valid result, or a value broken in one way, whose error must say so.

_FLOATS = st.floats(allow_nan=True, allow_infinity=True)
_FINITE = st.floats(allow_nan=False, allow_infinity=False)
_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
_HUGE = st.sampled_from([1e300, -1e300, 1e30, -1e30, 1e10, -1e10, 11.0, -11.0, 6.0, -2.0])
_NOT_NUMBERS = st.sampled_from(["", "x", "1,2", "one"])  # numpy reads "1" and "nan" as numbers
_RAGGED = st.tuples(
    st.lists(_FLOATS, min_size=1, max_size=2), st.lists(_FLOATS, min_size=3, max_size=4)
).map(list)


def _shape(shape: tuple[int, ...]) -> str:
    return re.escape(str(shape))


def _one_set(
    values: st.SearchStrategy, to: st.SearchStrategy, last: tuple[int, ...] | None = None
) -> st.SearchStrategy:
    """Non-empty arrays from ``values`` with one entry set to a value from ``to``, and where;
    with ``last``, an entry whose index on the last axis is one of ``last``."""

    def put(drawn: tuple[Any, int, int, float]) -> tuple[np.ndarray, tuple[int, ...]]:
        values_, i, j, value = drawn
        array = np.array(values_, dtype=np.float64)
        where = [int(w) for w in np.unravel_index(i % array.size, array.shape)]
        if last is not None:
            where[-1] = last[j % len(last)]
        array[tuple(where)] = value
        return array, tuple(where)

    return st.tuples(values, st.integers(0, 10**6), st.integers(0, 2), to).map(put)


def _actions(n: int) -> st.SearchStrategy:
    """Labelled actions of ``n`` actuators: valid (finite, of any size: a huge one is clipped)
    and broken: the shape, a non-finite entry, not numbers, complex numbers."""
    shape, size = (n,), rf"\({n},\)"
    finite = st.one_of(_HUGE, st.floats(-12.0, 12.0), _FINITE)
    valid = st.one_of(
        arrays(np.float64, shape, elements=finite),
        arrays(np.float64, shape, elements=st.one_of(_HUGE, st.floats(-1e308, 1e308))),
        st.lists(finite, min_size=n, max_size=n),
    )
    other_shape = st.one_of(
        arrays(
            np.float64,
            array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9).filter(
                lambda s: s != shape
            ),
            elements=finite,
        ),
        st.integers(-10, 10),
        st.none(),  # numpy reads None as a NaN of shape ()
    )
    not_numeric = st.one_of(
        _NOT_NUMBERS,
        _RAGGED,
        st.integers(10**309, 10**400),  # beyond the floats
        st.lists(finite, min_size=n - 1, max_size=n - 1).flatmap(
            lambda a: _NOT_NUMBERS.map(lambda x: [*a, x])
        ),
    )
    return st.one_of(
        valid.map(lambda a: ("valid", a, None)),
        valid.map(lambda a: ("valid", a, None)),
        other_shape.map(
            lambda a: ("shape", a, rf"^action must have shape {size}, got {_shape(np.shape(a))}$")
        ),
        _one_set(arrays(np.float64, shape, elements=finite), _NON_FINITE).map(
            lambda t: (
                "non-finite",
                t[0],
                rf"^action must be finite \(shape {size}\); non-finite entries at "
                rf"\[\[{t[1][0]}\]\]$",
            )
        ),
        not_numeric.map(lambda a: ("numeric", a, rf"^action must be numeric with shape {size}: ")),
        arrays(np.complex128, shape).map(
            lambda a: (
                "complex",
                a,
                rf"^action must be real with shape {size}, got complex values$",
            )
        ),
    )


@functools.cache
def _env(preset: str) -> PDEEnv:
    return make_env(preset, sensor_noise_std=0.0) if preset != "ns" else make_env(preset)


def _check_step(preset: str, case: tuple[str, Any, str | None]) -> None:
    label, action, message = case
    env = _env(preset)
    env.reset(seed=0)
    if label != "valid":  # the message says the shape and what is wrong
        with pytest.raises(ActionError, match=message):
            env.step(action)
        return
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    assert np.all(np.isfinite(info["state"]))
    clipped = np.clip(np.asarray(action, np.float64), env.task.action_low, env.task.action_high)
    env.reset(seed=0)
    obs_c, reward_c, *_ = env.step(clipped)
    np.testing.assert_array_equal(obs, obs_c)  # a huge action acts as the clipped one
    assert reward == reward_c or terminated


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_actions(8))
@example(case=("valid", np.full(8, 1e300), None))
def test_burgers_actions_give_a_valid_step_or_an_action_error(case):
    _check_step("burgers-fo", case)


@settings(max_examples=25, deadline=None)
@given(case=_actions(1))
@example(case=("valid", [-1e300], None))
def test_navier_stokes_actions_give_a_valid_step_or_an_action_error(case):
    _check_step("ns", case)


def _check_initial_state(preset: str, case: tuple[str, Any, Any], steps: int) -> None:
    """A valid state starts the episode (and the steps from it are finite or a divergence);
    a broken one raises its error."""
    label, state, expected = case
    env = _env(preset)
    if label != "valid":
        with pytest.raises(InitialStateError, match=expected) as raised:
            env.reset(seed=0, options={"initial_state": state})
        assert "\n" not in str(raised.value)
        return
    obs, info = env.reset(seed=0, options={"initial_state": state})
    x0 = info["state"]
    np.testing.assert_array_equal(x0, expected)  # the episode starts from the state given
    assert np.all(np.isfinite(x0)) and not env.task.diverged(x0[None])[0]
    assert np.all(np.isfinite(obs))
    zero = np.zeros(env.task.n_actions)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(zero)
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert np.all(np.isfinite(info["state"]))
        if terminated or truncated:
            assert terminated == info["diverged"]
            break


def _states(
    shape: tuple[int, ...],
    bound: float,
    fields_: st.SearchStrategy,
    others: list[tuple],
    bounded: tuple[int, ...] | None = None,
) -> st.SearchStrategy:
    """Labelled initial states of ``shape``: valid ones from ``fields_`` (within ``bound``),
    and broken: one entry beyond the bound (one of the components ``bounded`` of the last
    axis, if given) or not finite. ``others`` are more (strategy, label, message) cases."""
    beyond = st.one_of(
        st.floats(bound, 1e300, exclude_min=True), st.floats(-1e300, -bound, exclude_max=True)
    )
    at = re.escape(f"{bound:g}")
    return st.one_of(
        fields_.map(lambda x: ("valid", x, x)),
        fields_.map(lambda x: ("valid", x, x)),
        _one_set(fields_, beyond, bounded).map(
            lambda t: ("beyond", t[0], rf"^initial_state is beyond the divergence bound {at} ")
        ),
        _one_set(fields_, _NON_FINITE).map(
            lambda t: ("non-finite", t[0], r"^initial_state must be finite$")
        ),
        *(
            strategy.map(lambda x, lab=label, m=message: (lab, x, m))
            for strategy, label, message in others
        ),
    )


def _other_shapes(
    shape: tuple[int, ...], min_dims: int, max_dims: int, max_side: int, exclude=()
) -> st.SearchStrategy:
    """Finite arrays of any shape but ``shape`` (and those in ``exclude``)."""
    return arrays(
        np.float64,
        array_shapes(min_dims=min_dims, max_dims=max_dims, max_side=max_side).filter(
            lambda s: s != shape and s not in exclude
        ),
        elements=st.floats(-1.0, 1.0),
    )


def _shape_message(shape: tuple[int, ...]) -> Callable[[Any], str]:
    return lambda x: rf"^initial_state must have shape {_shape(shape)}, got {_shape(np.shape(x))}$"


_BURGERS_FIELDS = st.one_of(
    arrays(np.float64, (256,), elements=st.floats(-3.0, 3.0)),
    arrays(np.float64, (256,), elements=st.floats(-1e4, 1e4)),
    arrays(np.float64, (256,), elements=st.floats(-1e4, 1e4), fill=st.just(9e3)),
)
_BURGERS_NOT_NUMERIC = r"^initial_state must be numeric with shape \(256,\): "
_BURGERS_STATES = _states(
    (256,),
    1e4,
    _BURGERS_FIELDS,
    [
        (_other_shapes((256,), 0, 2, 300), "shape", None),
        (st.lists(st.floats(-1.0, 1.0), max_size=5), "shape", None),
        (st.one_of(_NOT_NUMBERS, _RAGGED), "numeric", _BURGERS_NOT_NUMERIC),
        (arrays(np.complex128, (256,)), "complex", r"^initial_state must be real with shape"),
    ],
)


def _with_shape_message(shape: tuple[int, ...], states: st.SearchStrategy) -> st.SearchStrategy:
    """``states`` with the message of a shape case made from the value drawn."""
    message = _shape_message(shape)
    return states.map(lambda c: (c[0], c[1], message(c[1])) if c[2] is None else c)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=_with_shape_message((256,), _BURGERS_STATES))
@example(case=("valid", np.full(256, 1e4), np.full(256, 1e4)))
def test_burgers_initial_states_reset_or_raise_initial_state_error(case):
    _check_initial_state("burgers-fo", case, steps=3)


_NS_FIELD = (21, 21, 3)
_NS_VELOCITY = (0, 1)  # the bound is the velocity's (u, v): the pressure p has none
_NS_CONSTANTS = st.one_of(
    st.tuples(st.floats(-100.0, 100.0), st.floats(-100.0, 100.0), st.floats(-1e4, 1e4)).map(list),
    arrays(np.float64, (3,), elements=st.floats(-100.0, 100.0)),
)
_NS_STATES = st.one_of(
    # three constants (u, v, p) fill the field
    _states((3,), 100.0, _NS_CONSTANTS, [], _NS_VELOCITY).map(
        lambda c: (c[0], c[1], np.broadcast_to(c[1], _NS_FIELD)) if c[0] == "valid" else c
    ),
    _states(
        _NS_FIELD,
        100.0,
        arrays(np.float64, _NS_FIELD, elements=st.floats(-100.0, 100.0), fill=st.floats(-99, 99)),
        [
            (_other_shapes(_NS_FIELD, 0, 3, 22, exclude=[(3,)]), "shape", None),
            (
                st.lists(_NOT_NUMBERS, min_size=3, max_size=3),
                "numeric",
                r"numeric with shape \(3,\)",
            ),
            (_NOT_NUMBERS, "numeric", r"^initial_state must be numeric with shape \(21, 21, 3\)"),
        ],
        _NS_VELOCITY,
    ),
)


@settings(max_examples=25, deadline=None)
@given(case=_with_shape_message(_NS_FIELD, _NS_STATES))
@example(case=("valid", [100.0, -100.0, 0.0], np.broadcast_to([100.0, -100.0, 0.0], _NS_FIELD)))
def test_navier_stokes_initial_states_reset_or_raise_initial_state_error(case):
    _check_initial_state("ns", case, steps=2)


def test_initial_states_beyond_the_bound_are_rejected():
    with pytest.raises(InitialStateError, match="beyond the divergence bound 10000"):
        _env("burgers-fo").reset(options={"initial_state": np.full(256, 2e4)})
    with pytest.raises(InitialStateError, match="beyond the divergence bound 100"):
        _env("ns").reset(options={"initial_state": [150.0, 0.0, 0.0]})
    with pytest.raises(InitialStateError, match="numeric"):
        _env("ns").reset(options={"initial_state": ["a", "b", "c"]})


_VECTOR_STATES = st.one_of(  # (label, states, the members' states): 3 members
    arrays(np.float64, (3, 256), elements=st.floats(-3, 3), fill=st.just(0.0)).map(
        lambda x: ("valid", x, x)
    ),
    arrays(np.float64, (256,), elements=st.floats(-3, 3)).map(
        lambda x: ("valid", x, np.broadcast_to(x, (3, 256)))
    ),
    arrays(np.float64, (2, 256), elements=_FLOATS).map(lambda x: ("members", x, None)),
    st.floats(allow_nan=True).map(lambda x: ("scalar", x, None)),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(lambda x: ("scalars", x, None)),
)


@settings(max_examples=20, deadline=None)
@given(
    case=_VECTOR_STATES,
    action=_actions(8)
    .map(lambda case: case[1])
    .filter(lambda a: getattr(a, "shape", None) != (3, 8)),
)
def test_vector_env_initial_states_and_actions(case, action):
    label, states, expected = case
    venv = _vector_env()
    if label == "valid":
        obs, infos = venv.reset(seed=0, options={"initial_state": states})
        np.testing.assert_array_equal(infos["state"], expected)
    else:  # every member (or the one state for all) needs shape (256,)
        with pytest.raises(InitialStateError, match=r"must have shape \(256,\), got "):
            venv.reset(seed=0, options={"initial_state": states})
        obs, _ = venv.reset(seed=0)
    assert np.all(np.isfinite(obs))
    with pytest.raises(ActionError, match=r"\(3, 8\)"):
        venv.step(action)
    obs, reward, *_ = venv.step(np.full((3, 8), 1e300))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))


@functools.cache
def _vector_env() -> VectorPDEEnv:
    return VectorPDEEnv(make_task("burgers-fo", sensor_noise_std=0.0)[0], 3)


def test_sb3_vecenv_checks_actions_before_stepping():
    venv = PDEVecEnv(make_task("burgers-po")[0], 2)
    venv.reset()
    for bad in (np.zeros(8), np.zeros((2, 7)), np.full((2, 8), np.nan), "x"):
        with pytest.raises(ActionError, match=r"\(2, 8\)"):
            venv.step(bad)
    obs, rewards, dones, infos = venv.step(np.full((2, 8), -1e200))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))


# ---- controllers -----------------------------------------------------------------------------

_TASK = make_task("burgers-po")[0]
_CONTROLLERS = {  # name: (controller, n_obs (None: any width), n_u, the action if constant)
    "p": (ProportionalController.for_task(_TASK), 48, 8, None),
    "zero": (ZeroController(8), None, 8, 0.0),
    "constant": (ConstantController([2.0]), None, 1, 2.0),
    "open-loop": (OpenLoopController(lambda t: 3.0 - 5.0 * t, 1e-3), None, 1, 3.0),  # t = 0
}


def _observations(name: str) -> st.SearchStrategy:
    """Labelled observations for controller ``name``: valid ones (one or a batch, of its
    width, finite), and broken: the dimensions, the width, a non-finite entry, not numbers."""
    n_obs = _CONTROLLERS[name][1]
    width = "n_obs" if n_obs is None else str(n_obs)
    expected = rf"\({width},\) or \(B, {width}\)"
    widths = st.just(n_obs) if n_obs is not None else st.integers(1, 50)
    shapes = st.tuples(st.sampled_from([(), (1,), (3,)]), widths).map(lambda t: (*t[0], t[1]))
    valid = st.one_of(
        arrays(np.float64, shapes, elements=st.floats(-1e300, 1e300)),
        arrays(np.float64, shapes, elements=st.floats(-10.0, 10.0)),
    )
    other_shapes = array_shapes(min_dims=0, max_dims=3, max_side=50).filter(
        lambda s: len(s) in (0, 3) or (n_obs is not None and s[-1] != n_obs)
    )
    return st.one_of(
        valid.map(lambda a: ("valid", a, None)),
        valid.map(lambda a: ("valid", a, None)),
        arrays(np.float64, other_shapes, elements=st.floats(-1.0, 1.0)).map(
            lambda a: (
                "shape",
                a,
                rf"^observation must have shape {expected}, got {_shape(a.shape)}$",
            )
        ),
        _one_set(valid, _NON_FINITE).map(
            lambda t: (
                "non-finite",
                t[0],
                rf"^observation is not finite: rows \[{t[1][0] if t[0].ndim == 2 else 0}\] of ",
            )
        ),
        _NOT_NUMBERS.map(
            lambda a: ("numeric", a, rf"^observation must be numeric with shape {expected}: ")
        ),
        arrays(np.complex128, shapes).map(
            lambda a: ("complex", a, rf"^observation must be real with shape {expected}$")
        ),
    )


_CONTROLLER_CASES = st.sampled_from(sorted(_CONTROLLERS)).flatmap(
    lambda name: _observations(name).map(lambda case: (name, *case))
)


@settings(max_examples=60, deadline=None)
@given(case=_CONTROLLER_CASES)
@example(case=("p", "valid", np.full((2, 48), 1e300), None))
def test_controllers_act_on_finite_observations_or_raise_observation_error(case):
    name, label, observation, message = case
    controller, n_obs, n_u, constant = _CONTROLLERS[name]
    if label != "valid":
        with pytest.raises(ObservationError, match=message):
            controller.predict(observation)
        return
    action, _ = controller.predict(observation)
    obs = np.asarray(observation, np.float64)
    assert action.shape == ((n_u,) if obs.ndim == 1 else (len(obs), n_u))
    assert np.all(np.isfinite(action))
    if constant is not None:
        np.testing.assert_array_equal(action, np.full(action.shape, constant))


def test_controller_settings_are_checked():
    with pytest.raises(ValueError, match="gain must be a finite number"):
        ProportionalController.for_task(_TASK, gain=math.inf)
    with pytest.raises(ValueError, match="finite vector"):
        ConstantController([np.nan])
    with pytest.raises(ValueError, match="n_actions must be >= 1"):
        ZeroController(0)
    with pytest.raises(TypeError, match="n_actions must be an integer"):
        ZeroController(2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="episode_start must have 2 entries"):
        OpenLoopController(lambda t: t, 0.1).predict(np.zeros((2, 3)), episode_start=[True])
