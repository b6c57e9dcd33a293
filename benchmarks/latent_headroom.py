r"""What a latent model of the presets' size could gain on the bell cases, and what stops it.

Run on demand (about fifteen minutes on two cores)::

    python benchmarks/latent_headroom.py \
        --json results/latent-headroom.json --markdown reports/latent-headroom.md

and re-render the Markdown from the JSON alone with ``--from results/latent-headroom.json``.

``benchmarks/headroom.py`` found the bell cases' headroom in the filter: the LQR gain of the
exact linearisation behind an extended Kalman filter on the true 256-point solver beats the
same gain behind the linearisation's Kalman filter (the leaderboard's ``lqg``) by about 80
per step. This benchmark asks whether a model of a latent model's size can hold that gain,
and where the learned ones lose it, by changing one thing at a time: the *model* inside the
filter. Everything else is the ``lqg``'s: the control law
:math:`u = \operatorname{clip}(-K V \hat z)` (the physics LQR gain ``K`` on the decoded
estimate), the prior (:func:`~symctl.controllers.physics.empirical_prior` of the state after
the warm-up, projected), the sensors and their noise.

**Coordinates.** :math:`z = V^\top x` on the grid, ``V`` the orthonormal Fourier basis
(:func:`quadratic_capacity.fourier_basis`: the mean, then cosine and sine pairs; what POD
gives on a periodic domain), :data:`LATENT` states. The filter observes
:math:`y = C V z + v`.

**Models** :math:`z_{t+1} = f(z_t, u_t)`:

- ``true solver``: :math:`V^\top S(V z, u)`, one step of the env's own solver from the
  decoded state, projected back (the best an ``r``-state model can be);
- ``true linearisation``: :math:`V^\top (A V z + B u)`, the exact zero-state linearisation
  projected;
- fitted, ``linear``, ``quadratic`` (:class:`quadratic_capacity.FourierModel`: every
  product :math:`z_i z_j`, with a constant) or ``energy-preserving`` (the quadratic part
  :math:`q(z) = \sum_{k} z_k (Q_k - Q_k^\top) z`, orthogonal to :math:`z` as Burgers'
  advection is to the field on the periodic domain: it moves energy between the modes and
  neither adds nor removes any; 224 parameters at 8 states, 168 of them independent, where
  the full quadratic part has 288),
  on :data:`TRAJECTORIES` trajectories of
  :data:`STEPS` steps (2,400 transitions: the Dyna budget) of the *training* case's physics
  (``burgers-*-nu001``: uniform initial conditions, amplitude 1, never a bell): the ``lqg``
  closed loop plus Gaussian exploration of std :data:`EXPLORATIONS` (1 and 3, against the
  presets' warm-up of uniform actions in [-1, 1], std 0.58), from children of
  ``SeedSequence(ENTROPY)`` (neither the ``dev`` seeds nor the ``test`` set; the same
  initial conditions and exploration draws, scaled, at both strengths). Fitted to the
  true states' coordinates (``noise-free``, one-step least squares: the model class alone),
  or to the same trajectories' noisy sensors (``noisy``): one-step least squares on the
  least-squares lift of the sensors, or output error
  (:func:`quadratic_capacity.fit_output_error`: windows of 20 steps every 10, each with a
  free initial state, from the one-step fit). The energy-preserving kind is fitted by output
  error twice more: with the ``mean conserved`` (the mean coordinate moved by the actions
  alone, as the physics moves it: :func:`quadratic_capacity.mean_masks`), and, a
  diagnostic that uses what no fit has, with the ``linearisation held`` (the linear part
  held at the projected exact linearisation, the quadratic part alone fitted): the fitted
  maps' linear part is over-damped (the truncated modes' drain of energy, which an
  energy-preserving quadratic part cannot carry, lands in it), and this row says what that
  costs;
- ``AE+SINDy-C, linear`` and ``AE+SINDy-C, energy-preserving`` (FO only): the library's own
  model class on the same noisy sensors (:func:`library_model`): linear autoencoders learned
  jointly with a linear or energy-preserving quadratic latent map by the presets'
  output-error fit, the conserved mean held, 4 latent control states; ``V`` is then its
  learned decoder (on PO the decoder gives the 48 sensors, not the grid the gain acts on).

**Filter.** An extended Kalman filter on ``f`` (on a linear ``f`` the Kalman filter), the
Jacobian by forward differences of :data:`FINITE_DIFFERENCE` in the latent coordinates, with
process noise :math:`\sigma_w^2 I`, :math:`\sigma_w^2` one of :data:`PROCESS_NOISE` times
the sensor noise variance, picked per row on :data:`TUNING` (twenty integer seeds, neither
``dev`` nor ``test``) by the mean reward per step over both windows; the truncated modes are
not modelled (the filter sees them as sensor noise). The ``lqg`` row is
:class:`~symctl.controllers.PhysicsLQG` itself, and ``lqg, process noise`` the same with its
process noise picked the same way. (The pick was first made on the five ``dev`` initial
conditions by the train window alone; that criterion could not tell the process noise that
holds the extrapolation window from one that loses it, so it was changed after ``test``
results had been seen: a methodological fix, said as such in the report.)

**Scores.** Every ``test`` initial condition of the case, mean reward per step of each
window, and the paired differences to the ``lqg`` and to ``lqg, process noise`` (the
stronger reference where its process noise helps) with their 95 % bootstrap intervals
(:func:`~symctl.evaluation.paired_difference`). Beside them, from
``results/headroom.json``: the full-state ``ekf-lqr``; from
``results/leaderboard/leaderboard.json``: the best learned controller of the case.

JSON (``symctl-latent-headroom``, version 3; :func:`symctl.results.write_result`)::

    {"format", "format_version", "provenance",
     "settings": {"latent", "process_noise", "tuning", "trajectories", "steps", ...},
     "cases": {case: {"rows": [{"model", "latent", "exploration", "data", "fit",
                                "finite_fit", "decay_ratio", "process_noise", "tuning",
                                "windows": {window: {"mean", "ci95", "difference to lqg",
                                                     "difference to lqg, process noise"}},
                                "wall_time_s"}],
                      "beside": {window: {"ekf-lqr": mean,
                                          "best learned": {"name", "mean"}}}}},
     "wall_time_s"}
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import headroom
import numpy as np
import quadratic_capacity as qc
import result_cli
import torch
from numpy.typing import NDArray

from symctl.controllers import PhysicsLQG
from symctl.controllers.base import as_batch, restarts
from symctl.controllers.physics import burgers_linearisation, empirical_prior, lqr_gain
from symctl.data import TransitionBuffer
from symctl.envs._base import BatchedPDE
from symctl.errors import DivergenceError
from symctl.evaluation import evaluate, evaluation_task, paired_difference, summarize
from symctl.evaluation.protocol import CASES
from symctl.results import read_result
from symctl.surrogate import Architecture, Surrogate
from symctl.surrogate.losses import LossWeights

Array = NDArray[np.float64]
LatentMap = Callable[[Array, Array], Array]
FORMAT = ("symctl-latent-headroom", 3)
BELL_CASES = ("burgers-fo-bell", "burgers-po-bell")
LATENT = (4, 8)
PROCESS_NOISE = (0.0, 0.01, 0.1)  # times the sensor noise variance
LIBRARY_KINDS = ("linear", "energy-preserving")  # symctl's own model class, FO only
LIBRARY_FIT = "output error, learned linear autoencoders, mean held (the presets' fit)"
REFERENCES = ("lqg", "lqg, process noise")  # every row's paired differences are to these
TUNING = tuple(range(1000, 1020))  # the initial conditions the process noise is picked on
TRAJECTORIES, STEPS = 24, 100
EXPLORATIONS = (1.0, 3.0)  # the std of the exploration added to the lqg's actions
ENTROPY = 0x1A7E17
FINITE_DIFFERENCE = 1e-6
HEADROOM = Path("results/headroom.json")
KINDS = ("linear", "quadratic", "energy-preserving")
# (data, fit, how) of the fitted maps; the last two for the energy-preserving kind alone
FITS = (
    ("noise-free", "one-step", "noise-free"),
    ("noisy", "one-step", "one-step"),
    ("noisy", "output error", "output error"),
    ("noisy", "output error, mean conserved", "output error, mean conserved"),
    ("noisy", "output error, linearisation held", "output error, linearisation held"),
)


def log(message: str) -> None:
    print(f"[latent-headroom {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# -- the filter --------------------------------------------------------------------------------


class LatentFilterLQR:
    r"""The physics LQR gain on :math:`V \hat z`, :math:`\hat z` from an EKF on a latent map.

    Parameters
    ----------
    task : BurgersTask
        The task it runs on (sensors, noise, bounds, cost weights, solver).
    basis : ndarray, shape (n_grid, r)
        The columns ``V`` that decode the latent state to the grid (orthonormal for the
        Fourier rows; a learned model's decoder for the library's); the prior is projected
        by its pseudo-inverse.
    step : callable
        The latent map ``f(z (B, r), u (B, m)) -> (B, r)``.
    prior_mean, prior_cov : ndarray
        The prior of the first state on the grid (projected here).
    process_var : float
        :math:`\sigma_w^2`.
    """

    def __init__(
        self,
        task: Any,
        basis: Array,
        step: LatentMap,
        prior_mean: Array,
        prior_cov: Array,
        process_var: float,
    ) -> None:
        self.basis, self.step, self.process_var = basis, step, process_var
        self.gain = lqr_gain(burgers_linearisation(task)) @ basis  # K V
        self.observed = basis[np.asarray(task.sensors)]  # H = C V
        self.normal = self.observed.T @ self.observed
        lift = np.linalg.pinv(basis)  # V' for orthonormal columns
        self.prior_mean, self.prior_cov = lift @ prior_mean, lift @ prior_cov @ lift.T
        self.noise_var = float(task.observation_noise_std) ** 2
        self.n_obs, self.low, self.high = task.n_obs, task.action_low, task.action_high

    def predict(
        self,
        observation: Array,
        state: tuple[Array, Array] | None = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = True,
    ) -> tuple[Array, tuple[Array, Array]]:
        """SB3's ``predict``: update, act, predict; the state is (prediction, covariance)."""
        obs, single = as_batch(observation, self.n_obs)
        batch, r = len(obs), self.basis.shape[1]
        starts = restarts(batch, None if state is None else len(state[0]), episode_start)
        if state is None:
            prediction = np.tile(self.prior_mean, (batch, 1))
            cov = np.tile(self.prior_cov, (batch, 1, 1))
        else:
            prediction, cov = state[0].copy(), state[1].copy()
        prediction[starts], cov[starts] = self.prior_mean, self.prior_cov
        eye = np.eye(r)
        posterior = self.noise_var * np.linalg.solve(cov @ self.normal + self.noise_var * eye, cov)
        posterior = 0.5 * (posterior + posterior.transpose(0, 2, 1))
        innovation = (obs - prediction @ self.observed.T) @ self.observed
        estimate = prediction + np.einsum("bij,bj->bi", posterior, innovation) / self.noise_var
        action = np.clip(-estimate @ self.gain.T, self.low, self.high)
        rows = estimate[:, None, :] + np.concatenate([np.zeros((1, r)), FINITE_DIFFERENCE * eye])
        stepped = self.step(rows.reshape(-1, r), np.repeat(action, r + 1, axis=0))
        stepped = np.asarray(stepped).reshape(batch, r + 1, r)
        if not np.all(np.isfinite(stepped)):
            raise DivergenceError("the latent filter's prediction is not finite")
        nxt = stepped[:, 0]
        jacobian = ((stepped[:, 1:] - nxt[:, None]) / FINITE_DIFFERENCE).transpose(0, 2, 1)
        cov = jacobian @ posterior @ jacobian.transpose(0, 2, 1) + self.process_var * eye
        return (action[0] if single else action), (nxt, 0.5 * (cov + cov.transpose(0, 2, 1)))


