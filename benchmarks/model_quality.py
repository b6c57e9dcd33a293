r"""The measuring stick for latent models: how well each predicts the real PDE.

Run on demand, on finished Dyna run directories (default: ``runs/leaderboard/<preset>/seed-0``
of the five presets in :data:`DEFAULT_CASES`)::

    nice -n 19 .venv/bin/python benchmarks/model_quality.py \
        --json results/model-quality.json --markdown reports/model-quality.md

and re-render the Markdown from the JSON alone with ``--from results/model-quality.json``.

**Models.** Per run, latent models of the same latent size, fitted to the same data (the
run's ``buffer.npz``):

- ``recommended``: the deployed sparse model of the recommended preset's run beside it
  (``runs/leaderboard/<preset without -linear-id>/seed-0``: the output-error fit, the same
  training seed and so the same warm-up data, then its own policy's data);
- ``linear-id``: the run's deployed model (``surrogate/``), as loaded: on these presets linear
  system identification (instrumental variables) behind a fixed linear projection;
- ``paper``: the paper's AE+SINDy-C fit, ``Surrogate(...).fit(buffer)`` with the surrogate
  settings of the paper's preset of the run's env (``burgers-fo-k5-paper``,
  ``burgers-po-k5-paper``, their ``-nu001`` variants, ``ns-k5-lat8-paper``) on the run's
  architecture (its latent sizes), then the
  paper's sequential thresholding (0.15, at most 3 rounds). One 100-epoch fit on the final
  buffer, where the paper's Dyna loop warm-starts one per collection as the buffer grows;
- ``paper-dense``: the same fit before thresholding (the paper's thresholding removes every
  term of its fits on these data: reports/burgers-fo-k5-paper/report.md);
- ``dmdc``: :class:`symctl.surrogate.DMDc` (POD + least squares, with the offset of the
  centred coordinates) of rank the run's latent size;
- ``output-error``: :func:`symctl.surrogate.fit_output_error` of a linear latent map behind
  linear autoencoders from the instrumental initialisation, as the presets' fit (the
  conserved coordinate held where the sensors see the whole field);
  ``output-error-quadratic``: the same with the quadratic state terms;
  ``output-error-energy-preserving``: the same with quadratic state terms that keep the
  latent energy (``Architecture(energy_preserving=True)``: advection's structure).

**Held-out data.** Trajectories of the run's evaluation task (:func:`evaluation_task`, the
run's env overrides), ``--trajectories`` per action family, from fresh initial conditions:
trajectory ``i`` of family ``f`` draws its initial condition and sensor noise, and
separately its actions, from the children of child ``i`` of ``SeedSequence(ENTROPY,
spawn_key=(system, f))``, a tag of this benchmark's own (neither the ``dev`` seeds nor the
``test`` set's). Families (bounds: the presets' warm-up box ``[warmup_low, warmup_high]``):

- ``random``: i.i.d. uniform actions in the box, like the presets' warm-up;
- ``smooth``: per actuator a random sum of three sinusoids of 0.5 to 3 periods per
  trajectory, within the box;
- ``closed-loop``: Burgers: the P controller (gain 5) on the noisy sensors; NS: the open loop
  ``3 - 5 t``; both plus uniform noise of a tenth of the box's width either side.

Burgers trajectories run :data:`STEPS` ``["burgers"]`` steps, NS trajectories its episode.

**Errors.** From every start ``t`` in ``0 .. T - 20`` of every trajectory the model is
rolled forward with the true actions and its decoded prediction compared with the
*noise-free* observation: the normalised ``h``-step error, for ``h`` in :data:`HORIZONS`, is
the mean over the starts of :math:`\lVert \hat y_{t+h} - y_{t+h}\rVert^2` divided by the
mean of :math:`\lVert y_s - \bar y\rVert^2` over the family's noise-free observations of
steps :math:`s = 1 .. T` (1: predicting the family's mean; the same denominator for every
horizon, so that a family whose field dies out is not judged by its tiny late spread).
Starts: (a) ``encoded``: the encoding of the one noisy observation at ``t``; (b)
``kalman``: for the deployed model of a run whose policy acts through a Kalman filter
(``observer.npz``), the encoding of the filter's reconstruction at ``t`` (what the run's
model-based controllers are given: the filter started at ``t = 0`` and run on the noisy
observations and the applied actions). The ``paper``, ``paper-dense`` and ``dmdc`` models
were not fitted with an estimator of their own: (a) only. **Reconstruction floor**: the
error of ``decode(encode(y))`` for the noise-free observations of steps ``1 .. T``, same
normalisation, and the decoder's floor ``min_z |decode(z) - y|`` (Gauss-Newton).
**Linearisation** (Burgers): the errors of the exact linearisation at the zero field rolled
from the true full state, a yardstick of how far from linear the trajectories are.

**Control response.** From the zero state (Burgers) or the reference flow's first field
(NS), one step with a unit step on one actuator (Burgers ``+1``; NS the lid ``2 + 1``) minus
one step at the nominal action (Burgers 0, NS the reference lid 2), in the real system (noise
free) and in the model (from the encoding of the start's observation): the change of the
observation's mean and of its first three Fourier modes (Burgers: :math:`\frac1n \sum_s
\Delta_s e^{-2\pi i k \xi_s}` over the sensor positions :math:`\xi_s`) or of its coordinates
on the first three POD modes of the buffer's centred observations (NS). The gain is
:math:`\mathrm{Re}(\hat\Delta / \Delta)` (1: right in size and phase), per actuator; the
tables give its median over the actuators.

JSON (``symctl-model-quality``, version 1; :func:`symctl.results.write_result`)::

    {"format", "format_version", "provenance",
     "settings": {"trajectories", "horizons", "steps", "entropy", "exploration", ...},
     "cases": {case: {"run", "preset", "eval_case", "env_overrides", "latent_size",
                      "observer", "buffer": {"transitions", "warmup"},
                      "trajectories": {family: {"n", "diverged", "steps", "spread": {h}}},
                      "models": {model: {"description", "fit_time_s", "details",
                          "error": {family: {"encoded": {h: e}, "kalman": {h: e} | null}},
                          "reconstruction": {family: e},
                          "response": {"quantities", "per_actuator": [{q: {"true",
                                       "predicted", "gain", "magnitude"}}], "median_gain": {q}}}},
                      "wall_time_s"}}}

A non-finite error (a rollout that left the floating-point range) is written as null.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import result_cli
import torch
from numpy.typing import NDArray

from symctl.config import PRESETS, TrainConfig
from symctl.controllers import make_baseline
from symctl.controllers.physics import burgers_linearisation
from symctl.data import TransitionBuffer
from symctl.envs._base import BatchedPDE, PDETask
from symctl.envs.tasks import BurgersTask
from symctl.evaluation import evaluation_task
from symctl.rl.observer import LinearObserver
from symctl.rl.train import make_surrogate
from symctl.runs import RunInfo, load_buffer, load_observer, load_surrogate, read_run, verify_run
from symctl.surrogate import AESINDyC, DMDc, OutputErrorFit, Surrogate, fit_output_error
from symctl.surrogate.threshold import threshold
from symctl.symbolic.latent_model import LatentModel

Array = NDArray[np.float64]

FORMAT = ("symctl-model-quality", 1)
PRESETS_MEASURED = (
    "burgers-fo-k5-linear-id",
    "burgers-po-k5-linear-id",
    "burgers-fo-nu001-k5-linear-id",
    "burgers-po-nu001-k5-linear-id",
    "ns-k5-linear-id",
)
DEFAULT_CASES = {preset: f"runs/leaderboard/{preset}/seed-0" for preset in PRESETS_MEASURED}
#: The run of the recommended preset beside each case's (same training seed, so the same
#: warm-up data; after it each run collects with its own policy).
DEFAULT_RECOMMENDED = {
    preset: f"runs/leaderboard/{preset.removesuffix('-linear-id')}/seed-0"
    for preset in PRESETS_MEASURED
}
MODELS = (
    "recommended",
    "linear-id",
    "paper",
    "paper-dense",
    "dmdc",
    "output-error",
    "output-error-quadratic",
    "output-error-energy-preserving",
)
NONLINEAR_MODELS = ("output-error-quadratic", "output-error-energy-preserving")
LINEAR_MODELS = ("linear-id", "dmdc", "output-error")  # linear latent maps by construction
FAMILIES = ("random", "smooth", "closed-loop")
HORIZONS = (1, 5, 20)
STEPS = {"burgers": 40}  # NS: its whole episode (199 steps)
ENTROPY = 0x30DE_10A1  # this benchmark's tag of its held-out trajectories
SYSTEMS = {"burgers": 1, "ns": 2}  # the spawn key of each system's trajectories
EXPLORATION = 0.1  # closed-loop noise, either side, as a fraction of the warm-up box's width
N_SINES = 3
PAPER_PRESET = {
    "burgers-fo": "burgers-fo-k5-paper",
    "burgers-po": "burgers-po-k5-paper",
    "burgers-fo-nu001": "burgers-fo-nu001-k5-paper",
    "burgers-po-nu001": "burgers-po-nu001-k5-paper",
    "ns": "ns-k5-lat8-paper",
}
DESCRIPTIONS = {
    "recommended": "the deployed sparse model of the recommended preset's run of the same "
    "training seed (output error, thresholded at every refit; its own buffer: the same "
    "warm-up, then its own policy's data)",
    "linear-id": "the run's deployed model as loaded (surrogate/)",
    "paper": "AE+SINDy-C with the paper preset's surrogate settings on the run's architecture, "
    "one fit of the buffer, then thresholded",
    "paper-dense": "the paper fit before thresholding",
    "dmdc": "DMDc on POD coordinates (least squares, offset of the centred coordinates)",
    "output-error": "output-error fit (symctl.surrogate.fit_output_error) of a linear latent "
    "map behind linear autoencoders, from the instrumental initialisation",
    "output-error-quadratic": "the same with the quadratic state terms in the library",
    "output-error-energy-preserving": "the same with quadratic state terms that keep the latent "
    "energy (Architecture(energy_preserving=True))",
}
FAMILY_DESCRIPTIONS = {
    "random": "i.i.d. uniform actions in the warm-up box",
    "smooth": f"per actuator a random sum of {N_SINES} sinusoids (0.5-3 periods) in the box",
    "closed-loop": "Burgers: P (gain 5) on the noisy sensors; NS: the open loop 3 - 5 t; plus "
    f"uniform noise of {EXPLORATION:g} x the box's width either side",
}


def log(message: str) -> None:
    """Progress to stderr."""
    print(message, file=sys.stderr, flush=True)


# -- models ------------------------------------------------------------------------------------


class Predictor(Protocol):
    """What a latent model is measured through: batched numpy maps."""

    def encode(self, observations: Array) -> Array:
        """Latent states ``(B, r)`` of observations ``(B, n_obs)``."""
        ...

    def decode(self, z: Array) -> Array:
        """Observations ``(B, n_obs)`` of latent states ``(B, r)``."""
        ...

    def step(self, z: Array, u: Array) -> Array:
        """Next latent states ``(B, r)`` under actions ``(B, n_actions)`` (physical units)."""
        ...


class TorchModel:
    """An :class:`AESINDyC` as a :class:`Predictor`, in float64."""

    def __init__(self, model: AESINDyC) -> None:
        self.model = model.double().eval()

    def encode(self, observations: Array) -> Array:
        """Latent states of observations."""
        with torch.no_grad():
            return self.model.encode(_tensor(observations)).numpy()

    def decode(self, z: Array) -> Array:
        """Observations of latent states."""
        with torch.no_grad():
            return self.model.decode(_tensor(z)).numpy()

    def step(self, z: Array, u: Array) -> Array:
        """One step of the latent map on real actions."""
        with torch.no_grad():
            zu = self.model.encode_control(_tensor(u))
            return self.model.latent_step(_tensor(z), zu).numpy()


def _tensor(x: Array) -> torch.Tensor:
    """A float64 tensor copy of ``x`` (buffer columns are read-only)."""
    return torch.tensor(np.asarray(x), dtype=torch.float64)


@dataclass(frozen=True, eq=False)
class Case:
    """A run, its data and the task its models are measured on."""

    name: str
    info: RunInfo
    task: PDETask
    buffer: TransitionBuffer
    deployed: AESINDyC
    observer: LinearObserver | None
    recommended: tuple[AESINDyC, LinearObserver | None, str] | None = None

    @property
    def system(self) -> str:
        """``"burgers"`` or ``"ns"``."""
        return "ns" if self.info.config.env == "ns" else "burgers"

    @property
    def latent_size(self) -> int:
        """The deployed model's latent state dimension."""
        return self.deployed.architecture.n_latent_state


