"""The leaderboard: every controller on the held-out ``test`` set of every case, in one file.

:func:`run_leaderboard` evaluates the classical and physics-known baselines and the
controllers of trained runs on the ``test`` initial conditions of each case (common random
numbers: every controller meets the same initial conditions and the same sensor noise) and
returns the content of ``leaderboard.json``; :func:`write_leaderboard` writes it under
``results/`` conventions (:mod:`symctl.results`) with ``leaderboard.md`` beside it, and
:func:`headline_table` renders the README's table from it.

Controllers
-----------
Burgers cases: ``zero``; ``p`` (gain 5, the paper's); ``p-tuned`` (the gain of
:data:`~symctl.evaluation.GAINS` best on the ``dev`` seeds of the case's train window);
``lqr-privileged`` (:class:`~symctl.controllers.PhysicsLQR` on the exact linearisation, fed
the true noise-free state, which no sensor gives: an upper mark, not a competitor); ``lqg``
(the same gain behind the time-varying Kalman filter on the case's noisy sensors,
:class:`~symctl.controllers.PhysicsLQG`, from the initial states' prior, on the bell cases
from :func:`~symctl.controllers.empirical_prior` of the state after the warm-up, its process
noise that of :data:`~symctl.evaluation.PROCESS_NOISE` best over both windows on
:data:`~symctl.evaluation.TUNING_SEEDS`, :func:`~symctl.evaluation.tune_lqg`: none on the
uniform cases, where the linearisation is exact up to the nonlinear term, and a little on the
bells, where it is not, reports/lqg-process-noise.md); on the bell cases ``ekf-lqr`` too
(the same gain and prior behind an extended Kalman filter on the true solver,
:class:`~symctl.controllers.PhysicsEKF`: there the strongest physics-known baseline; on the
uniform cases it scores what ``lqg`` does, reports/headroom.md, at about a hundred times its
cost, so it is not run there).
Navier--Stokes: ``zero``; ``constant`` (lid 2);
``constant-tuned`` (the lid of :data:`~symctl.evaluation.LIDS` best on ``dev``);
``open-loop`` (3 - 5 t); ``reference-lid`` (the reference's own lid, as an open loop).
Every case: ``dmdc-mpc``, the peer (:mod:`symctl.control.dmdc`: DMDc on a Dyna run's budget
of random actions, the linear MPC behind its Kalman filter, its rank tuned on ``dev``, one
fit per data seed of :data:`PEER_SEEDS`); ``oracle``, where ``oracle=`` names the results of
``benchmarks/oracle.py``: its open loops optimised per initial condition on the true PDE,
replayed on the first members of the test set, and every controller's gap closed
(:func:`_gap`) on them. Trained runs, grouped by preset (their training seeds):
``PRESET/ppo`` and, for Dyna runs, ``PRESET/nmpc``, ``PRESET/lmpc``, ``PRESET/lqr`` (the run's
latent controllers, behind its filter where the policy has one), on the run's own case and,
for a run at the bell cases' viscosity, on the bell case of its sensors too. Every learned
controller is also compared with the peer, a second Holm family (:func:`_against_the_peer`).

Statistics, declared in advance
-------------------------------
Each value is an initial condition's per-step reward over a window. A baseline's entry is
:func:`~symctl.evaluation.summarize` over the initial conditions; a learned one's is
:func:`~symctl.evaluation.two_level_summary` over training seeds x initial conditions. Every
controller is compared with its case's reference (:data:`REFERENCES`: LQG on Burgers, the
tuned constant lid on the cavity), paired per initial condition; the verdicts are
Holm-corrected over every comparison of the file (:func:`~symctl.evaluation.holm_verdicts`):
``beats`` and ``loses to`` need an adjusted p-value below 0.05, anything else is ``not
separated`` (which does not show equivalence).

Schema of ``leaderboard.json``::

    {"format": "symctl-leaderboard", "format_version": 1, "provenance": {...},
     "members": {"burgers": 100, "ns": 50}, "comparisons": 123, "wall_time_s": ...,
     "cases": {case: {"window": headline window, "reference": name, "controllers": {
        name: {"kind", "description", "mean", "std", "ci95", "n",
               "paired_vs": {"reference", "diff", "ci95", "p_value", "p_holm", "verdict"},
               "windows": {window: {"mean", "std", "ci95", "n", "paired_vs",
                                    "gap_closed", "gap_members", "beats_oracle"}},
               "latency_ms", "real_steps", "training_seeds", "diverged", ...}}}}}

The top-level ``mean`` ... ``paired_vs`` of an entry are its headline window's (Burgers:
``train``, the paper's; NS: the ``episode``); ``windows`` holds every window of the case.
``paired_vs`` is null for the reference itself. ``latency_ms`` is the median wall time of
one control step divided by the initial conditions it served at once (a batched policy
amortises its overhead over them; NMPC and MPC solve one problem per initial condition).
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from symctl.artifacts import atomic_write_text
from symctl.controllers import (
    ConstantController,
    PhysicsEKF,
    PhysicsLQR,
    ProportionalController,
    make_baseline,
)
from symctl.envs.registration import ENV_PRESETS, make_task
from symctl.errors import UnknownNameError
from symctl.evaluation import (
    CASES,
    TEST_SIZES,
    case_lqg,
    case_prior,
    evaluate,
    evaluation_task,
    holm_adjust,
    holm_verdicts,
    paired_difference,
    paired_two_level,
    summarize,
    tune_constant,
    tune_lqg,
    tune_proportional,
    two_level_summary,
)
from symctl.results import provenance, read_result, write_result

__all__ = [
    "HEADLINE_WINDOWS",
    "LEADERBOARD_FORMAT",
    "REFERENCES",
    "VALUES_FORMAT",
    "headline_table",
    "leaderboard_markdown",
    "paired_from_values",
    "read_leaderboard",
    "read_values",
    "render_leaderboard",
    "run_leaderboard",
    "with_headline",
    "write_leaderboard",
]

LEADERBOARD_FORMAT = ("symctl-leaderboard", 1)
VALUES_FORMAT = ("symctl-leaderboard-values", 1)
EKF_CASES = ("burgers-fo-bell", "burgers-po-bell")
"""The cases with the ``ekf-lqr`` baseline: where the zero-state linearisation is not the
dynamics of the states the filter must follow (the bell's steep front)."""
REFERENCES = {case: "constant-tuned" if case == "ns" else "lqg" for case in CASES}
"""The reference controller every controller of a case is compared with."""
HEADLINE_WINDOWS = {case: "episode" if case == "ns" else "train" for case in CASES}
"""The window each case's headline figures score."""
LEARNED = ("ppo", "nmpc", "lmpc", "lqr")
_DESCRIPTIONS = {
    "zero": "no actuation",
    "p": "P, gain 5",
    "lqr-privileged": "LQR on the exact linearisation, true noise-free state (privileged)",
    "lqg": "LQR on the exact linearisation behind a time-varying Kalman filter",
    "ekf-lqr": "LQR on the exact linearisation behind an extended Kalman filter on the solver",
    "constant": "constant lid 2",
    "open-loop": "open loop, lid 3 - 5 t",
    "reference-lid": "open loop, the reference's lid 4 - 10 t",
    "oracle": "open loop optimised per initial condition on the true PDE (privileged)",
    "ppo": "PPO (Dyna-style)",
    "nmpc": "latent NMPC",
    "lmpc": "latent linear MPC",
    "lqr": "latent LQR",
}


@dataclass
class _Contender:
    """One controller of one case: how to build it, per training seed, and what it scored."""

    name: str
    kind: str  # "baseline", "tuned", "physics", "learned"
    description: str
    build: list[Callable[[], Any]]  # one per training seed (one for a baseline)
    task: Any
    extra: dict[str, Any] = field(default_factory=dict)
    members: int | None = None  # evaluated on the first members of the test set only
    values: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    latency: list[float] = field(default_factory=list)
    diverged: int = 0
    unavailable: str | None = None


def _family(case: str) -> str:
    return "ns" if CASES[case].preset.startswith("ns") else "burgers"


def _baselines(case: str, say: Callable[[str], None]) -> list[_Contender]:
    """The classical, tuned and physics-known controllers of ``case``, reference first."""
    task = evaluation_task(case)
    found: list[_Contender] = []

    def add(name: str, kind: str, build: Callable[[], Any], **extra: Any) -> None:
        description = extra.pop("description", _DESCRIPTIONS.get(name, name))
        on = extra.pop("task", task)
        found.append(_Contender(name, kind, description, [build], on, extra))

    def tuned(tuner: Callable[[str], Any], what: str, where: str = "dev") -> Any:
        tic = time.perf_counter()
        result = tuner(case)
        took = time.perf_counter() - tic
        say(f"{case}: tuned the {what} on {where}: {result.value:g} ({took:.1f} s)")
        return result

    if _family(case) == "ns":
        lid = tuned(tune_constant, "constant lid")
        description = f"constant lid {lid.value:g}, tuned on dev"
        constant = partial(ConstantController, [lid.value])
        add("constant-tuned", "tuned", constant, description=description, tuning=lid.to_dict())
        for name in ("zero", "constant", "open-loop", "reference-lid"):
            add(name, "baseline", partial(make_baseline, name, task))
        return found
    warmup = CASES[case].warmup_steps
    # a filter that starts after the warm-up has the prior of the state it starts from
    prior = case_prior(case, task)
    noise = tuned(partial(tune_lqg, prior=prior), "LQG's process noise", "the tuning seeds")
    description = f"{_DESCRIPTIONS['lqg']}, process noise {noise.value:g} tuned"
    lqg = partial(case_lqg, case, task, noise.value, prior)
    origin = "empirical" if warmup else "initial"
    add("lqg", "physics", lqg, description=description, prior=origin, tuning=noise.to_dict())
    if case in EKF_CASES:
        add("ekf-lqr", "physics", partial(PhysicsEKF, task, *prior), prior="empirical")
    privileged = evaluation_task(case, n_sensors=task.state_shape[0], sensor_noise_std=0.0)
    lqr = partial(PhysicsLQR, privileged)
    add("lqr-privileged", "physics", lqr, task=privileged, privileged=True)
    gain = tuned(tune_proportional, "P gain")
    proportional = partial(ProportionalController.for_task, task, gain.value)
    description = f"P, gain {gain.value:g} tuned on dev"
    add("p-tuned", "tuned", proportional, description=description, tuning=gain.to_dict())
    for name in ("p", "zero"):
        add(name, "baseline", partial(make_baseline, name, task))
    return found


PEER_SEEDS = (0, 1, 2)
"""The data seeds of the peer: one random-action data set and fit per seed."""


def _peer(case: str, ranks: Sequence[int], say: Callable[[str], None]) -> _Contender:
    """The DMDc + linear MPC peer of ``case``, one fit per data seed, its rank tuned on dev.

    Its data come from the training env of the case's physics (the bell cases: the
    uniform initial conditions at nu = 0.01, as the runs scored there were trained).
    """
    from symctl.control.dmdc import fit_dmdc_mpc, random_action_buffer, tune_rank

    train_case = case.replace("-bell", "-nu001")
    train_task, _ = make_task(CASES[train_case].preset)
    buffers = [random_action_buffer(train_task, seed=s) for s in PEER_SEEDS]
    tic = time.perf_counter()
    choice = tune_rank(case, buffers, ranks)
    say(f"{case}: tuned the DMDc rank on dev: {choice.rank} ({time.perf_counter() - tic:.1f} s)")
    task = evaluation_task(case)
    builds: list[Callable[[], Any]] = [partial(fit_dmdc_mpc, task, b, choice.rank) for b in buffers]
    filtered = getattr(task, "observation_noise_std", 0.0) > 0
    description = f"DMDc, rank {choice.rank} tuned on dev, + linear MPC" + (
        " behind its Kalman filter" if filtered else ""
    )
    extra = {
        "tuning": choice.to_dict(),
        "real_steps": len(buffers[0]),
        "training_seeds": list(PEER_SEEDS),
    }
    return _Contender("dmdc-mpc", "peer", description, builds, task, extra)


ORACLE_FORMAT = ("symctl-oracle", 1)


def _oracle(case: str, directory: Path, members: int | None) -> _Contender | None:
    """The oracle's optimised open loops of ``case`` replayed, if ``directory`` holds them.

    Its initial conditions are the first members of the test set; with ``members`` fewer,
    the first ``members`` of them.
    """
    from symctl.controllers.oracle import ActionSequence

    path = directory / f"actions-{case}.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as saved:
        actions = np.array(saved["actions"], np.float64)[:members]
    data = read_result(directory / "oracle.json", ORACLE_FORMAT)
    problem = data["cases"][case]["problem"]  # cases of one physics share their open loops
    extra = {  # its convergence is in oracle.json and reports/oracle.md
        "privileged": True,
        "problem": problem,
        "wall_time_per_ic_s": data["problems"][problem]["wall_time_per_ic_s"],
    }
    return _Contender(
        "oracle",
        "oracle",
        _DESCRIPTIONS["oracle"],
        [partial(ActionSequence, actions)],
        evaluation_task(case),
        extra,
        members=len(actions),
    )


def _run_directories(paths: Iterable[str | Path], say: Callable[[str], None]) -> list[Path]:
    """Run directories: each path is a run, or a directory whose finished runs are taken."""
    from symctl.runs import RunFileError, read_run

    found = []
    for path in map(Path, paths):
        if (path / "metrics.json").is_file():
            read_run(path)  # a run named explicitly must verify
            found.append(path)
            continue
        if not path.is_dir():
            raise FileNotFoundError(f"{path} is neither a run directory nor a directory of runs")
        runs = sorted(m.parent for m in path.rglob("metrics.json"))
        if not runs:
            raise FileNotFoundError(f"{path} holds no run directory (no metrics.json below it)")
        for run in runs:
            try:
                read_run(run)
            except RunFileError as err:
                say(f"skipped {run}: {err}")
                continue
            found.append(run)
    return found


def _case_with(kwargs: dict[str, Any]) -> str | None:
    """The case whose env preset has exactly these keyword arguments, if any."""
    for case, spec in CASES.items():
        if ENV_PRESETS[spec.preset][1] == kwargs:
            return case
    return None


def run_cases(info: Any) -> list[str]:
    """The leaderboard cases of a run: its own, and the bell case if it has its physics.

    The bell cases are the nominal ones at nu = 0.01 from a bell initial condition: a run
    trained at nu = 0.01 meets its own physics there, from out-of-distribution initial states.

    Raises
    ------
    ValueError
        If the run's env (its eval case with its overrides) is none of :data:`CASES`.
    """
    from symctl.pipeline.control import _eval_overrides

    overrides = _eval_overrides(info)
    kwargs = {**ENV_PRESETS[CASES[info.config.eval_case].preset][1], **overrides}
    own = _case_with(kwargs)
    if own is None:
        raise ValueError(
            f"run {info.directory} evaluates on {info.config.eval_case} with {overrides}: "
            f"none of the leaderboard's cases ({', '.join(CASES)})"
        )
    bell = _case_with({**kwargs, "initial_condition": "bell"}) if own != "ns" else None
    return [own] if bell is None else [own, bell]


def _learned(runs: Sequence[Path], cases: Sequence[str]) -> dict[str, list[_Contender]]:
    """The controllers of the runs per case, one contender per preset and controller."""
    from symctl.pipeline.control import build_controller, run_plant
    from symctl.runs import load_run, read_run

    groups: dict[tuple[str, str], list[Any]] = {}
    for run in runs:
        info = read_run(run, verify=False)  # verified by _run_directories
        for case in run_cases(info):
            if case in cases:
                groups.setdefault((case, info.config.name), []).append(info)
    found: dict[str, list[_Contender]] = {}
    for (case, preset), infos in sorted(groups.items()):
        infos.sort(key=lambda i: i.seed)
        seeds = [i.seed for i in infos]
        if len(set(seeds)) < len(seeds):
            raise ValueError(
                f"the runs of {preset} repeat a training seed ({seeds}): "
                + ", ".join(i.directory.as_posix() for i in infos)
            )
        dyna = all(i.config.method == "dyna" for i in infos)
        task = evaluation_task(case)  # the run's env exactly (run_cases matched it)

        def builder(info: Any, name: str, task: Any = task) -> Callable[[], Any]:
            if name == "ppo":
                return lambda: load_run(info.directory).controller
            return lambda: build_controller(name, run_plant(info.directory), 20, None, task)

        for name in LEARNED if dyna else ("ppo",):
            extra: dict[str, Any] = {
                "preset": preset,
                "controller": name,
                "method": infos[0].config.method,
                "fast": any(i.fast for i in infos),
                "runs": [i.directory.as_posix() for i in infos],
                "real_steps": int(max(i.metrics.get("fom_interactions", 0) for i in infos)),
                "training_seeds": [i.seed for i in infos],
            }
            if dyna:
                extra["latent_model"] = _model_kind(infos)
            description = _DESCRIPTIONS[name] if dyna else "PPO (model-free)"
            builds = [builder(info, name) for info in infos]
            found.setdefault(case, []).append(
                _Contender(f"{preset}/{name}", "learned", description, builds, task, extra)
            )
    return found


def _model_kind(infos: Sequence[Any]) -> str:
    """``linear`` if no run's deployed latent model has an active term of degree 2 or more."""
    from symctl.runs import stage_file
    from symctl.symbolic.latent_model import LatentModel

    for info in infos:
        path = stage_file(info.directory, "latent_model.json", "equations")
        latent = LatentModel.from_json(path.read_bytes())
        degree = latent.exponents.sum(axis=1)
        if np.any(latent.coefficients[degree >= 2] != 0):
            return "nonlinear"
    return "linear"


def _evaluate(
    contender: _Contender, case: str, members: int | None, say: Callable[[str], None]
) -> None:
    from symctl.pipeline.control import ControllerUnavailable

    tic = time.perf_counter()
    members = contender.members or members  # the oracle's, already at most the quick look's
    for build in contender.build:
        try:
            controller = build()
        except ControllerUnavailable as err:  # say why, and race the others
            contender.unavailable = str(err)
            say(f"{case}: {contender.name} unavailable: {err}")
            return
        result = evaluate(
            controller,
            case,
            "test",
            task=contender.task,
            controller_name=contender.name,
            members=members,
        )
        n = len(result.seeds)
        for window, (start, stop) in CASES[case].windows.items():
            per_ic = result.rewards[:, start:stop].mean(axis=1)
            contender.values.setdefault(window, []).append(per_ic)
        contender.latency.append(1e3 * result.predict_time_s / n)
        contender.diverged += result.diverged
        contender.members = n
    mean = np.mean(contender.values[HEADLINE_WINDOWS[case]])
    say(f"{case}: {contender.name}: {mean:.4g} per step ({time.perf_counter() - tic:.1f} s)")


def _summary(contender: _Contender, window: str) -> Any:
    values = np.array(contender.values[window])
    return summarize(values[0]) if len(values) == 1 else two_level_summary(values)


def _paired(rows: Any, reference: Any) -> Any:
    """``rows - reference`` per initial condition: one level for one row each, else two.

    With fewer initial conditions in ``rows`` (the oracle's subset, the first members of the
    test set), the reference's first ones pair with them.
    """
    rows, reference = np.asarray(rows), np.asarray(reference)
    reference = reference[:, : rows.shape[1]]
    if len(rows) == 1 and len(reference) == 1:
        return paired_difference(rows[0], reference[0])
    return paired_two_level(rows, reference[0] if len(reference) == 1 else reference)


def _case_contenders(
    case: str,
    runs: Sequence[Path],
    members: int | None,
    say: Callable[[str], None],
    oracle: Path | None = None,
    peer_ranks: Sequence[int] = (),
) -> list[_Contender]:
    """Every contender of ``case``, evaluated, reference first; without builders (picklable)."""
    contenders = _baselines(case, say)
    found = _oracle(case, oracle, members) if oracle is not None else None
    contenders += [found] if found is not None else []
    contenders += [_peer(case, peer_ranks, say)] if peer_ranks else []
    contenders += _learned(runs, [case]).get(case, []) if runs else []
    for contender in contenders:
        _evaluate(contender, case, members, say)
        contender.build, contender.task = [], None
    return contenders


def _job(
    case: str,
    runs: Sequence[Path],
    members: int | None,
    verbose: bool,
    oracle: Path | None,
    peer_ranks: Sequence[int],
) -> Any:
    """:func:`_case_contenders` in a worker process: one thread, progress to stderr."""
    import torch

    torch.set_num_threads(1)

    def say(text: str) -> None:
        if verbose:
            print(text, file=sys.stderr, flush=True)

    return _case_contenders(case, runs, members, say, oracle, peer_ranks)


def _all_contenders(
    cases: Sequence[str],
    runs: Sequence[Path],
    members: int | None,
    say: Callable[[str], None] | None,
    jobs: int,
    oracle: Path | None = None,
    peer_ranks: Sequence[int] = (),
) -> dict[str, list[_Contender]]:
    """:func:`_case_contenders` of every case, ``jobs`` cases at a time in spawned processes."""
    learned = _learned(runs, cases) if runs else {}  # checks the runs before any evaluation
    if jobs == 1 or len(cases) == 1:
        return {
            c: _case_contenders(c, runs, members, say or _quiet, oracle, peer_ranks) for c in cases
        }
    from symctl.sweep.engines import _environ

    # the cases with the most learned controllers first, so that no job waits for one
    order = sorted(cases, key=lambda c: -len(learned.get(c, [])))
    context = multiprocessing.get_context("spawn")
    with (
        _environ(OMP_NUM_THREADS="1"),  # one thread per job: numpy's FFTs are single-threaded
        ProcessPoolExecutor(min(jobs, len(cases)), context) as pool,
    ):
        futures = {
            c: pool.submit(_job, c, runs, members, say is not None, oracle, peer_ranks)
            for c in order
        }
        return {case: futures[case].result() for case in cases}


def _quiet(text: str) -> None:
    """Progress that nobody reads."""


def run_leaderboard(
    runs: Sequence[str | Path] = (),
    cases: Sequence[str] | None = None,
    members: int | None = None,
    say: Callable[[str], None] | None = None,
    jobs: int = 1,
    oracle: str | Path | None = None,
    peer_ranks: Sequence[int] = (),
) -> dict[str, Any]:
    """Evaluate every controller on the ``test`` set of every case; the leaderboard's content.

    Parameters
    ----------
    runs : sequence of path
        Run directories, or directories whose finished runs are all taken (a sweep's);
        runs of one preset are that controller's training seeds.
    cases : sequence of str, optional
        Keys of :data:`~symctl.evaluation.CASES` (default: all).
    members : int, optional
        The first ``members`` initial conditions of each test set only (a quick look; the
        file records it).
    say : callable, optional
        Receives a line of progress per evaluation (with ``jobs > 1`` the jobs print those
        lines to stderr themselves when ``say`` is given).
    jobs : int
        Cases evaluated at once, each in a process of its own with one thread.
    oracle : path, optional
        A directory of ``benchmarks/oracle.py``'s results (``oracle.json`` and
        ``actions-CASE.npz``): the optimised open loops are replayed as the ``oracle``
        controller of their cases, and every controller's gap closed is computed on its
        initial conditions.
    peer_ranks : sequence of int
        The DMDc ranks the ``dmdc-mpc`` peer tunes on ``dev`` (empty: no peer).

    Returns
    -------
    dict
        The content of ``leaderboard.json`` without its provenance (see the module docstring).
    """
    tic = time.perf_counter()
    cases = list(CASES) if cases is None else list(cases)
    for case in cases:
        if case not in CASES:
            raise UnknownNameError("evaluation case", case, CASES)
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if members is not None:  # refused before any evaluation, not at the first case too small
        for case in cases:
            size = TEST_SIZES[_family(case)]
            if not 1 <= members <= size:
                raise ValueError(
                    f"members must lie in [1, {size}] for case {case!r}, got {members}"
                )
    directories = _run_directories(runs, say or _quiet) if runs else []
    oracle = None if oracle is None else Path(oracle)
    if oracle is not None and not (oracle / "oracle.json").is_file():
        raise FileNotFoundError(f"{oracle} holds no oracle.json (benchmarks/oracle.py writes it)")
    ranks = tuple(int(r) for r in peer_ranks)
    evaluated = _all_contenders(cases, directories, members, say, jobs, oracle, ranks)
    board: dict[str, Any] = {}
    values: dict[str, Any] = {}
    comparisons: dict[str, Any] = {}
    for case in cases:
        contenders = evaluated[case]
        reference = contenders[0]
        assert reference.name == REFERENCES[case]
        entries: dict[str, Any] = {}
        for contender in contenders:
            entry: dict[str, Any] = {"kind": contender.kind, "description": contender.description}
            extra = dict(contender.extra)
            if contender.unavailable is not None:
                entries[contender.name] = {**entry, **extra, "unavailable": contender.unavailable}
                continue
            windows = {}
            for window in CASES[case].windows:
                summary = _summary(contender, window).to_dict()
                summary.pop("p_value", None)
                paired = None
                if contender is not reference:
                    diff = _paired(contender.values[window], reference.values[window])
                    comparisons[f"{case}|{window}|{contender.name}"] = diff
                    paired = {
                        "reference": reference.name,
                        "diff": diff.mean,
                        "ci95": list(diff.ci95),
                        "p_value": diff.p_value,
                    }
                windows[window] = {
                    **summary,
                    "paired_vs": paired,
                    **_gap(contender, contenders, window),
                }
            entry.update(windows[HEADLINE_WINDOWS[case]])
            entry["windows"] = windows
            entry["latency_ms"] = float(np.median(contender.latency))
            entry["real_steps"] = extra.pop("real_steps", 0)
            entry["training_seeds"] = extra.pop("training_seeds", None)
            entry["diverged"] = contender.diverged
            if "tuning" in extra:  # the dev evaluations of a search touch the real PDE too
                entry["real_steps"] += extra["tuning"]["real_steps"]
            entries[contender.name] = {**entry, **extra}
        values[case] = {
            c.name: {w: np.array(rows).tolist() for w, rows in c.values.items()}
            for c in contenders
            if c.unavailable is None
        }
        board[case] = {
            "window": HEADLINE_WINDOWS[case],
            "windows": {w: list(b) for w, b in CASES[case].windows.items()},
            "reference": reference.name,
            "controllers": entries,
        }
    if comparisons:  # Holm over every comparison of the file
        verdicts = holm_verdicts(comparisons)
        adjusted = holm_adjust([s.p_value for s in comparisons.values()])
        for (key, verdict), p_holm in zip(verdicts.items(), adjusted, strict=True):
            case, window, name = key.split("|")
            paired = board[case]["controllers"][name]["windows"][window]["paired_vs"]
            paired.update(p_holm=float(p_holm), verdict=verdict)  # the headline's dict too
    peer_family = _against_the_peer(evaluated, board)
    sizes = {f: TEST_SIZES[f] if members is None else members for f in ("burgers", "ns")}
    return {
        "members": sizes,
        "partial": members is not None,
        "comparisons": len(comparisons),
        "peer_comparisons": peer_family,
        "wall_time_s": time.perf_counter() - tic,
        "cases": board,
        "values": values,
    }


def _against_the_peer(evaluated: dict[str, list[_Contender]], board: dict[str, Any]) -> int:
    """Every learned controller against the peer: a second family, Holm-corrected on its own.

    Paired per initial condition and window, training seeds against data seeds
    (:func:`~symctl.evaluation.paired_two_level`; with another number of training seeds
    than the peer's data seeds, against the peer's mean over its fits, which leaves the
    peer's own seed spread out of the interval); stored as each learned entry's window
    ``vs_peer`` ``{"diff", "ci95", "p_value", "p_holm", "verdict"}``, the learned controller
    minus the peer. Returns the size of the family.
    """
    family: dict[str, Any] = {}
    for case, contenders in evaluated.items():
        peer = next((c for c in contenders if c.name == "dmdc-mpc"), None)
        if peer is None or peer.unavailable is not None:
            continue
        for contender in contenders:
            if contender.kind == "learned" and contender.unavailable is None:
                for window in CASES[case].windows:
                    rows, fits = np.asarray(contender.values[window]), peer.values[window]
                    against = np.asarray(fits if len(fits) == len(rows) else [np.mean(fits, 0)])
                    family[f"{case}|{window}|{contender.name}"] = _paired(rows, against)
    if not family:
        return 0
    adjusted = holm_adjust([d.p_value for d in family.values()])
    for (key, verdict), p_holm in zip(holm_verdicts(family).items(), adjusted, strict=True):
        case, window, name = key.split("|")
        diff = family[key]
        board[case]["controllers"][name]["windows"][window]["vs_peer"] = {
            "diff": diff.mean,
            "ci95": list(diff.ci95),
            "p_value": diff.p_value,
            "p_holm": float(p_holm),
            "verdict": verdict,
        }
    return len(family)


def _gap(contender: _Contender, contenders: Sequence[_Contender], window: str) -> dict[str, Any]:
    r"""Gap closed on the oracle's initial conditions: :math:`(J - J_0) / (J^* - J_0)`.

    ``J`` is the contender's mean per-step reward over the oracle's initial conditions (the
    first members of the test set), :math:`J_0` zero control's and :math:`J^*` the oracle's:
    0 is no better than zero control, 1 is the oracle. ``beats_oracle`` flags a mean above
    the oracle's (a better local optimum exists than the one it found). Empty without an
    oracle.
    """
    by_name = {c.name: c for c in contenders if c.unavailable is None}
    if "oracle" not in by_name or "zero" not in by_name:
        return {}
    oracle = np.asarray(by_name["oracle"].values[window])
    n = oracle.shape[1]
    best, zero = oracle.mean(), np.asarray(by_name["zero"].values[window])[:, :n].mean()
    mean = np.asarray(contender.values[window])[:, :n].mean()
    if best <= zero:  # the oracle found nothing better than zero control
        return {"gap_closed": None, "gap_members": n, "beats_oracle": bool(mean > best)}
    return {
        "gap_closed": float((mean - zero) / (best - zero)),
        "gap_members": n,
        "beats_oracle": bool(mean > best),
    }


# -- files and tables ---------------------------------------------------------------------


def write_leaderboard(
    data: dict[str, Any],
    out: str | Path,
    command: str | Sequence[str] | None = None,
    origin: dict[str, Any] | None = None,
) -> Path:
    """Write ``leaderboard.json``, ``values.json`` (with provenance) and ``leaderboard.md``.

    ``values.json`` holds ``data["values"]``: the per-step reward of every initial condition
    (rows: training seeds) per case, controller and window, from which any other paired
    comparison can be computed (:func:`paired_from_values`). ``command`` and ``origin`` are
    those of :func:`symctl.results.write_result`. Returns the leaderboard's path.
    """
    out = Path(out)
    board = {k: v for k, v in data.items() if k != "values"}
    origin = provenance(command) if origin is None else origin
    write_result(out / "values.json", VALUES_FORMAT, {"cases": data["values"]}, origin=origin)
    path = write_result(out / "leaderboard.json", LEADERBOARD_FORMAT, board, origin=origin)
    render_leaderboard(path)
    return path


def read_values(path: str | Path) -> dict[str, Any]:
    """Read a ``values.json`` (its format checked); ``["cases"][case][controller][window]``."""
    return read_result(path, VALUES_FORMAT)


def paired_from_values(
    values: dict[str, Any], case: str, window: str, name: str, reference: str
) -> Any:
    """The paired difference ``name - reference`` on ``case``'s ``window`` from stored values.

    Both one row: :func:`~symctl.evaluation.paired_difference`. Otherwise
    :func:`~symctl.evaluation.paired_two_level` over ``name``'s training seeds, against the
    reference's one row, or against its rows taken in the same order (two learned
    controllers: their seeds are independent, so which rows pair does not bias the interval).
    """
    table = values["cases"][case]
    rows, ref = np.array(table[name][window]), np.array(table[reference][window])
    if len(ref) not in (1, len(rows)):
        raise ValueError(
            f"{name!r} has {len(rows)} training seeds and {reference!r} {len(ref)}: "
            "pair a controller with a baseline or with one of as many seeds"
        )
    return _paired(rows, ref)


def read_leaderboard(path: str | Path) -> dict[str, Any]:
    """Read a ``leaderboard.json`` (its format checked)."""
    return read_result(path, LEADERBOARD_FORMAT)


def render_leaderboard(path: str | Path) -> Path:
    """Write ``leaderboard.md`` beside ``leaderboard.json`` from that file alone."""
    path = Path(path)
    return atomic_write_text(path.with_suffix(".md"), leaderboard_markdown(read_leaderboard(path)))


def _num(value: float) -> str:
    return f"{value:.4g}"


def _ci(ci: Sequence[float]) -> str:
    return f"[{_num(ci[0])}, {_num(ci[1])}]"


_MARKS = {"beats": "▲", "loses to": "▼", "not separated": "○"}


def _cell(stats: dict[str, Any] | None, with_ci: bool = True) -> str:
    """``mean [ci]`` of a window, with the verdict's mark against the reference."""
    if stats is None:
        return "—"
    text = _num(stats["mean"]) + (f" {_ci(stats['ci95'])}" if with_ci else "")
    paired = stats.get("paired_vs")
    return text if not paired else f"{text} {_MARKS[paired['verdict']]}"


def _diff(stats: dict[str, Any]) -> str:
    paired = stats.get("paired_vs")
    if not paired:
        return "reference"
    return f"{paired['diff']:+.4g} {_ci(paired['ci95'])} {paired['verdict']}"


def leaderboard_markdown(data: dict[str, Any]) -> str:
    """The full leaderboard as Markdown: one table per case, every window, paired differences."""
    prov = data["provenance"]
    commit = prov["git"]["commit"] or "unknown"
    dirty = " (with uncommitted changes)" if prov["git"]["dirty"] else ""
    lines = [
        "# Leaderboard",
        "",
        f"Generated by `{prov['command']}` on {prov['date']}, commit `{commit[:12]}`{dirty}, "
        f"{prov['machine']['cpus']} CPUs; {data['wall_time_s']:.0f} s of evaluation. "
        "Regenerate this page from `leaderboard.json` alone with "
        "`symctl leaderboard --from leaderboard.json`.",
        "",
        f"Every controller meets the same held-out `test` initial conditions "
        f"({data['members']['burgers']} per Burgers case, {data['members']['ns']} for the "
        "cavity) and the same sensor noise. Each cell is the per-step reward of a window, "
        "the mean over the initial conditions (learned controllers: over training seeds x "
        "initial conditions) with its 95 % bootstrap interval; the difference to the case's "
        "reference is paired per initial condition, and its verdict is Holm-corrected over "
        f"all {data['comparisons']} comparisons of the file: ▲ beats the reference, ▼ loses "
        "to it, ○ not separated (which does not show equivalence). Where a case has an "
        "`oracle` (an open loop optimised per initial condition on the true PDE: a local "
        "optimum, an achievable mark rather than a bound), *gap closed* is "
        "(J - J_zero) / (J_oracle - J_zero) of the headline window on the oracle's initial "
        "conditions: 0 is zero control, 1 the oracle; ‼ marks a controller above the oracle.",
    ]
    if data["partial"]:
        lines += ["", "**Partial**: only the first members of each test set were evaluated."]
    for case, board in data["cases"].items():
        windows = board["windows"]
        spans = ", ".join(f"{w} {a}-{b - 1}" for w, (a, b) in windows.items())
        oracle = board["controllers"].get("oracle")
        subset = ""
        if oracle is not None and "unavailable" not in oracle:
            subset = f"; gap closed on the oracle's {oracle['n']} initial conditions"
        lines += [
            "",
            f"## `{case}`",
            "",
            f"Windows (controlled steps): {spans}; reference `{board['reference']}`{subset}.",
            "",
            "| controller | what it is | "
            + " | ".join(f"{w} | {w} minus reference" for w in windows)
            + " | gap closed | latency (ms) | real steps | training seeds |",
            "|---|---|" + "---|---|" * len(windows) + "---|---|---|---|",
        ]
        for name, entry in board["controllers"].items():
            what = entry["description"]
            if entry.get("latent_model"):
                what += f" ({entry['latent_model']} latent model)"
            if entry.get("fast"):
                what += " (fast budget)"
            if "unavailable" in entry:
                cells = ["unavailable: " + entry["unavailable"]] + [""] * (2 * len(windows) + 3)
            else:
                cells = []
                for w in windows:
                    stats = entry["windows"][w]
                    cells += [_cell(stats), _diff(stats)]
                seeds = entry["training_seeds"]
                cells += [
                    _gap_cell(entry),
                    f"{entry['latency_ms']:.3g}",
                    str(entry["real_steps"]),
                    "—" if seeds is None else str(len(seeds)),
                ]
                if entry["diverged"]:
                    what += f" ({entry['diverged']} episodes diverged)"
            lines.append(f"| `{name}` | {what} | " + " | ".join(cells) + " |")
        lines += _peer_lines(board, data.get("peer_comparisons", 0))
    return "\n".join(lines) + "\n"


def _peer_lines(board: dict[str, Any], family: int) -> list[str]:
    """The learned controllers of a case minus the peer, every window (the second family)."""
    windows = board["windows"]
    rows = []
    for name, entry in board["controllers"].items():
        stats = entry.get("windows", {})
        if any("vs_peer" in stats.get(w, {}) for w in windows):
            cells = []
            for w in windows:
                vs = stats[w]["vs_peer"]
                cells.append(f"{vs['diff']:+.4g} {_ci(vs['ci95'])} {vs['verdict']}")
            rows.append(f"| `{name}` | " + " | ".join(cells) + " |")
    if not rows:
        return []
    return [
        "",
        f"Learned controllers minus the peer `dmdc-mpc`, paired per initial condition "
        f"(training seeds against its data seeds; Holm over the {family} comparisons of this "
        "second family):",
        "",
        "| controller | " + " | ".join(f"{w} minus peer" for w in windows) + " |",
        "|---|" + "---|" * len(windows),
        *rows,
    ]


def _gap_cell(stats: dict[str, Any]) -> str:
    """The gap closed of a window's stats, ``‼`` where the controller beats the oracle."""
    if stats.get("gap_closed") is None:
        return "—"
    return f"{stats['gap_closed']:.3g}" + (" ‼" if stats["beats_oracle"] else "")


HEADLINE_COLUMNS = (
    ("oracle†", "oracle"),
    ("zero", "zero"),
    ("P, k = 5", "p"),
    ("P, tuned", "p-tuned"),
    ("LQR, true state†", "lqr-privileged"),
    ("LQR + EKF", "ekf-lqr"),
    ("DMDc + MPC", "dmdc-mpc"),
    ("PPO", "ppo"),
    ("NMPC", "nmpc"),
    ("LMPC", "lmpc"),
    ("LQR, latent", "lqr"),
)
"""The README table's columns after the case and the reference: title, controller."""


def headline_table(data: dict[str, Any]) -> str:
    """The README's headline table: one row per case and learned preset, headline windows.

    A cell is the mean with its verdict against the reference and, where the case has an
    oracle, the gap closed in parentheses.
    """
    lines = [
        "| case | window | reference | learned preset (latent model) | "
        + " | ".join(title for title, _ in HEADLINE_COLUMNS)
        + " |",
        "|---|---|---|---|" + "---|" * len(HEADLINE_COLUMNS),
    ]
    for case, board in data["cases"].items():
        controllers = board["controllers"]
        reference = controllers[board["reference"]]
        presets = list(dict.fromkeys(e["preset"] for e in controllers.values() if "preset" in e))
        for preset in presets or [None]:
            cells = [
                f"`{case}`",
                board["window"],
                f"`{board['reference']}` {_num(reference['mean'])}",
            ]
            if preset is None:
                cells.append("—")
            else:
                kind = next(
                    (
                        e.get("latent_model")
                        for e in controllers.values()
                        if e.get("preset") == preset
                    ),
                    None,
                )
                cells.append(f"`{preset}`" + (f" ({kind})" if kind else ""))
            for _, name in HEADLINE_COLUMNS:
                key = f"{preset}/{name}" if name in LEARNED else name
                entry = controllers.get(key)
                if entry is None or "unavailable" in entry:
                    cells.append("—")
                else:
                    gap = "" if entry.get("gap_closed") is None else f" ({_gap_cell(entry)})"
                    cells.append(_cell(entry, with_ci=False) + gap)
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


README_START = (
    "<!-- leaderboard: the headline table, generated from results/leaderboard/leaderboard.json"
)
README_END = "<!-- /leaderboard -->"


def with_headline(text: str, data: dict[str, Any]) -> str:
    """``text`` (a README) with the block between its leaderboard markers set to the table.

    The block starts at the line beginning with :data:`README_START` and ends at
    :data:`README_END`; everything else is kept as it is.

    Raises
    ------
    ValueError
        If the markers are missing or out of order.
    """
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(
            f"no leaderboard block: put the lines {README_START!r} ... -->' and "
            f"{README_END!r} where the table goes"
        )
    head = text.index("\n", start) + 1  # the marker line stays
    return text[:head] + "\n" + headline_table(data) + "\n" + text[end:]