# -- the models --------------------------------------------------------------------------------


@dataclass
class Trajectories:
    """Closed-loop data of the training case: true states, noisy sensors, actions."""

    states: Array  # (N, T + 1, n_grid)
    noisy: Array  # (N, T + 1, n_obs)
    actions: Array  # (N, T, m)


def training_data(case: str, exploration: float) -> Trajectories:
    """:data:`TRAJECTORIES` closed-loop trajectories of the training case of a bell case."""
    task = evaluation_task(case.replace("-bell", "-nu001"))
    lqg = PhysicsLQG(task)
    batch = BatchedPDE(task, TRAJECTORIES)
    children = np.random.SeedSequence(ENTROPY).spawn(TRAJECTORIES + 1)
    batch.rngs = [np.random.Generator(np.random.PCG64(c)) for c in children[:-1]]
    explore = np.random.Generator(np.random.PCG64(children[-1]))
    rows = np.arange(TRAJECTORIES)
    obs = batch.reset()
    states, noisy, actions, memory = [batch.states.copy()], [obs], [], None
    for _ in range(STEPS):
        action, memory = lqg.predict(obs, memory)
        action = action + exploration * explore.standard_normal(action.shape)
        action = np.clip(action, task.action_low, task.action_high)
        out = batch.step(action, rows)
        if np.any(out["diverged"]):
            raise RuntimeError("a training trajectory diverged")
        obs = out["obs"]
        states.append(batch.states.copy())
        noisy.append(obs)
        actions.append(action)
    return Trajectories(np.stack(states, 1), np.stack(noisy, 1), np.stack(actions, 1))