def _read_deployed(path: Path) -> tuple[RunInfo, AESINDyC, LinearObserver | None]:
    """A Dyna run's config, deployed model and filter, verified against its manifest."""
    manifest = verify_run(path, only=["buffer.npz", "surrogate", "metrics.json"])
    if "observer.npz" in manifest.files:
        verify_run(path, only=["observer.npz"])
    info = read_run(path, verify=False)
    if info.config.method != "dyna":
        raise SystemExit(f"{path} is a model-free run: it has no buffer or latent model")
    observer = load_observer(path, verify=False) if info.config.ppo.observer else None
    return info, load_surrogate(path, verify=False), observer


def load_case(name: str, directory: str | Path, recommended: str | Path | None = None) -> Case:
    """Read what the benchmark needs of a run (and of the recommended run beside it)."""
    path = Path(directory)
    info, deployed, observer = _read_deployed(path)
    overrides = {k: v for k, v in info.config.env_overrides.items() if k != "episode_steps"}
    task = evaluation_task(info.config.eval_case, **overrides)
    beside = None
    if recommended is not None and not Path(recommended).is_dir():
        log(f"{name}: no run at {recommended}; the recommended model is not measured")
    if recommended is not None and Path(recommended).is_dir():
        other, model, filt = _read_deployed(Path(recommended))
        if (other.config.eval_case, other.config.env_overrides) != (
            info.config.eval_case,
            info.config.env_overrides,
        ):
            raise SystemExit(f"{recommended} is a run of another case than {path}")
        beside = (model, filt, str(recommended))
    buffer = load_buffer(path, verify=False)
    return Case(name, info, task, buffer, deployed, observer, beside)


