"""Rebuild the golden reference files of this directory from the anchor packages.

The files ``burgers_reference.npz`` and ``ns_reference.npz`` are trajectories of the two
anchor environments that symctl re-implements; ``burgers_reference_kwargs.json`` and
``ns_reference_kwargs.json`` are their recipes. This script turns the recipes back into the
files. It imports neither symctl nor anything of this repository, only the anchors, and it is
not a test (pytest collects ``test_*.py`` only).

Usage::

    python tests/data/regenerate.py --burgers --check   # rebuild in a temporary directory
                                                        # and compare with the committed file
    python tests/data/regenerate.py --ns --out /tmp/ns  # write ns_reference.npz to /tmp/ns
    python tests/data/regenerate.py                     # both files, into tests/data itself

``--check`` exits with status 1 if any key, shape, dtype or value differs from the committed
file (beyond ``--rtol``, default 0: any difference) and prints the maximum absolute difference
of every key. Without ``--burgers`` or ``--ns`` both files are built.

Environments
------------
Each anchor pins its own dependencies, so give each its own virtual environment, outside the
repository.

**Burgers** (ControlGym 1.0.0, on PyPI). ControlGym requires ``gymnasium==0.29.1``,
``numpy<2``, scipy and matplotlib, and imports torch at package import (its PPO controller),
so torch must be installed too; pin it, or pip takes a multi-GB CUDA build::

    python -m venv /tmp/anchors
    /tmp/anchors/bin/pip install controlgym==1.0.0 torch==2.13.0
    /tmp/anchors/bin/python tests/data/regenerate.py --burgers --check

The rebuilt arrays depend on the machine in their last bits. numpy picks SIMD kernels for
``cosh`` and ``exp`` by CPU (AVX512 machines get other kernels than AVX2 ones) and OpenBLAS
picks matrix kernels the same way, and ControlGym's solver uses all three. On an AVX2 machine
(x86-64 Linux, numpy 1.26.4, gymnasium 0.29.1, scipy 1.17.1, torch 2.13.0+cpu) the actions,
``A_x0``, the viscosities, the sensor and actuator matrices and ``reset_seed`` come out
identical, but ``B_x0 = 5/cosh(...)`` differs from the committed one by 1 to 3 ulp in 108 of
its 256 entries; one ControlGym step from a committed state differs from the next committed
state by up to 2.8e-17 (nu = 1) and 3.8e-14 (nu = 0.01); after 20 steps the states differ by
at most 2.8e-17 (case A) and 1.0e-13 (case B, values up to 5), the rewards by 1.1e-13 of 8.5e3
and 8.4e-10 of 1.3e5. Only a machine like the one that made the file (not recorded; an AVX512
one, judging by the cosh values) reproduces it bit for bit. ``--rtol`` accepts such rounding
differences: a key then passes when its largest difference is at most ``rtol`` times the
largest absolute value of the committed array (``--rtol 1e-12`` passes on that AVX2 machine;
the default 0 demands identical arrays).

**Navier-Stokes** (PDEControlGym, lukebhan/PDEControlGym at commit 85e4d21; not on PyPI).
Its ``setup.py`` asks for gymnasium, numpy and matplotlib without versions. The reference
flow ``U_ref`` is the file ``examples/NavierStokes/target.npz`` of the repository, which a
``pip install git+...`` does not install, so install from a clone::

    git clone https://github.com/lukebhan/PDEControlGym /tmp/PDEControlGym
    git -C /tmp/PDEControlGym checkout 85e4d21
    python -m venv /tmp/anchors-ns
    /tmp/anchors-ns/bin/pip install -e /tmp/PDEControlGym
    /tmp/anchors-ns/bin/python tests/data/regenerate.py --ns --check

(``pip install git+https://github.com/lukebhan/PDEControlGym@85e4d21`` also works if
``--ns-target`` points at a copy of ``target.npz``.) The versions of numpy and gymnasium the
committed ``ns_reference.npz`` was made with are not recorded. The Navier-Stokes part of this
script has NOT been run against PDEControlGym, which could not be installed where the script
was written. It follows ``ns_reference_kwargs.json`` and PDEControlGym's ``NavierStokes2D``
source at that commit; its plumbing (the ``gym.make`` arguments, the wrapper, the keys, shapes
and dtypes) was exercised only against a stand-in env with PDEControlGym's interface built on
symctl's Jacobi solver, which gave ``U``, ``p`` and ``obs_flat`` identical to the committed
ones and 2 of the 20 rewards 2.2e-16 off (the squared norm goes through a BLAS dot product,
whose summation order depends on the CPU). Treat its first ``--check`` as its test.

Recipes
-------
The numbers (constructor arguments, grid, weights, viscosities) are read from the JSON files.
The recipe strings (initial states, seeds, action sequences, call order) are implemented
here; the script stops if a JSON string differs from the one implemented, so a changed
recipe cannot silently produce a different file.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import re
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
BURGERS_FILE, NS_FILE = "burgers_reference.npz", "ns_reference.npz"

# The recipe strings of the JSON files that the functions below implement, field by field.
BURGERS_STRINGS = {
    ("constructor",): "controlgym.envs.BurgersEnv (controlgym==1.0.0)",
    ("cases", "A", "x0"): "np.random.default_rng(7).uniform(-1,1,256)",
    ("cases", "B", "x0"): "5/cosh(10*(x-0.4)), x=linspace(0,1-1/256,256)",
    ("reset_call",): "env.reset(seed=3, state=x0)",
    ("actions",): "np.random.default_rng(11).uniform(-2,2,(20,8)) (same for A and B)",
    ("step_loop",): (
        "for t in range(20): obs, r, term, trunc, info = env.step(actions[t]); "
        'states.append(info["state"])'
    ),
}
BURGERS_RESET_SEED, BURGERS_ACTION_SEED, BURGERS_X0_SEED = 3, 11, 7
BURGERS_STEPS = 20

NS_STRINGS = {
    ("make",): (
        "gym.make('PDEControlGym-NavierStokes2D', **cfg) then "
        "gymnasium.wrappers.FlattenObservation (paper wrapper)"
    ),
    ("cfg", "reward_class"): "NSReward(gamma=0.1)",
    ("cfg", "U_ref"): "stack([target.npz['u'], target.npz['v']], -1)  shape (200,21,21,2)",
    ("cfg", "action_ref"): "2.0*np.ones(1000)",
    ("cfg", "reset_init_condition_func"): (
        "returns (c0*ones, c1*ones, c2*ones) with c = init_uvp_constants"
    ),
    ("reference_case", "init_uvp_constants"): "np.random.seed(2024); np.random.uniform(-5,5,3)",
    ("reference_case", "actions"): "np.random.default_rng(5).uniform(1,4,20)",
    ("reference_case", "reset"): "env.reset(seed=0)",
}
NS_CFG_NUMBERS = (
    "T",
    "dt",
    "X",
    "dx",
    "Y",
    "dy",
    "action_dim",
    "normalize",
    "boundary_condition",
    "viscosity",
    "density",
    "maximum_pressure_iteration",
    "stable_factor",
)
NS_STEPS = 20


class RecipeError(RuntimeError):
    """The JSON recipe or the installed anchor is not the one this script implements."""


def load_recipe(name: str) -> dict[str, Any]:
    """The JSON recipe ``name`` of this directory."""
    return json.loads((HERE / name).read_text())


def check_strings(recipe: dict[str, Any], expected: dict[tuple[str, ...], str], name: str) -> None:
    """Stop unless every recipe string in ``expected`` is the one implemented here."""
    for path, text in expected.items():
        value: Any = recipe
        for key in path:
            value = value[key]
        if value != text:
            raise RecipeError(
                f"{name}: field {'.'.join(path)} is {value!r}, but this script implements "
                f"{text!r}; update regenerate.py to the new recipe"
            )


# ---------------------------------------------------------------------------------------------
# Burgers: ControlGym 1.0.0, BurgersEnv


def burgers_reference(recipe: dict[str, Any]) -> dict[str, np.ndarray]:
    """The arrays of ``burgers_reference.npz``, in the order of the committed file.

    Per case (A: uniform noise at nu = 1, B: a bell at nu = 0.01) and per sensor count, one
    episode of ``BurgersEnv``: ``reset(seed=3, state=x0)``, then 20 steps of the same actions.
    ``obs{n}[0]`` comes from the reset and ``obs{n}[t + 1]`` from step ``t``; ControlGym's
    observation of step ``t`` is of the state *before* the step, so it is
    ``C @ states[t]`` plus noise, and the reward of step ``t`` is that of ``states[t]``.
    """
    check_strings(recipe, BURGERS_STRINGS, "burgers_reference_kwargs.json")
    version = importlib.metadata.version("controlgym")
    if version != "1.0.0":
        raise RecipeError(f"the recipe needs controlgym 1.0.0, found {version}")
    from controlgym.envs import BurgersEnv

    common = dict(recipe["kwargs_common"])
    n_state = common["n_state"]
    grid = np.linspace(0, 1 - 1 / n_state, n_state)
    initial_states = {
        "A": np.random.default_rng(BURGERS_X0_SEED).uniform(-1, 1, n_state),
        "B": 5 / np.cosh(10 * (grid - 0.4)),
    }
    actions = np.random.default_rng(BURGERS_ACTION_SEED).uniform(
        -2, 2, (BURGERS_STEPS, common["n_action"])
    )
    out: dict[str, np.ndarray] = {}
    for case, spec in recipe["cases"].items():
        x0 = initial_states[case]
        nu = float(spec["diffusivity_constant"])
        out[f"{case}_x0"] = x0.copy()
        out[f"{case}_actions"] = actions.copy()
        runs = {}
        for n in recipe["n_observation_variants"]:
            kwargs = common | {"diffusivity_constant": nu, "n_observation": n}
            env = BurgersEnv(**kwargs)
            obs, info = env.reset(seed=BURGERS_RESET_SEED, state=x0.copy())
            observations, states, rewards = [obs], [info["state"].copy()], []
            for t in range(BURGERS_STEPS):
                obs, reward, _, _, info = env.step(actions[t].copy())
                observations.append(obs)
                states.append(info["state"].copy())
                rewards.append(reward)
            runs[n] = env, np.array(observations), np.array(states), np.array(rewards)
        first = recipe["n_observation_variants"][0]
        _, _, states, rewards = runs[first]
        for n, (_, _, other_states, other_rewards) in runs.items():
            # the sensor noise never enters the state (the process noise has covariance 0)
            if not (
                np.array_equal(other_states, states) and np.array_equal(other_rewards, rewards)
            ):
                raise RecipeError(f"case {case}: the trajectory depends on n_observation={n}")
        out[f"{case}_states"] = states
        out[f"{case}_rewards"] = rewards.astype(np.float64)
        out[f"{case}_nu"] = np.array(nu, dtype=np.float64)
        for n, (env, observations, _, _) in runs.items():
            out[f"{case}_obs{n}"] = observations
            out[f"{case}_obs{n}_noisefree"] = np.array([env.C @ x for x in states])
            out[f"C{n}"] = np.array(env.C)
        out["control_sup"] = np.array(runs[first][0].control_sup)
    out["reset_seed"] = np.array(BURGERS_RESET_SEED, dtype=np.int64)
    return out


# ---------------------------------------------------------------------------------------------
# Navier-Stokes: PDEControlGym at the recorded commit, NavierStokes2D behind FlattenObservation


def _recorded_commit(recipe: dict[str, Any]) -> str:
    match = re.search(r"commit ([0-9a-f]{7,40})", recipe["package"])
    if match is None:
        raise RecipeError(f"no commit in the recipe's package field {recipe['package']!r}")
    return match.group(1)


def _installed_commit(module_file: str) -> str | None:
    """The commit PDEControlGym was installed from, if pip or a clone records it."""
    try:
        text = importlib.metadata.distribution("pdecontrolgym").read_text("direct_url.json")
    except importlib.metadata.PackageNotFoundError:
        text = None
    if text:
        commit = json.loads(text).get("vcs_info", {}).get("commit_id")
        if commit:
            return str(commit)
    try:  # an editable install from a clone: ask the clone (read only)
        done = subprocess.run(
            ["git", "-C", str(Path(module_file).parent), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return done.stdout.strip() or None


def _target_file(module_file: str, given: Path | None) -> Path:
    if given is not None:
        return given
    guess = Path(module_file).resolve().parents[1] / "examples" / "NavierStokes" / "target.npz"
    if not guess.is_file():
        raise RecipeError(
            f"no reference flow at {guess}: install PDEControlGym from a clone (pip install -e) "
            "or give --ns-target PATH/TO/examples/NavierStokes/target.npz"
        )
    return guess


def ns_reference(recipe: dict[str, Any], target: Path | None = None) -> dict[str, np.ndarray]:
    """The arrays of ``ns_reference.npz``, in the order of the committed file.

    NOT RUN where this script was written (PDEControlGym was not installable there).

    One episode of ``PDEControlGym-NavierStokes2D`` behind ``FlattenObservation``: initial
    constant fields ``c * ones`` with ``c = init_uvp_constants`` (the pressure too), then 20
    steps of lid velocities ``actions``. ``U`` is the env's stored field history
    ``env.U[:21]`` (``U[0]`` the initial fields, ``U[k + 1]`` after step ``k``), ``p`` the
    pressure after each step, ``obs_flat`` the flattened float32 observations (row 0 from the
    reset), ``rewards`` the rewards of the steps.
    """
    check_strings(recipe, NS_STRINGS, "ns_reference_kwargs.json")
    import gymnasium as gym
    import pde_control_gym  # registers PDEControlGym-NavierStokes2D
    from gymnasium.wrappers import FlattenObservation
    from pde_control_gym.src import NSReward

    wanted, found = _recorded_commit(recipe), _installed_commit(pde_control_gym.__file__)
    if found is None:
        warnings.warn(
            f"cannot tell which PDEControlGym commit is installed; the recipe needs {wanted}",
            stacklevel=2,
        )
    elif not found.startswith(wanted):
        raise RecipeError(f"the recipe needs PDEControlGym at {wanted}, found {found}")

    with np.load(_target_file(pde_control_gym.__file__, target)) as data:
        u_ref = np.stack([data["u"], data["v"]], axis=-1)
    if u_ref.shape != (200, 21, 21, 2):
        raise RecipeError(f"target.npz gives U_ref of shape {u_ref.shape}, not (200, 21, 21, 2)")
    action_ref = 2.0 * np.ones(1000)

    np.random.seed(2024)  # noqa: NPY002 (the recipe uses the legacy global generator)
    constants = np.random.uniform(-5, 5, 3)  # noqa: NPY002
    actions = np.random.default_rng(5).uniform(1, 4, NS_STEPS)

    def initial_condition(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c0, c1, c2 = constants
        return c0 * np.ones_like(x), c1 * np.ones_like(x), c2 * np.ones_like(x)

    cfg = {key: recipe["cfg"][key] for key in NS_CFG_NUMBERS}
    cfg |= {
        "reward_class": NSReward(gamma=0.1),
        "U_ref": u_ref,
        "action_ref": action_ref,
        "reset_init_condition_func": initial_condition,
    }
    env = FlattenObservation(gym.make("PDEControlGym-NavierStokes2D", **cfg))
    obs, _ = env.reset(seed=0)
    observations, rewards, pressures = [obs], [], []
    for k in range(NS_STEPS):
        obs, reward, _, _, _ = env.step(np.array([actions[k]]))
        observations.append(obs)
        rewards.append(reward)
        pressures.append(np.array(env.unwrapped.p, dtype=np.float64))
    fields = np.array(env.unwrapped.U[: NS_STEPS + 1], dtype=np.float64)
    obs_flat = np.array(observations)
    if obs_flat.dtype != np.float32 or not np.array_equal(
        obs_flat, fields.reshape(NS_STEPS + 1, -1).astype(np.float32)
    ):
        raise RecipeError("the flattened observations are not float32 copies of env.U")
    return {
        "init_uvp_constants": constants,
        "actions": actions,
        "U": fields,
        "obs_flat": obs_flat,
        "rewards": np.array(rewards, dtype=np.float64),
        "p": np.array(pressures),
        "U_ref": u_ref.astype(np.float64),
        "action_ref": action_ref,
    }


# ---------------------------------------------------------------------------------------------
# Writing and comparing


def save(arrays: dict[str, np.ndarray], path: Path) -> None:
    """Write ``arrays`` as an uncompressed ``.npz``, keys in the given order (as committed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


def compare(new_path: Path, old_path: Path, rtol: float = 0.0) -> bool:
    """Print the differences of two ``.npz`` files key by key; True if they agree.

    A key agrees if both files hold it with the same shape and dtype and its values are
    identical or, with ``rtol > 0``, differ by at most ``rtol`` times the largest absolute
    value of the committed array.
    """
    with np.load(new_path) as f:
        new = {key: f[key] for key in f.files}
    with np.load(old_path) as f:
        old = {key: f[key] for key in f.files}
    ok = True
    print(f"{old_path.name}:")
    for key in [*old, *(k for k in new if k not in old)]:
        if key not in new or key not in old:
            print(f"  {key:20s} only in the {'regenerated' if key in new else 'committed'} file")
            ok = False
            continue
        a, b = new[key], old[key]
        if a.shape != b.shape or a.dtype != b.dtype:
            print(f"  {key:20s} regenerated {a.dtype}{a.shape}, committed {b.dtype}{b.shape}")
            ok = False
            continue
        a64, b64 = a.astype(np.float64), b.astype(np.float64)
        worst = float(np.nanmax(np.abs(a64 - b64))) if a.size else 0.0
        scale = float(np.nanmax(np.abs(b64))) if b.size else 0.0
        if np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
            verdict = "identical"
        elif worst <= rtol * scale:
            verdict = f"within rtol {rtol:g}"
        else:
            verdict, ok = "DIFFERENT", False
        shape = f"{b.dtype}{b.shape}"
        print(
            f"  {key:20s} {shape:18s} max abs diff {worst:.3e} (max abs value {scale:.3e})"
            f"  {verdict}"
        )
    same_bytes = new_path.read_bytes() == old_path.read_bytes()
    print(f"  file bytes {'identical' if same_bytes else 'differ'}")
    return ok


def platform() -> str:
    """numpy's version and CPU features, on which the last bits of the results depend."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    top = [name for name in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX") if features.get(name)]
    return f"numpy {np.__version__}, CPU features used: {', '.join(top) or 'none of AVX2+'}"


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--burgers", action="store_true", help=f"rebuild {BURGERS_FILE}")
    parser.add_argument("--ns", action="store_true", help=f"rebuild {NS_FILE}")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory to write to (default: this directory; with --check a temporary one)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="compare the rebuilt files with the committed ones; exit 1 on any difference",
    )
    parser.add_argument(
        "--rtol",
        type=float,
        default=0.0,
        help="with --check, accept differences up to RTOL times a key's largest value "
        "(default 0: the arrays must be identical)",
    )
    parser.add_argument(
        "--ns-target",
        type=Path,
        default=None,
        help="PDEControlGym's examples/NavierStokes/target.npz (default: found beside an "
        "editable install)",
    )
    args = parser.parse_args(argv)
    parts = [name for name, on in (("burgers", args.burgers), ("ns", args.ns)) if on]
    parts = parts or ["burgers", "ns"]

    if args.check:
        print(platform())
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out if args.out is not None else (Path(tmp) if args.check else HERE)
        ok = True
        for part in parts:
            if part == "burgers":
                name = BURGERS_FILE
                arrays = burgers_reference(load_recipe("burgers_reference_kwargs.json"))
            else:
                name = NS_FILE
                arrays = ns_reference(load_recipe("ns_reference_kwargs.json"), args.ns_target)
            if args.check and (out / name).resolve() == (HERE / name).resolve():
                raise SystemExit("--check would overwrite the committed file; choose another --out")
            save(arrays, out / name)
            print(f"wrote {out / name}")
            if args.check:
                ok &= compare(out / name, HERE / name, args.rtol)
        if args.check:
            agree = "identical to" if args.rtol == 0 else f"within rtol {args.rtol:g} of"
            print(f"OK: {agree} the committed files" if ok else "FAILED: the files differ")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