@dataclass
class GridModel(qc.FourierModel):
    r"""A :class:`quadratic_capacity.FourierModel` on grid coordinates seen through sensors.

    ``basis`` is :math:`(C V)^\top`, so the model decodes to the sensors; ``lift`` maps
    sensors to coordinates (the least-squares inverse of ``C V``).
    """

    lift: Array | None = None

    def project(self, observations: np.ndarray) -> np.ndarray:
        """The coordinates of sensor values: the lift."""
        assert self.lift is not None
        return np.asarray(observations @ self.lift)


def fitted_model(
    data: Trajectories, task: Any, basis: Array, kind: str, how: str
) -> tuple[LatentMap, bool]:
    r"""The latent map of ``kind`` fitted ``how`` (:data:`FITS`).

    ``noise-free`` fits the true states' coordinates :math:`V^\top x` (the model class
    alone); the others the noisy sensors through the lift. Also returns False if the output
    error fit left the floating-point range (it keeps the last finite iterate).
    """
    if how == "noise-free":
        observed, windows = basis, data.states
    else:
        observed, windows = basis[np.asarray(task.sensors)], data.noisy
    zero = qc.FourierModel.zero(observed.T.copy(), kind, task.n_actions)
    model = GridModel(zero.basis, kind, zero.w, zero.q, lift=np.linalg.pinv(observed).T)
    qc.fit_one_step(model, *qc.transitions(windows, data.actions))
    finite = True
    if how.startswith("output error"):
        if how == "output error, linearisation held":
            lin = burgers_linearisation(task)
            a, b = basis.T @ lin.A @ basis, basis.T @ lin.B
            model.w = torch.as_tensor(np.r_[a.T - np.eye(len(a)), b.T, np.zeros((1, len(a)))])
        starts = range(0, STEPS - qc.HORIZON + 1, qc.STRIDE)
        cut = np.concatenate([windows[:, s : s + qc.HORIZON + 1] for s in starts])
        acts = np.concatenate([data.actions[:, s : s + qc.HORIZON] for s in starts])
        finite = qc.fit_output_error(
            model,
            cut,
            acts,
            conserved_mean=how == "output error, mean conserved",
            hold_linear=how == "output error, linearisation held",
        )
    return model.step, finite