def describe(model: AESINDyC) -> dict[str, Any]:
    """Active terms, whether the latent map is linear, and the autoencoders' activation."""
    latent = LatentModel.from_model(model)
    degrees = np.asarray(latent.exponents).sum(axis=1)
    active = np.any(np.asarray(latent.coefficients) != 0, axis=1)
    return {
        "active_terms": latent.active_terms,
        "linear_latent_map": bool(np.all(degrees[active] <= 1)),
        "activation": model.architecture.activation,
    }


def paper_config(case: Case) -> TrainConfig:
    """The paper preset of the run's env, its surrogate on the run's architecture."""
    nu001 = case.info.config.env_overrides.get("nu") == 0.01
    key = case.info.config.eval_case + ("-nu001" if nu001 else "")
    paper = PRESETS[PAPER_PRESET[key]]
    surrogate = dataclasses.replace(
        paper.surrogate, architecture=case.info.config.surrogate.architecture
    )
    return dataclasses.replace(paper, surrogate=surrogate)


Fitted = tuple[Predictor, dict[str, Any], float]  # the model, its details, its fit time (s)


def fit_paper(case: Case) -> dict[str, Fitted]:
    """The paper's AE+SINDy-C fit of the run's buffer: dense, and thresholded as its loop ends."""
    config = paper_config(case)
    tic = time.perf_counter()
    surrogate = make_surrogate(config, case.info.seed).fit(case.buffer)
    dense = copy.deepcopy(surrogate.model_)
    fit_time = time.perf_counter() - tic
    result = threshold(
        surrogate, case.buffer, config.surrogate.threshold, config.surrogate.threshold_rounds
    )
    common = {"preset": config.name, "surrogate": dataclasses.asdict(config.surrogate)}
    sparse = {
        **common,
        **describe(surrogate.model_),
        "held_out_one_step_error": result.one_step_error_after,
        "held_out_rollout_error": result.rollout_error_after,
        "threshold_rounds": result.rounds,
    }
    full = {
        **common,
        **describe(dense),
        "held_out_one_step_error": result.one_step_error_before,
        "held_out_rollout_error": result.rollout_error_before,
    }
    return {
        "paper": (TorchModel(surrogate.model_), sparse, time.perf_counter() - tic),
        "paper-dense": (TorchModel(dense), full, fit_time),
    }


def instrumental_start(case: Case, degree: int, energy_preserving: bool = False) -> AESINDyC:
    """The instrumental initialisation of the run's buffer that the output-error fits start from.

    Linear autoencoders of the run's latent sizes, a library of the given state degree
    (energy-preserving quadratic terms with ``energy_preserving``).
    """
    arch = dataclasses.replace(
        case.deployed.architecture,
        activation="identity",
        hidden_state=case.deployed.architecture.n_latent_state,
        hidden_control=case.deployed.architecture.n_latent_control,
        state_degree=degree,
        control_degree=1,
        cross_terms=False,
        energy_preserving=energy_preserving,
    )
    surrogate = Surrogate(arch, init="instrumental", epochs=0, warm_start_refits=False)
    return surrogate.fit(case.buffer).model_


def holds_mean(case: Case) -> bool:
    """Whether the presets' output-error fit holds the case's conserved coordinate.

    ``OutputErrorFit.hold_mean``: with a conserved mean, where the sensors see every grid
    point (``symctl.rl.make_surrogate`` decides the same from the config).
    """
    full = isinstance(case.task, BurgersTask) and case.task.full_field
    return bool(case.deployed.architecture.conserved_mean and full)


def fit_by_output_error(case: Case, degree: int, energy_preserving: bool = False) -> Fitted:
    """The output-error fit of the buffer from :func:`instrumental_start`, as the presets'."""
    tic = time.perf_counter()
    model = instrumental_start(case, degree, energy_preserving)
    settings = OutputErrorFit(hold_mean=holds_mean(case))
    result = fit_output_error(model, case.buffer, settings=settings)
    details = {
        **describe(model),
        "settings": dataclasses.asdict(settings),
        "windows": result.windows,
        "output_error": result.output_error,
        "encoder_error": result.encoder_error,
        "diverged_iteration": result.diverged_iteration,
    }
    return TorchModel(model), details, time.perf_counter() - tic


def build_models(case: Case) -> dict[str, Fitted]:
    """Every model of :data:`MODELS`: the model, its details and its fit time (s)."""
    models: dict[str, Fitted] = {
        "linear-id": (TorchModel(case.deployed), describe(case.deployed), 0.0),
        **fit_paper(case),
    }
    if case.recommended is not None:
        model, _, run = case.recommended
        models["recommended"] = (TorchModel(model), {**describe(model), "run": run}, 0.0)
    tic = time.perf_counter()
    dmdc = DMDc.from_buffer(case.buffer, case.latent_size)
    models["dmdc"] = (dmdc, dmdc.to_dict(), time.perf_counter() - tic)
    models["output-error"] = fit_by_output_error(case, 1)
    models["output-error-quadratic"] = fit_by_output_error(case, 2)
    models["output-error-energy-preserving"] = fit_by_output_error(case, 2, True)
    return {name: models[name] for name in MODELS if name in models}


