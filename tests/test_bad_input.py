"""Bad input everywhere a user can reach it: the command line, config files and dicts, env
actions and initial states, controllers. Each gets a typed error with a one-line message."""

from __future__ import annotations

import functools
import math
import re
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from symctl.cli import main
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

# ---- the command line ------------------------------------------------------------------------


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit status and stderr of ``symctl argv`` (argparse's errors exit through SystemExit)."""
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return int(code), capsys.readouterr().err


def _fill(argv: list[str], places: dict[str, str]) -> list[str]:
    return [arg.format(**places) for arg in argv]


@pytest.fixture
def places(tmp_path: Path) -> dict[str, str]:
    """``{file}``: an existing file; ``{dir}``: an empty directory; ``{missing}``: nothing."""
    (tmp_path / "a-file").write_text("not a run\n")
    (tmp_path / "empty").mkdir()
    return {
        "file": str(tmp_path / "a-file"),
        "dir": str(tmp_path / "empty"),
        "missing": str(tmp_path / "missing"),
        "tmp": str(tmp_path),
    }


USER_ERRORS = [  # (argv, part of the message): main prints one line and returns 2
    (["evaluate", "--policy", "{missing}"], "missing"),
    (["evaluate", "--policy", "{file}"], "a-file"),
    (["evaluate", "--policy", "{dir}"], "empty"),
    (["evaluate", "--controller", "zero"], "--controller needs --env"),
    (["evaluate", "--env", "ns", "--controller", "p"], "unknown baseline"),
    (["evaluate", "--env", "ns"], "one of --controller"),
    (["train", "no-such-preset", "--out", "{missing}"], "did you mean|unknown training preset"),
    (["train", "{missing}.toml", "--out", "{dir}"], "No such file"),
    (["train", "{tmp}/bad.toml", "--out", "{dir}"], "not a valid TOML file"),
    (["train", "{tmp}/typed.toml", "--out", "{dir}"], r"\[ppo\] learning_rate must be a finite"),
    (["train", "{tmp}/typo.toml", "--out", "{dir}"], "did you mean 'n_collections'"),
    (["train", "{tmp}/range.toml", "--out", "{dir}"], r"\[surrogate\] threshold must be >= 0"),
    (["run", "{tmp}/typed.toml", "--out", "{dir}"], r"\[ppo\] learning_rate"),
    (["equations", "{missing}"], "missing"),
    (["equations", "{file}"], "a-file"),
    (["analyze", "{dir}"], "empty"),
    (["benchmark", "{missing}"], "missing"),
    (["report", "{file}"], "a-file"),
]

ARGPARSE_ERRORS = [  # (argv, part of the message): argparse exits with 2
    ["evaluate", "--env", "burgers-fo", "--controller", "zero", "--seeds", "-1"],
    ["evaluate", "--env", "burgers-fo", "--controller", "zero", "--seeds", "1,x"],
    ["evaluate", "--env", "burgers-fo", "--controller", "p", "--gain", "nan"],
    ["evaluate", "--env", "burgers-fo", "--controller", "zero", "--json", "{missing}/x.json"],
    ["evaluate", "--env", "burgers-fo", "--controller", "zero", "--json", "{dir}"],
    ["evaluate", "--env", "nope", "--controller", "zero"],
    ["evaluate", "--env", "burgers-fo", "--controller", "lqr"],
    ["train", "burgers-fo-k5", "--out", "{file}"],
    ["train", "burgers-fo-k5", "--out", "{dir}", "--seed", "-1"],
    ["train", "burgers-fo-k5", "--out", "{dir}", "--seed", "1.5"],
    ["train", "burgers-fo-k5"],
    ["run", "burgers-fo-k5", "--out", "{file}"],
    ["run", "burgers-fo-k5", "--out", "{dir}", "--threshold", "-0.1"],
    ["equations", "{dir}", "--threshold", "-1"],
    ["equations", "{dir}", "--threshold", "inf"],
    ["equations", "{dir}", "--precision", "-3"],
    ["equations", "{dir}", "--format", "pdf"],
    ["analyze", "{dir}", "--starts", "0"],
    ["analyze", "{dir}", "--seed", "-2"],
    ["benchmark", "{dir}", "--horizon", "0"],
    ["benchmark", "{dir}", "--horizon", "-5"],
    ["benchmark", "{dir}", "--seeds", "-3"],
    ["baselines", "--markdown", "{missing}/table.md"],
    ["baselines", "--markdown", "{dir}"],
    ["no-such-command"],
]


@pytest.fixture
def config_files(places: dict[str, str]) -> None:
    tmp = Path(places["tmp"])
    (tmp / "bad.toml").write_text('preset = "burgers-fo-k5"\n[ppo\n')
    (tmp / "typed.toml").write_text('preset = "burgers-fo-k5"\n[ppo]\nlearning_rate = "fast"\n')
    (tmp / "typo.toml").write_text("n_colections = 3\n")
    (tmp / "range.toml").write_text("[surrogate]\nthreshold = -0.5\n")


@pytest.mark.parametrize(("argv", "message"), USER_ERRORS)
def test_a_user_error_is_one_line_and_status_2(argv, message, places, config_files, capsys):
    code, err = _cli(_fill(argv, places), capsys)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("symctl: error: "), err
    assert "Traceback" not in err
    assert re.search(message, lines[0]), lines[0]


@pytest.mark.parametrize("argv", ARGPARSE_ERRORS)
def test_a_bad_argument_is_an_argparse_error(argv, places, capsys):
    code, err = _cli(_fill(argv, places), capsys)
    assert code == 2
    assert "error: " in err.strip().splitlines()[-1] and "Traceback" not in err


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Dyna run at the cut budget (train only: no equations, analysis or benchmark)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", "burgers-po-k5", "--out", str(out), "--fast"]) == 0
    return out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["benchmark", "{run}", "--controllers", "zero,nope"],
            "unknown controller 'nope'|symctl equations",
        ),
        (["benchmark", "{run}", "--controllers", "nmpc"], "symctl equations"),
        (["analyze", "{run}"], "symctl equations"),
        (["report", "{run}"], "symctl equations|symctl analyze|symctl benchmark"),
        (["evaluate", "--policy", "{run}", "--env", "ns"], "runs another system"),
        (["evaluate", "--policy", "{run}", "--env", "burgers-fo"], "runs another system"),
        (["train", "burgers-po-k5", "--out", "{run}", "--fast"], "not empty"),
    ],
)
def test_a_run_directory_used_wrongly_is_a_one_line_error(argv, message, run_dir, capsys):
    capsys.readouterr()
    code, err = _cli(_fill(argv, {"run": str(run_dir)}), capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("symctl: error: "), err
    assert re.search(message, lines[0]), lines[0]


# ---- config files and dicts ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data", "error", "message"),
    [
        ({"ppo": {"learning_rate": "fast"}}, ConfigError, r"^\[ppo\] learning_rate must be a fin"),
        ({"surrogate": {"lr": "fast"}}, ConfigError, r"^\[surrogate\] lr must be a finite num"),
        ({"surrogate": {"epochs": 2.5}}, ConfigError, r"\[surrogate\] epochs must be an integer"),
        ({"surrogate": {"epochs": 3.0}}, ConfigError, "epochs must be an integer, got 3.0"),
        ({"n_collections": True}, ConfigError, "n_collections must be an integer, got True"),
        ({"surrogate": {"renormalise": 1}}, ConfigError, "renormalise must be true or false"),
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


# the property: any dict of the TOML layout gives a valid config or a typed error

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


def _check_config_or_typed_error(data: dict) -> TrainConfig | None:
    try:
        config = config_from_dict(data)
    except (ConfigError, UnknownNameError) as err:
        assert str(err) and "\n" not in str(err)  # one line for the CLI
        return None
    for table in (config, config.ppo, config.surrogate):
        for f in fields(table):
            value = getattr(table, f.name)
            if f.type == "float":
                assert isinstance(value, float) and math.isfinite(value)
            if f.type == "int":
                assert isinstance(value, int) and not isinstance(value, bool)
    assert config_from_dict(config_to_dict(config)) == config  # the run directory's round trip
    assert config.fast().real_step_budget <= config.real_step_budget or config.method != "dyna"
    return config


@settings(max_examples=400, deadline=None)
@given(data=_config_dicts(_ANY_VALUE))
def test_any_config_dict_gives_a_config_or_a_typed_error(data):
    _check_config_or_typed_error(data)


@settings(max_examples=300, deadline=None)
@given(data=_TYPED_CONFIGS)
def test_well_typed_config_dicts_give_a_config_or_a_range_error(data):
    _check_config_or_typed_error(data)


# ---- env actions and initial states ----------------------------------------------------------

_FLOATS = st.floats(allow_nan=True, allow_infinity=True)
_HUGE = st.sampled_from([1e300, -1e300, 1e30, -1e30, 1e10, -1e10, 11.0, -11.0, 6.0, -2.0])


def _actions(n: int) -> st.SearchStrategy:
    """Anything a caller might pass as an action of ``n`` actuators."""
    right = arrays(np.float64, (n,), elements=_FLOATS)
    huge = arrays(np.float64, (n,), elements=st.one_of(_HUGE, st.floats(-1e308, 1e308)))
    any_shape = arrays(
        np.float64, array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=9), elements=_FLOATS
    )
    others = st.one_of(
        st.text(max_size=4),
        st.none(),
        st.integers(-(10**400), 10**400),
        st.lists(st.one_of(st.floats(), st.text(max_size=2)), min_size=n, max_size=n),
        st.lists(st.lists(st.floats(), max_size=3), min_size=1, max_size=3),  # ragged
        arrays(np.complex128, (n,)),
    )
    return st.one_of(right, huge, huge, any_shape, others)


@functools.cache
def _env(preset: str) -> PDEEnv:
    return make_env(preset, sensor_noise_std=0.0) if preset != "ns" else make_env(preset)


def _check_step(preset: str, action: object) -> None:
    env = _env(preset)
    env.reset(seed=0)
    try:
        obs, reward, terminated, truncated, info = env.step(action)
    except ActionError as err:
        assert f"({env.task.n_actions},)" in str(err), err  # the message says the shape
        return
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    assert np.all(np.isfinite(info["state"]))
    clipped = np.clip(np.asarray(action, np.float64), env.task.action_low, env.task.action_high)
    env.reset(seed=0)
    obs_c, reward_c, *_ = env.step(clipped)
    np.testing.assert_array_equal(obs, obs_c)  # a huge action acts as the clipped one
    assert reward == reward_c or terminated


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(action=_actions(8))
def test_burgers_actions_give_a_valid_step_or_an_action_error(action):
    _check_step("burgers-fo", action)


@settings(max_examples=25, deadline=None)
@given(action=_actions(1))
def test_navier_stokes_actions_give_a_valid_step_or_an_action_error(action):
    _check_step("ns", action)


def _check_initial_state(preset: str, state: object, steps: int) -> None:
    env = _env(preset)
    try:
        obs, info = env.reset(seed=0, options={"initial_state": state})
    except InitialStateError as err:
        assert "\n" not in str(err)
        return
    x0 = info["state"]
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


_BURGERS_STATES = st.one_of(
    arrays(np.float64, (256,), elements=_FLOATS),
    arrays(np.float64, (256,), elements=st.floats(-2e4, 2e4)),
    arrays(np.float64, (256,), elements=st.floats(-1e4, 1e4), fill=st.just(9e3)),
    arrays(np.float64, array_shapes(min_dims=0, max_dims=2, max_side=300), elements=_FLOATS),
    st.lists(st.floats(), max_size=5),
    st.text(max_size=3),
    st.none().map(lambda _: [[1.0], [1.0, 2.0]]),
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(state=_BURGERS_STATES)
def test_burgers_initial_states_reset_or_raise_initial_state_error(state):
    _check_initial_state("burgers-fo", state, steps=3)


_NS_STATES = st.one_of(
    st.tuples(_FLOATS, _FLOATS, _FLOATS).map(list),
    st.tuples(_HUGE, _HUGE, st.one_of(_HUGE, _FLOATS)).map(np.array),
    arrays(np.float64, (21, 21, 3), elements=st.floats(-150, 150), fill=st.floats(-99, 99)),
    arrays(np.float64, array_shapes(min_dims=1, max_dims=3, max_side=22), elements=_FLOATS),
    st.lists(st.text(max_size=2), min_size=3, max_size=3),
)


@settings(max_examples=25, deadline=None)
@given(state=_NS_STATES)
def test_navier_stokes_initial_states_reset_or_raise_initial_state_error(state):
    _check_initial_state("ns", state, steps=2)


def test_initial_states_beyond_the_bound_are_rejected():
    with pytest.raises(InitialStateError, match="beyond the divergence bound 10000"):
        make_env("burgers-fo").reset(options={"initial_state": np.full(256, 2e4)})
    with pytest.raises(InitialStateError, match="beyond the divergence bound 100"):
        make_env("ns").reset(options={"initial_state": [150.0, 0.0, 0.0]})
    with pytest.raises(InitialStateError, match="numeric"):
        make_env("ns").reset(options={"initial_state": ["a", "b", "c"]})


@settings(max_examples=20, deadline=None)
@given(
    states=st.one_of(
        arrays(np.float64, (3, 256), elements=st.floats(-3, 3), fill=st.just(0.0)),
        arrays(np.float64, (2, 256), elements=_FLOATS),
        st.floats(allow_nan=True),
        st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    ),
    action=_actions(8).filter(lambda a: getattr(a, "shape", None) != (3, 8)),
)
def test_vector_env_initial_states_and_actions(states, action):
    venv = _vector_env()
    try:
        obs, _ = venv.reset(seed=0, options={"initial_state": states})
    except InitialStateError:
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


def _observations(n_obs: int) -> st.SearchStrategy:
    return st.one_of(
        arrays(np.float64, st.sampled_from([(n_obs,), (3, n_obs)]), elements=_FLOATS),
        arrays(
            np.float64, st.sampled_from([(n_obs,), (2, n_obs)]), elements=st.floats(-1e300, 1e300)
        ),
        arrays(np.float64, array_shapes(min_dims=0, max_dims=3, max_side=50), elements=_FLOATS),
        st.text(max_size=3),
        arrays(np.complex128, (n_obs,)),
    )


_TASK = make_task("burgers-po")[0]
_CONTROLLERS = {
    "p": (ProportionalController.for_task(_TASK), 48, 8),
    "zero": (ZeroController(8), None, 8),
    "constant": (ConstantController([2.0]), None, 1),
    "open-loop": (OpenLoopController(lambda t: 3.0 - 5.0 * t, 1e-3), None, 1),
}


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(_CONTROLLERS)), observation=_observations(48))
def test_controllers_act_on_finite_observations_or_raise_observation_error(name, observation):
    controller, n_obs, n_u = _CONTROLLERS[name]
    try:
        action, _ = controller.predict(observation)
    except ObservationError as err:
        assert "shape" in str(err) or "not finite" in str(err)
        return
    obs = np.asarray(observation, np.float64)
    assert np.all(np.isfinite(obs)) and obs.ndim in (1, 2)
    assert action.shape == ((n_u,) if obs.ndim == 1 else (len(obs), n_u))
    if name == "p":
        assert obs.shape[-1] == n_obs
    else:
        assert np.all(np.isfinite(action))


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