def library_model(data: Trajectories, task: Any, r: int, kind: str) -> tuple[Array, LatentMap]:
    """The library's own model class fitted to the noisy sensors: its decoder and latent map.

    :class:`~symctl.surrogate.Surrogate` with ``method="output-error"`` as the presets fit
    it (linear autoencoders learned jointly with the latent map, from the instrumental
    initialisation, the conserved mean held: ``hold_mean``, right on FO), 4 latent control
    states, a linear or an energy-preserving quadratic library (``kind``). The decoder is
    the map from latent state to the sensors (= the grid on FO) in physical units.
    """
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0)
    for noisy, actions in zip(data.noisy, data.actions, strict=True):
        buffer.add_episode(noisy, actions, warmup=True)
    ep = kind == "energy-preserving"
    arch = Architecture(
        task.n_obs, task.n_actions, r, 4, r, 4, "identity", 2 if ep else 1, 1,
        conserved_mean=True, energy_preserving=ep,
    )  # fmt: skip
    weights = LossWeights(sparsity=0.0, horizon=qc.HORIZON)
    surrogate = Surrogate(
        arch, weights, lr=3e-3, epochs=1500, init="instrumental", method="output-error",
        hold_mean=True,
    )  # fmt: skip
    model = surrogate.fit(buffer).model_.double()
    with torch.no_grad():  # not centred, zero biases: the decoder is linear without offset
        origin = model.decode(torch.zeros(1, r, dtype=torch.float64))[0]
        decoder = (model.decode(torch.eye(r, dtype=torch.float64)) - origin).numpy().T
    if float(origin.abs().max()) > 1e-9:
        raise RuntimeError("the conserved-mean model does not decode latent zero to zero")

    def step(z: Array, u: Array) -> Array:
        with torch.no_grad():
            zu = model.encode_control(torch.as_tensor(u, dtype=torch.float64))
            return model.latent_step(torch.as_tensor(z, dtype=torch.float64), zu).numpy()

    return decoder, step