# -- held-out trajectories ---------------------------------------------------------------------


@dataclass(frozen=True)
class Trajectories:
    """Held-out trajectories of one action family (the diverged ones dropped).

    Attributes
    ----------
    noisy, clean : ndarray, shape (N, T + 1, n_obs)
        The observations as the sensors gave them, and noise-free.
    states : ndarray, shape (N, T + 1, *state_shape)
        The full states.
    actions : ndarray, shape (N, T, n_actions)
        The applied actions (clipped to the bounds).
    diverged : int
        Trajectories that diverged and were dropped.
    """

    noisy: Array
    clean: Array
    states: Array
    actions: Array
    diverged: int


Policy = Callable[[int, Array], Array]  # (step, noisy observations (N, n_obs)) -> actions


def _box(case: Case) -> tuple[float, float]:
    return case.info.config.warmup_low, case.info.config.warmup_high


def _smooth(case: Case, rngs: Sequence[np.random.Generator], steps: int) -> Policy:
    """Per trajectory and actuator a random sum of sinusoids inside the warm-up box."""
    low, high = _box(case)
    centre, half = (low + high) / 2, (high - low) / 2
    n_u, t = case.task.n_actions, np.arange(steps)
    signals = []
    for rng in rngs:
        periods = rng.uniform(0.5, 3.0, (n_u, N_SINES))
        phases = rng.uniform(0.0, 2 * np.pi, (n_u, N_SINES))
        weights = rng.uniform(0.0, 1.0, (n_u, N_SINES))
        weights /= weights.sum(axis=1, keepdims=True)
        amplitude = half * rng.uniform(0.5, 1.0, (n_u, 1))
        waves = np.sin(2 * np.pi * periods[..., None] * t / steps + phases[..., None])
        signals.append(centre + amplitude * np.einsum("ij,ijt->it", weights, waves))
    table = np.stack(signals).transpose(2, 0, 1)  # (steps, N, n_u)
    return lambda k, obs: table[k]


def _closed_loop(case: Case, rngs: Sequence[np.random.Generator]) -> Policy:
    """P on the noisy sensors (Burgers) or the open loop 3 - 5 t (NS), plus uniform noise."""
    low, high = _box(case)
    width, n_u = EXPLORATION * (high - low), case.task.n_actions

    def noise() -> Array:
        return np.stack([rng.uniform(-width, width, n_u) for rng in rngs])

    if case.system == "ns":
        dt = case.task.solver.dt  # type: ignore[attr-defined]
        return lambda k, obs: 3.0 - 5.0 * k * dt + noise()
    p = make_baseline("p", case.task)
    return lambda k, obs: np.asarray(p.predict(obs)[0]) + noise()


def family_policy(
    family: str, case: Case, rngs: Sequence[np.random.Generator], steps: int
) -> Policy:
    """The action source of one family, one generator per trajectory."""
    if family == "random":
        low, high = _box(case)
        n_u = case.task.n_actions
        return lambda k, obs: np.stack([rng.uniform(low, high, n_u) for rng in rngs])
    if family == "smooth":
        return _smooth(case, rngs, steps)
    if family == "closed-loop":
        return _closed_loop(case, rngs)
    raise ValueError(f"unknown action family {family!r}; known: {', '.join(FAMILIES)}")


def trajectory_steps(case: Case) -> int:
    """Steps of a held-out trajectory: :data:`STEPS`, or the task's episode."""
    return STEPS.get(case.system, case.task.episode_steps)


def generators(system: str, family: str, n: int) -> tuple[list, list]:
    """Per trajectory the generator of the env (state, noise) and that of the actions."""
    root = np.random.SeedSequence(ENTROPY, spawn_key=(SYSTEMS[system], FAMILIES.index(family)))
    pairs = [child.spawn(2) for child in root.spawn(n)]
    env = [np.random.Generator(np.random.PCG64(a)) for a, _ in pairs]
    act = [np.random.Generator(np.random.PCG64(b)) for _, b in pairs]
    return env, act


def simulate(case: Case, family: str, n: int) -> Trajectories:
    """``n`` held-out trajectories of one family on the real env."""
    task, steps = case.task, trajectory_steps(case)
    env_rngs, act_rngs = generators(case.system, family, n)
    policy = family_policy(family, case, act_rngs, steps)
    batch = BatchedPDE(task, n)
    batch.rngs = env_rngs
    noisy = np.empty((n, steps + 1, task.n_obs))
    clean = np.empty_like(noisy)
    states = np.empty((n, steps + 1, *task.state_shape))
    actions = np.zeros((n, steps, task.n_actions))
    noisy[:, 0], clean[:, 0] = batch.reset(), task.observe(batch.states)
    states[:, 0] = batch.states
    alive = np.ones(n, bool)
    for k in range(steps):
        u = np.clip(policy(k, noisy[:, k]), task.action_low, task.action_high)
        rows = np.flatnonzero(alive)
        out = batch.step(u[rows], rows)
        actions[:, k] = u
        noisy[:, k + 1], clean[:, k + 1] = noisy[:, k], clean[:, k]  # (dead rows: held)
        states[:, k + 1] = states[:, k]
        noisy[rows, k + 1], clean[rows, k + 1] = out["obs"], task.observe(batch.states[rows])
        states[rows, k + 1] = batch.states[rows]
        alive[rows[out["diverged"]]] = False
    return Trajectories(
        noisy[alive], clean[alive], states[alive], actions[alive], int((~alive).sum())
    )


def kalman_reconstruction(observer: LinearObserver, data: Trajectories) -> Array:
    """The filter's reconstruction of every observation ``(N, T + 1, n_obs)``.

    Started at ``t = 0`` on the noisy observation, advanced by the applied action and the
    next noisy observation, as the run's controllers run it.
    """
    state = observer.start(data.noisy[:, 0])
    out = np.empty_like(data.noisy)
    out[:, 0] = observer.reconstruct(state[0])
    for k in range(data.actions.shape[1]):
        state = observer.advance(state, data.actions[:, k], data.noisy[:, k + 1])
        out[:, k + 1] = observer.reconstruct(state[0])
    return out