def decay_ratio(step: LatentMap, exact: Array, n_actions: int) -> float:
    r"""How much faster than the exact linearisation ``exact`` a map's modes decay at rest.

    The median over the decaying modes of :math:`(1 - |\lambda|) / (1 - |\lambda^*|)`, the
    eigenvalue moduli of the map's Jacobian at zero state and action (forward differences)
    and of ``exact``, each sorted: 1 is the physics' damping, above 1 over-damped, below 0
    a mode that grows.
    """
    r = len(exact)
    rows = np.concatenate([np.zeros((1, r)), FINITE_DIFFERENCE * np.eye(r)])
    stepped = np.asarray(step(rows, np.zeros((r + 1, n_actions))))
    jacobian = ((stepped[1:] - stepped[0]) / FINITE_DIFFERENCE).T
    fitted = np.sort(np.abs(np.linalg.eigvals(jacobian)))
    true = np.sort(np.abs(np.linalg.eigvals(exact)))
    decaying = 1 - true > 1e-6
    return float(np.median((1 - fitted[decaying]) / (1 - true[decaying])))


def physics_model(task: Any, basis: Array, name: str) -> LatentMap:
    """The projected true solver or the projected exact linearisation."""
    if name == "true solver":
        solver = task.solver
        return lambda z, u: np.asarray(solver.step(z @ basis.T, u) @ basis)
    lin = burgers_linearisation(task)
    a, b = basis.T @ lin.A @ basis, basis.T @ lin.B
    return lambda z, u: z @ a.T + u @ b.T


# -- one case ----------------------------------------------------------------------------------


def _windows(rewards: Array, case: str) -> dict[str, Array]:
    return {w: rewards[:, a:b].mean(axis=1) for w, (a, b) in CASES[case].windows.items()}


def _pick_and_score(
    case: str, build: Callable[[float], Any], references: dict[str, dict[str, Array]]
) -> tuple[dict[str, Any], dict[str, Array] | None]:
    """Pick the process noise on :data:`TUNING`, then score on ``test`` against each reference.

    Returns the row's entry and its per-initial-condition window means (None: diverged).
    """
    tic = time.perf_counter()
    noise_var = evaluation_task(case).observation_noise_std ** 2
    (start, _), (_, stop) = CASES[case].windows["train"], CASES[case].windows["extrapolation"]
    tuning: dict[float, float | None] = {}  # None: the filter diverged
    for factor in PROCESS_NOISE:
        try:
            rewards = evaluate(build(factor * noise_var), case, seeds=TUNING).rewards
            tuning[factor] = float(rewards[:, start:stop].mean())
        except DivergenceError:
            tuning[factor] = None
    finite = {f: v for f, v in tuning.items() if v is not None}
    best = max(finite, key=lambda f: finite[f]) if finite else None
    entry: dict[str, Any] = {
        "process_noise": best,
        "tuning": {str(k): v for k, v in tuning.items()},
    }
    if best is None:
        entry["windows"] = None
        return entry, None
    means = _windows(evaluate(build(best * noise_var), case, seeds="test").rewards, case)
    entry["windows"] = {}
    for window, m in means.items():
        entry["windows"][window] = {"mean": summarize(m).mean, "ci95": list(summarize(m).ci95)}
        for name, reference in references.items():
            diff = paired_difference(m, reference[window])
            entry["windows"][window][f"difference to {name}"] = {
                "mean": diff.mean,
                "ci95": list(diff.ci95),
                "p_value": diff.p_value,
            }
    entry["wall_time_s"] = time.perf_counter() - tic
    return entry, means


def measure(case: str) -> dict[str, Any]:
    """Every row of one bell case."""
    torch.set_num_threads(1)
    task = evaluation_task(case)
    prior = empirical_prior(task, CASES[case].warmup_steps)
    lqg = evaluate(PhysicsLQG(task, *prior), case, seeds="test").rewards
    reference = _windows(lqg, case)
    rows = [
        {
            "model": "lqg",
            "latent": None,
            "data": "-",
            "fit": "-",
            "process_noise": 0.0,
            "tuning": {},
            "windows": {
                w: {"mean": summarize(m).mean, "ci95": list(summarize(m).ci95)}
                for w, m in reference.items()
            },
        }
    ]

    def lqg_with(var: float) -> PhysicsLQG:
        return PhysicsLQG(task, *prior, process_noise_std=float(np.sqrt(var)))

    tuned, tuned_means = _pick_and_score(case, lqg_with, {"lqg": reference})
    rows.append({"model": "lqg, process noise", "latent": None, "data": "-", "fit": "-", **tuned})
    if tuned_means is None:
        raise DivergenceError(f"{case}: the LQG's filter diverged at every process noise")
    references = {"lqg": reference, "lqg, process noise": tuned_means}
    log(f"{case}: lqg done")
    data = {std: training_data(case, std) for std in EXPLORATIONS}
    n = task.state_shape[0]
    for r in LATENT:
        basis = qc.fourier_basis(n, r).T
        models: list[tuple[str, float | None, str, str, Array, LatentMap, bool]] = [
            (name, None, "-", "-", basis, physics_model(task, basis, name), True)
            for name in ("true solver", "true linearisation")
        ]
        for std in EXPLORATIONS:
            for kind in KINDS:
                for data_name, fit, how in FITS[: 5 if kind == "energy-preserving" else 3]:
                    fitted = fitted_model(data[std], task, basis, kind, how)
                    models.append((kind, std, data_name, fit, basis, *fitted))
            if task.full_field:  # PO: the decoder gives the sensors, not the gain's grid
                for kind in LIBRARY_KINDS:
                    decoder, step = library_model(data[std], task, r, kind)
                    name = f"AE+SINDy-C, {kind}"
                    models.append((name, std, "noisy", LIBRARY_FIT, decoder, step, True))
        lin = burgers_linearisation(task)
        exact = basis.T @ lin.A @ basis
        for model, std, data_name, fit, decoder, step, finite in models:

            def build(var: float, step: LatentMap = step, decoder: Array = decoder) -> Any:
                return LatentFilterLQR(task, decoder, step, *prior, var)

            rows.append(
                {
                    "model": model,
                    "latent": r,
                    "exploration": std,
                    "data": data_name,
                    "fit": fit,
                    "finite_fit": finite,
                    "decay_ratio": decay_ratio(step, exact, task.n_actions),
                    **_pick_and_score(case, build, references)[0],
                }
            )
            log(f"{case}: r={r} {model} {std} {data_name} {fit} done")
    return {"rows": rows, "beside": _beside(case)}


def _beside(case: str) -> dict[str, dict[str, Any]]:
    """The full-state EKF (results/headroom.json) and the best learned controller."""
    room = read_result(HEADROOM, headroom.FORMAT)["control"][case]["windows"]
    board = read_result(headroom.LEADERBOARD, headroom.LEADERBOARD_FORMAT)["cases"][case]
    board = board["controllers"]
    learned = {k: v for k, v in board.items() if "/" in k}
    out = {}
    for window in CASES[case].windows:
        best = max(learned, key=lambda k: learned[k]["windows"][window]["mean"])
        out[window] = {
            "ekf-lqr": room[window]["ekf-lqr"]["mean"],
            "best learned": {"name": best, "mean": learned[best]["windows"][window]["mean"]},
        }
    return out


# -- report ------------------------------------------------------------------------------------


def _noise(factor: float | None) -> str:
    return "-" if factor is None else f"{factor:g}"