# -- measures ----------------------------------------------------------------------------------


def spread(target: Array) -> float:
    """``mean |target - mean(target)|^2`` over rows."""
    return float(np.mean(np.sum((target - target.mean(axis=0)) ** 2, axis=1)))


def family_spread(data: Trajectories) -> float:
    """The spread of a family's noise-free observations of steps ``1 .. T``.

    Every error's denominator: the same for every horizon and for the floors.
    """
    return spread(data.clean[:, 1:].reshape(-1, data.clean.shape[2]))


def normalised_error(target: Array, prediction: Array, scale: float) -> float:
    """``mean |prediction - target|^2 / scale`` over rows (infinite if not finite)."""
    if not np.all(np.isfinite(prediction)):
        return float("inf")
    return float(np.mean(np.sum((prediction - target) ** 2, axis=1)) / max(scale, 1e-300))


def starts_of(data: Trajectories) -> NDArray[np.int64]:
    """The start steps ``0 .. T - max(HORIZONS)`` shared by every horizon."""
    return np.arange(data.actions.shape[1] - max(HORIZONS) + 1)


def targets(data: Trajectories, h: int) -> Array:
    """The noise-free observations ``h`` steps after every start, rows ``(N * S, n_obs)``."""
    return data.clean[:, starts_of(data) + h].reshape(-1, data.clean.shape[2])


def horizon_errors(model: Predictor, start_obs: Array, data: Trajectories) -> dict[str, float]:
    """Normalised ``h``-step errors from the encoded ``start_obs[:, t]`` of every start ``t``."""
    starts, n_obs = starts_of(data), data.clean.shape[2]
    n_u = data.actions.shape[2]
    errors: dict[str, float] = {}
    scale = family_spread(data)
    with np.errstate(all="ignore"):
        z = model.encode(start_obs[:, starts].reshape(-1, n_obs))
        for k in range(1, max(HORIZONS) + 1):
            if np.all(np.isfinite(z)):  # (a rollout that blew up stays blown up)
                z = model.step(z, data.actions[:, starts + k - 1].reshape(-1, n_u))
            if k in HORIZONS:
                blown = not np.all(np.isfinite(z))
                errors[str(k)] = (
                    float("inf")
                    if blown
                    else normalised_error(targets(data, k), model.decode(z), scale)
                )
    return errors


def reconstruction_floor(model: Predictor, data: Trajectories) -> float:
    """The error of ``decode(encode(y))`` on the noise-free observations of steps ``1 .. T``."""
    y = data.clean[:, 1:].reshape(-1, data.clean.shape[2])
    return normalised_error(y, model.decode(model.encode(y)), family_spread(data))


def decoder_floor(model: Predictor, data: Trajectories, iterations: int = 10) -> float:
    """The error of the best decoded state, ``min_z |decode(z) - y|``.

    For the noise-free observations of steps ``1 .. T``: what the decoder's range allows,
    whatever the encoder.

    Gauss-Newton from ``encode(y)`` with finite-difference Jacobians (exact in one step for
    an affine decoder).
    """
    y = data.clean[:, 1:].reshape(-1, data.clean.shape[2])
    z = model.encode(y)
    best = model.decode(z)
    eps = 1e-6 * max(float(np.abs(z).max()), 1.0)
    for _ in range(iterations):
        base = model.decode(z)
        jac = np.stack(
            [(model.decode(z + eps * e) - base) / eps for e in np.eye(z.shape[1])], axis=2
        )  # (B, n_obs, r)
        normal = np.einsum("bor,bos->brs", jac, jac) + 1e-12 * np.eye(z.shape[1])
        z = z + np.linalg.solve(normal, np.einsum("bor,bo->br", jac, y - base)[..., None])[..., 0]
        decoded = model.decode(z)
        better = np.sum((decoded - y) ** 2, 1) < np.sum((best - y) ** 2, 1)  # (undamped steps
        best[better] = decoded[better]  # can overshoot: each row keeps its best iterate)
    return normalised_error(y, best, family_spread(data))


def linear_pde_errors(case: Case, data: Trajectories) -> dict[str, float] | None:
    """Burgers: the h-step errors of the exact linearisation at the zero field.

    The forced heat equation (:func:`~symctl.controllers.physics.burgers_linearisation`)
    rolled from the *true full state*, for reference: how far from linear the trajectories
    are. (A linear model fitted to data can do somewhat better than the tangent linearisation
    where the nonlinearity matters: a yardstick, not a bound.) None for NS.
    """
    if case.system == "ns":
        return None
    lin = burgers_linearisation(case.task)
    starts, scale = starts_of(data), family_spread(data)
    x = data.states[:, starts].reshape(-1, data.states.shape[2])
    errors = {}
    for k in range(1, max(HORIZONS) + 1):
        u = data.actions[:, starts + k - 1].reshape(-1, data.actions.shape[2])
        x = x @ lin.A.T + u @ lin.B.T
        if k in HORIZONS:
            errors[str(k)] = normalised_error(targets(data, k), x @ lin.C.T, scale)
    return errors


# -- control response --------------------------------------------------------------------------


@dataclass(frozen=True)
class ResponseSetup:
    """The start, the nominal and stepped actions, and the quantities of a response."""

    state: Array  # one full state
    nominal: Array  # (n_actions,)
    steps: Array  # (n_actions, n_actions): row i, actuator i stepped
    quantities: tuple[str, ...]
    measure: Callable[[Array], NDArray[np.complex128]]  # (B, n_obs) changes -> (B, q)


def response_setup(case: Case) -> ResponseSetup:
    """Burgers: zero state, unit steps, mean and Fourier modes; NS: the reference's start."""
    task, n_u = case.task, case.task.n_actions
    if case.system == "ns":
        velocity = task.velocity_ref[0]  # type: ignore[attr-defined]
        state = np.concatenate([velocity, np.zeros((*velocity.shape[:2], 1))], axis=-1)
        nominal = np.full(n_u, float(task.action_ref))  # type: ignore[attr-defined]
        x = case.buffer.observations
        pod = np.linalg.svd((x - x.mean(axis=0)).T, full_matrices=False)[0][:, :3]

        def measure_ns(delta: Array) -> NDArray[np.complex128]:
            return np.c_[delta.mean(axis=1), delta @ pod].astype(np.complex128)

        names = ("mean", "pod 1", "pod 2", "pod 3")
        return ResponseSetup(state, nominal, nominal + np.eye(n_u), names, measure_ns)
    positions = task.sensors / task.state_shape[0]  # type: ignore[attr-defined]
    modes = np.exp(-2j * np.pi * np.outer(positions, np.arange(1, 4))) / len(positions)

    def measure_burgers(delta: Array) -> NDArray[np.complex128]:
        return np.c_[delta.mean(axis=1), delta @ modes]

    names = ("mean", "mode 1", "mode 2", "mode 3")
    state = np.zeros(task.state_shape)
    return ResponseSetup(state, np.zeros(n_u), np.eye(n_u), names, measure_burgers)