def case_table(entry: dict[str, Any]) -> list[str]:
    """One row per model: the picked process noise, each window's mean and difference to lqg."""
    windows = list(entry["beside"])
    head = " | ".join(f"{w} | {w} - lqg | {w} - tuned lqg" for w in windows)
    lines = [
        f"| model | latent | data, fit | decay ratio | process noise | {head} |",
        "|---|---|---|---:|---|" + "---:|---|---|" * len(windows),
    ]
    for row in entry["rows"]:
        latent = "full" if row["latent"] is None else str(row["latent"])
        fit = "-" if row["data"] == "-" else f"{row['data']}, {row['fit']}"
        if row.get("exploration") is not None:
            fit = f"exploration {row['exploration']:g}: {fit}"
        if not row.get("finite_fit", True):
            fit += " (left the floating-point range; last finite iterate)"
        cells = []
        for w in windows:
            if row["windows"] is None:
                cells += ["diverged in tuning", "", ""]
                continue
            win = row["windows"][w]
            cells.append(f"{win['mean']:.4g}")
            for name in REFERENCES:
                diff = win.get(f"difference to {name}")
                cells.append("" if diff is None else result_cli.interval_cell(diff, 4))
        ratio = row.get("decay_ratio")
        decay = "-" if ratio is None else f"{ratio:.2f}"
        lines.append(
            f"| {row['model']} | {latent} | {fit} | {decay} | {_noise(row['process_noise'])} | "
            + " | ".join(cells)
            + " |"
        )
    ekf = " | ".join(f"{entry['beside'][w]['ekf-lqr']:.4g} | | " for w in windows)
    ekf_row = "| ekf-lqr (the true solver, `results/headroom.json`) | full | - | - | - |"
    lines.append(f"{ekf_row} {ekf}|")
    best = [entry["beside"][w]["best learned"] for w in windows]
    cells = " | ".join(f"{b['mean']:.4g} | `{b['name']}` | " for b in best)
    lines.append(f"| best learned controller (leaderboard) | - | - | - | - | {cells} |")
    return lines


def markdown(data: dict[str, Any]) -> str:
    command = data["provenance"].get("command", "python benchmarks/latent_headroom.py")
    s = data["settings"]
    lines = [
        f"<!-- generated by `{command}`; re-render with `python benchmarks/latent_headroom.py "
        f"--from {s['json']} --markdown <this file>` -->",
        "",
        "# The bell cases' headroom at a latent model's size",
        "",
        "The physics LQR gain behind a Kalman filter whose model is changed one thing at a "
        "time (`benchmarks/latent_headroom.py`; its docstring defines every row): the true "
        f"solver projected on {' or '.join(map(str, s['latent']))} Fourier coordinates, the "
        "projected linearisation, and linear, quadratic and energy-preserving quadratic "
        "latent maps fitted on "
        f"{s['trajectories'] * s['steps']:,} transitions of the training case's physics "
        "(uniform initial conditions, never a bell) under the `lqg` plus Gaussian exploration "
        f"of std {' or '.join(f'{e:g}' for e in s['explorations'])} (the presets' warm-up: "
        "uniform in [-1, 1], std 0.58), once to the true states and once to the same "
        "trajectories' noisy sensors. Every `test` initial condition, mean reward per "
        "step (higher is better); `- lqg`: paired difference to the LQG without process noise "
        "and its 95 % bootstrap interval; `- tuned lqg`: the same to `lqg, process noise` "
        "(the LQG with its process noise picked as every row's is: the stronger reference "
        "where it is ahead, and the leaderboard's on the bell cases). Process noise: the "
        "factor of the sensor noise "
        f"variance picked from {', '.join(map(str, s['process_noise']))} on "
        f"{len(s['tuning'])} tuning initial conditions (seeds {s['tuning'][0]}-"
        f"{s['tuning'][-1]}, neither `dev` nor `test`) by the mean reward over both windows "
        "(this criterion replaced the train window on the five `dev` seeds after `test` "
        "results had been seen: that one could not tell the process noise that holds the "
        "extrapolation window from one that loses it; docs/surrogate.md). Decay "
        "ratio: how much faster than the exact linearisation's the map's modes decay at rest "
        "(median over the modes; 1 is the physics' damping).",
        "",
    ]
    for case, entry in data["cases"].items():
        lines += [f"## `{case}`", "", *case_table(entry), ""]
    lines += [f"Total wall time {data['wall_time_s'] / 60:.1f} min.", ""]
    return "\n".join(lines)


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """Both bell cases, one process each, and the settings."""
    tic = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        cases = dict(zip(BELL_CASES, pool.map(measure, BELL_CASES), strict=True))
    settings = {
        "latent": list(LATENT),
        "process_noise": list(PROCESS_NOISE),
        "tuning": list(TUNING),
        "trajectories": TRAJECTORIES,
        "steps": STEPS,
        "explorations": list(EXPLORATIONS),
        "finite_difference": FINITE_DIFFERENCE,
        "json": str(args.json),
    }
    return {"settings": settings, "cases": cases, "wall_time_s": time.perf_counter() - tic}


def main(argv: list[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "latent-headroom")
    options.add_argument("--jobs", type=int, default=2)
    script = "benchmarks/latent_headroom.py"
    result_cli.run(options, argv, script, FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