def true_response(case: Case, setup: ResponseSetup) -> NDArray[np.complex128]:
    """The real system's change per stepped actuator, ``(n_actions, q)``, noise free."""
    actions = np.vstack([setup.nominal, setup.steps])
    batch = BatchedPDE(case.task, len(actions))
    batch.reset(initial_state=setup.state)
    batch.step(actions)
    y = case.task.observe(batch.states)
    return setup.measure(y[1:] - y[0])


def model_response(model: Predictor, case: Case, setup: ResponseSetup) -> NDArray[np.complex128]:
    """The model's change per stepped actuator from the encoded start, ``(n_actions, q)``."""
    actions = np.vstack([setup.nominal, setup.steps])
    start = case.task.observe(setup.state[None])
    z = np.repeat(model.encode(start), len(actions), axis=0)
    y = model.decode(model.step(z, actions))
    return setup.measure(y[1:] - y[0])


def response(
    predicted: NDArray[np.complex128], truth: NDArray[np.complex128], names: tuple[str, ...]
) -> dict[str, Any]:
    """Per actuator and quantity the values, the gain ``Re(p / t)`` and ``|p / t|``."""
    tiny = 1e-12 * max(float(np.abs(truth).max()), 1e-300)
    rows = []
    for p_row, t_row in zip(predicted, truth, strict=True):
        row = {}
        for name, p, t in zip(names, p_row, t_row, strict=True):
            ratio = p / t if abs(t) > tiny and np.isfinite(p) else None
            row[name] = {
                "true": [float(t.real), float(t.imag)],
                "predicted": [float(p.real), float(p.imag)],
                "gain": None if ratio is None else float(ratio.real),
                "magnitude": None if ratio is None else float(abs(ratio)),
            }
        rows.append(row)
    median = {}
    for name in names:
        gains = [r[name]["gain"] for r in rows if r[name]["gain"] is not None]
        median[name] = float(np.median(gains)) if gains else None
    return {"quantities": list(names), "per_actuator": rows, "median_gain": median}


# -- one case ----------------------------------------------------------------------------------


def finite(value: Any) -> Any:
    """``value`` with non-finite floats as None (JSON has neither NaN nor infinity)."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def measure_case(
    name: str, directory: str | Path, n: int, recommended: str | Path | None = None
) -> dict[str, Any]:
    """Every measure of every model on one run (and the recommended run's model beside it)."""
    tic = time.perf_counter()
    case = load_case(name, directory, recommended)
    log(f"{name}: latent size {case.latent_size}, {len(case.buffer)} transitions; fitting")
    models = build_models(case)
    log(f"{name}: paper fit {models['paper'][2]:.1f} s; simulating {n} trajectories per family")
    data = {family: simulate(case, family, n) for family in FAMILIES}
    filters = {
        "linear-id": case.observer,
        "recommended": None if case.recommended is None else case.recommended[1],
    }
    kalman = {
        m: {f: kalman_reconstruction(o, d) for f, d in data.items()}
        for m, o in filters.items()
        if o is not None
    }
    setup = response_setup(case)
    truth = true_response(case, setup)
    results: dict[str, Any] = {}
    for model_name, (model, details, fit_time) in models.items():
        errors = {}
        for family, d in data.items():
            errors[family] = {
                "encoded": horizon_errors(model, d.noisy, d),
                "kalman": None
                if model_name not in kalman
                else horizon_errors(model, kalman[model_name][family], d),
            }
        results[model_name] = {
            "description": DESCRIPTIONS[model_name],
            "fit_time_s": fit_time,
            "details": details,
            "error": errors,
            "reconstruction": {f: reconstruction_floor(model, d) for f, d in data.items()},
            "decoder_floor": {f: decoder_floor(model, d) for f, d in data.items()},
            "response": response(model_response(model, case, setup), truth, setup.quantities),
        }
        log(f"{name}: {model_name} measured")
    return finite(
        {
            "run": str(directory),
            "preset": case.info.config.name,
            "eval_case": case.info.config.eval_case,
            "env_overrides": case.info.config.env_overrides,
            "latent_size": case.latent_size,
            "observer": case.observer is not None,
            "buffer": {"transitions": len(case.buffer), "warmup": case.buffer.n_warmup},
            "trajectories": {
                family: {
                    "n": len(d.clean),
                    "diverged": d.diverged,
                    "steps": d.actions.shape[1],
                    "starts": len(starts_of(d)),
                    "spread": {str(h): spread(targets(d, h)) for h in HORIZONS},
                    "family_spread": family_spread(d),
                }
                for family, d in data.items()
            },
            "linear_pde": {family: linear_pde_errors(case, d) for family, d in data.items()},
            "models": results,
            "wall_time_s": time.perf_counter() - tic,
        }
    )


# -- Markdown ----------------------------------------------------------------------------------


def _cell(value: float | None, digits: int = 3) -> str:
    return "∞" if value is None else f"{value:.{digits}g}"


def _error_table(data: dict[str, Any], start: str) -> list[str]:
    """One row per case and model: the ``start`` errors of every family and horizon."""
    head = " | ".join(f"{f} h={h}" for f in FAMILIES for h in HORIZONS)
    lines = [f"| case | model | {head} |", "|---|---|" + "---:|" * len(FAMILIES) * len(HORIZONS)]
    for case, entry in data["cases"].items():
        for model, m in entry["models"].items():
            blocks = [m["error"][f][start] for f in FAMILIES]
            if any(b is None for b in blocks):
                continue
            cells = " | ".join(_cell(b[str(h)]) for b in blocks for h in HORIZONS)
            lines.append(f"| `{case}` | {model} | {cells} |")
    if len(lines) == 2:
        lines.append("| (none) |" + " |" * (1 + len(FAMILIES) * len(HORIZONS)))
    return lines


def _floor_table(data: dict[str, Any]) -> list[str]:
    lines = [
        "| case | model | " + " | ".join(FAMILIES) + " | fit time (s) | details |",
        "|---|---|" + "---:|" * len(FAMILIES) + "---:|---|",
    ]
    for case, entry in data["cases"].items():
        for model, m in entry["models"].items():
            floors = m.get("decoder_floor", {})
            cells = " | ".join(
                _cell(m["reconstruction"][f]) + _floor_cell(floors.get(f), m["reconstruction"][f])
                for f in FAMILIES
            )
            d = m["details"]
            if "active_terms" in d:
                kind = "linear" if d["linear_latent_map"] else "nonlinear"
                detail = f"{d['active_terms']} active terms ({kind}), {d['activation']} AE"
                if d.get("diverged_iteration") is not None:
                    detail += (
                        f"; stopped at iteration {d['diverged_iteration']} of "
                        f"{d['settings']['iterations']} (the loss left the floating-point "
                        "range; the iterate before it is kept)"
                    )
            else:
                detail = f"POD energy {d['energy']:.4f}, rms residual {d['residual']:.3g}"
            lines.append(f"| `{case}` | {model} | {cells} | {m['fit_time_s']:.1f} | {detail} |")
    return lines


def _floor_cell(decoder: float | None, reconstruction: float | None) -> str:
    """The decoder's floor in brackets, "(-)" where Gauss-Newton did not improve on it.

    (Results written before each row kept its best iterate can hold such a floor.)
    """
    if decoder is None:
        return ""
    if reconstruction is not None and decoder > reconstruction * (1 + 1e-6):
        return " (-)"
    return f" ({_cell(decoder)})"


def _linear_pde_table(data: dict[str, Any]) -> list[str]:
    head = " | ".join(f"{f} h={h}" for f in FAMILIES for h in HORIZONS)
    lines = [f"| case | {head} |", "|---|" + "---:|" * len(FAMILIES) * len(HORIZONS)]
    for case, entry in data["cases"].items():
        blocks = [entry.get("linear_pde", {}).get(f) for f in FAMILIES]
        if any(b is None for b in blocks):
            continue
        cells = " | ".join(_cell(b[str(h)]) for b in blocks for h in HORIZONS)
        lines.append(f"| `{case}` | {cells} |")
    return lines


def _twenty(models: dict[str, Any], name: str, family: str, start: str = "encoded") -> Any:
    """A model's 20-step error on a family from a start (None: diverged or not measured)."""
    return (models[name]["error"][family].get(start) or {}).get("20")


def _best(
    models: dict[str, Any], names: Sequence[str], family: str, start: str = "encoded"
) -> tuple[str, float] | None:
    """The model of ``names`` with the smallest finite 20-step error, and that error."""
    errors = {m: _twenty(models, m, family, start) for m in names if m in models}
    finite = {m: e for m, e in errors.items() if e is not None}
    if not finite:
        return None
    best = min(finite, key=finite.__getitem__)
    return best, finite[best]


def _ratio(value: float) -> str:
    """Two decimals, or three digits and an exponent for a rollout that blew up."""
    return f"{value:.2f}" if abs(value) < 1e3 else f"{value:.2e}"


def _ratio_table(data: dict[str, Any]) -> list[str]:
    lines = [
        "| case | model | " + " | ".join(FAMILIES) + " |",
        "|---|---|" + "---:|" * len(FAMILIES),
    ]
    for case, entry in data["cases"].items():
        models = entry["models"]
        for name in NONLINEAR_MODELS:
            if name not in models:
                continue
            cells = []
            for f in FAMILIES:
                nonlinear = _twenty(models, name, f)
                found = _best(models, LINEAR_MODELS, f)
                if found is None or nonlinear is None:
                    cells.append("∞" if nonlinear is None else "-")
                    continue
                cells.append(f"{_ratio(nonlinear / found[1])} (vs {found[0]})")
            lines.append(f"| `{case}` | {name} | " + " | ".join(cells) + " |")
    return lines


def target_table(data: dict[str, Any]) -> list[str]:
    """The recommended run's 20-step error over the best earlier linear model's."""
    lines = [
        "| case | start | " + " | ".join(FAMILIES) + " |",
        "|---|---|" + "---:|" * len(FAMILIES),
    ]
    for case, entry in data["cases"].items():
        models = entry["models"]
        if "recommended" not in models:
            continue
        for start in ("encoded", "kalman"):
            cells = []
            for f in FAMILIES:
                mine = _twenty(models, "recommended", f, start)
                found = _best(models, ("linear-id", "dmdc"), f, start)
                if mine is None or found is None:
                    cells.append("-")
                    continue
                best, theirs = found
                cells.append(f"{mine:.3g} / {theirs:.3g} = {_ratio(mine / theirs)} ({best})")
            lines.append(f"| `{case}` | {start} | " + " | ".join(cells) + " |")
    return lines


def _response_table(data: dict[str, Any]) -> list[str]:
    lines = [
        "| case | model | mean | mode / POD 1 | mode / POD 2 | mode / POD 3 |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for case, entry in data["cases"].items():
        for model, m in entry["models"].items():
            r = m["response"]
            cells = " | ".join(_gain_cell(r, q) for q in r["quantities"])
            lines.append(f"| `{case}` | {model} | {cells} |")
    return lines


def _gain_cell(response: dict[str, Any], quantity: str) -> str:
    """The median gain over the actuators, with their range where there are several."""
    median = response["median_gain"][quantity]
    if median is None:
        return "n/a"
    gains = [
        a[quantity]["gain"] for a in response["per_actuator"] if a[quantity]["gain"] is not None
    ]
    if len(gains) < 2:
        return f"{median:.3g}"
    return f"{median:.3g} ({min(gains):.2g} … {max(gains):.2g})"


def markdown(data: dict[str, Any]) -> str:
    """The report, from the JSON :func:`measure_case` results alone."""
    prov, settings = data["provenance"], data["settings"]
    source = settings.get("json", "results/model-quality.json")
    lines = [
        f"<!-- generated by `{prov['command']}`; re-render from the JSON with "
        f"`python benchmarks/model_quality.py --from {source} --markdown <this file>` -->",
        "",
        "# Latent model quality on the real PDE",
        "",
        "How well latent models of the same latent size, fitted to the same run's buffer, "
        "predict the real system (`benchmarks/model_quality.py`; its docstring defines every "
        "measure). `linear-id`: the run's deployed model; `paper`: the paper's AE+SINDy-C "
        "fit of the buffer, thresholded as the paper's loop ends; `paper-dense`: the same fit "
        "before thresholding; `dmdc`: DMDc on POD coordinates; `output-error`: the "
        "output-error fit (every window's initial latent state estimated with the model) of a "
        "linear latent map behind linear autoencoders; `output-error-quadratic`: the same with "
        "quadratic state terms; `output-error-energy-preserving`: the same with quadratic state "
        "terms that keep the latent energy, as advection does. "
        f"{settings['trajectories']} held-out trajectories per action family "
        f"({', '.join(f'{k}: {v}' for k, v in settings['families'].items())}), "
        f"fresh initial conditions (`SeedSequence({settings['entropy']:#x})`).",
        "",
        "Errors are normalised h-step errors against the noise-free observation: the mean "
        "squared error over the starts divided by the spread of the family's noise-free "
        "observations of steps 1 .. T (one denominator for every horizon and floor; 1 is "
        "predicting the family's mean, ∞ a rollout that left the floating-point range).",
        "",
        "## How far from linear the trajectories are",
        "",
        "Burgers: the exact linearisation at the zero field (the forced heat equation) rolled "
        "from the true full state, for reference. It is a yardstick, not a bound (a linear "
        "model fitted to data can do somewhat better than the tangent linearisation where the "
        "nonlinearity matters), but its size says how much of an error nonlinear latent terms "
        "could address at all. (NS: not measured.)",
        "",
        *_linear_pde_table(data),
        "",
        "## The recommended model against the earlier linear ones (20 steps)",
        "",
        "The deployed sparse model of the recommended preset's run (`recommended`) over the "
        "best of `linear-id` and `dmdc` (same latent size; `dmdc` on the linear-id run's "
        "buffer, the recommended model on its own run's): its 20-step error / theirs = the "
        "ratio (which model is the best), from one noisy observation (`encoded`) and from "
        "each run's own Kalman filter (`kalman`; `dmdc` has none).",
        "",
        *target_table(data),
        "",
        "## Nonlinear against linear (20 steps, from one noisy observation)",
        "",
        "Per family, the 20-step error of each nonlinear output-error model over the best of "
        f"the linear models ({', '.join(LINEAR_MODELS)}) of the same latent size and data, and "
        "which linear model that is.",
        "",
        *_ratio_table(data),
        "",
        "## From one encoded noisy observation",
        "",
        *_error_table(data, "encoded"),
        "",
        "## From the run's Kalman estimate",
        "",
        "The deployed models of runs whose policy acts through a filter (`linear-id`, "
        "`recommended`), started from the encoding of their own filter's reconstruction (what "
        "the run's model-based controllers see). The other models have no estimator of their "
        "own: they are measured from the encoded observation only.",
        "",
        *_error_table(data, "kalman"),
        "",
        "## Reconstruction floor",
        "",
        "`decode(encode(y))` of the noise-free observations (the autoencoder's floor; an "
        "encoder fitted to noisy data shrinks its codes, which raises it), and in brackets "
        "`min_z |decode(z) - y|` (the decoder's: no rollout does better on average; -: "
        "Gauss-Newton did not improve on the encoder's point), same normalisation.",
        "",
        *_floor_table(data),
        "",
        "## Control response",
        "",
        "One step with a unit step of each actuator minus one at the nominal action, from the "
        "zero state (Burgers) or the reference flow's first field (NS): the model's change of "
        "the observation's mean and first three Fourier modes (Burgers) or POD coordinates "
        "(NS) as a share of the real one, Re(predicted / true), median over the actuators "
        "(in brackets their range; 1: right).",
        "",
        *_response_table(data),
        "",
        "## Cases",
        "",
        "| case | run | latent size | observer | buffer (warm-up) | trajectories kept "
        "(diverged) | steps, starts | wall time (s) |",
        "|---|---|---:|---|---:|---|---|---:|",
    ]
    for case, e in data["cases"].items():
        kept = ", ".join(f"{f} {t['n']} ({t['diverged']})" for f, t in e["trajectories"].items())
        first = e["trajectories"][FAMILIES[0]]
        lines.append(
            f"| `{case}` | `{e['run']}` | {e['latent_size']} | "
            f"{'yes' if e['observer'] else 'no'} | {e['buffer']['transitions']} "
            f"({e['buffer']['warmup']}) | {kept} | {first['steps']}, {first['starts']} | "
            f"{e['wall_time_s']:.0f} |"
        )
    return "\n".join(lines) + "\n"


# -- command line ------------------------------------------------------------------------------


def _run_overrides(values: Sequence[str]) -> dict[str, str]:
    out = {}
    for value in values:
        name, sep, directory = value.partition("=")
        if not sep or not name or not directory:
            raise SystemExit(f"--runs takes CASE=DIR, got {value!r}")
        out[name] = directory
    return out


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """Every case's measurements, and the settings."""
    if args.trajectories < 1:
        raise SystemExit(f"--trajectories must be >= 1, got {args.trajectories}")
    runs = {**DEFAULT_CASES, **_run_overrides(args.runs)}
    names = list(runs) if args.cases is None else args.cases
    unknown = [c for c in names if c not in runs]
    if unknown:
        raise SystemExit(f"unknown cases {unknown}; known: {', '.join(runs)}")
    cases = {}
    for name in names:
        log(f"== {name} ({runs[name]})")
        beside = DEFAULT_RECOMMENDED.get(name) if runs[name] == DEFAULT_CASES.get(name) else None
        cases[name] = measure_case(name, runs[name], args.trajectories, beside)
    settings = {
        "trajectories": args.trajectories,
        "horizons": list(HORIZONS),
        "steps": {"burgers": STEPS["burgers"], "ns": "the task's episode"},
        "entropy": ENTROPY,
        "exploration": EXPLORATION,
        "families": FAMILY_DESCRIPTIONS,
        "models": DESCRIPTIONS,
        "json": str(args.json),
    }
    return {"settings": settings, "cases": cases}


def main(argv: Sequence[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "model-quality")
    options.add_argument("--runs", nargs="*", default=[], metavar="CASE=DIR")
    options.add_argument("--cases", nargs="*", metavar="CASE", help="default: every case")
    options.add_argument("--trajectories", type=int, default=16, metavar="N")
    result_cli.run(options, argv, "benchmarks/model_quality.py", FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
