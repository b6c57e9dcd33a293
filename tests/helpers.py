"""What several test modules share: run copies, clock-free metrics, warm-up data, the known
system's surrogate settings, a linear task and its exact model, a scalar plant, a reload
check, and the closed loop of a policy behind a filter composed from its parts."""

from __future__ import annotations

import html
import math
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from symctl.config import TrainConfig, load_config
from symctl.data import TransitionBuffer
from symctl.data.synthetic import known_system_buffer
from symctl.envs import PDETask
from symctl.envs.rewards import quadratic_reward
from symctl.envs.vec import PDEVecEnv
from symctl.evaluation import evaluate, evaluation_task
from symctl.runs import LoadedRun, load_run, save_run
from symctl.surrogate import AESINDyC, Architecture, LossWeights, Surrogate

__all__ = [
    "KNOWN_ARCH",
    "KNOWN_WEIGHTS",
    "LinearTask",
    "ScalarPlant",
    "assert_linearises_the_real_loop",
    "central_jacobian",
    "copy_run",
    "filtered_loop",
    "known_surrogate",
    "known_system_buffer",
    "linear_model",
    "real_warmup",
    "reloads_the_same",
    "scalar_steady_gain",
    "settled_covariance",
    "timeless",
]

#: The ablation steps that led to the linear-identification presets (TOML files, not presets).
ABLATION_STEPS = Path(__file__).resolve().parents[1] / "benchmarks" / "ablations" / "steps"


def ablation_step(name: str) -> TrainConfig:
    """The config of the ablation step ``name`` (``benchmarks/ablations/steps/NAME.toml``)."""
    return load_config(ABLATION_STEPS / f"{name}.toml")


class Recorder:
    """Pass ``predict`` through and keep every action."""

    def __init__(self, controller):
        self.controller, self.actions = controller, []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, state = self.controller.predict(observation, state, episode_start, deterministic)
        self.actions.append(np.array(action))
        return action, state


def copy_run(run: Path, tmp_path: Path, name: str = "run") -> Path:
    """A private copy of a shared run directory, for a test that writes into it."""
    return Path(shutil.copytree(run, tmp_path / name))


def timeless(data: Any) -> Any:
    """Metrics without what a clock measures (every ``*time_s`` field, at any depth)."""
    if isinstance(data, dict):
        return {k: timeless(v) for k, v in data.items() if not k.endswith("time_s")}
    if isinstance(data, list):
        return [timeless(v) for v in data]
    return data


# The surrogate settings that fit the known system of :mod:`symctl.data.synthetic`.
KNOWN_ARCH = Architecture(64, 2, 2, 2, hidden_state=16, hidden_control=4, activation="tanh")
KNOWN_WEIGHTS = LossWeights(sparsity=1e-3, consistency=1.0, multistep=1.0, horizon=5)


def known_surrogate(**kwargs: Any) -> Surrogate:
    """An unfitted surrogate for the known system; ``kwargs`` override its settings."""
    settings = {"weights": KNOWN_WEIGHTS, "lr": 3e-3, "batch_size": 128, "epochs": 100, "seed": 0}
    return Surrogate(KNOWN_ARCH, **(settings | kwargs))


def real_warmup(task, steps, seed=1):
    """A buffer of ``steps`` random-action real steps (uniform on [-1, 1]), as a warm-up."""
    from symctl.rl.train import _collect

    rng = np.random.default_rng(seed)
    buffer = TransitionBuffer(task.n_obs, task.n_actions, capacity=0)
    env = PDEVecEnv(task, steps // task.episode_steps)
    env.seed(seed)
    act = lambda obs, starts: rng.uniform(-1, 1, (len(obs), task.n_actions))  # noqa: E731
    _collect(env, task.episode_steps, act, buffer, warmup=True)
    return buffer


class ScalarPlant:
    """``z' = 0.9 z + 0.1 u`` observed without change: a plant for the closed-loop algebra."""

    n_actions = 1

    def step(self):
        return lambda z, u: 0.9 * np.asarray(z) + 0.1 * np.asarray(u)

    def decode(self, z):
        return np.atleast_1d(np.asarray(z, np.float64))


def reloads_the_same(result, directory, case) -> LoadedRun:
    """Save a trained run, load it back, and check both evaluate alike on ``case``."""
    save_run(result, directory)
    run = load_run(directory)
    task = evaluation_task(case)
    again = evaluate(run.controller, case, seeds=(42,), task=task)
    original = evaluate(result.controller, case, seeds=(42,), task=task)
    np.testing.assert_array_equal(again.rewards, original.rewards)
    return run


class LinearTask(PDETask):
    """``x' = A x + B u``, fully observed, cost ``|x|^2 + 0.1 |u|^2``: a stand-in real task."""

    def __init__(self, a: Any, b: Any, bound: float, episode_steps: int) -> None:
        self.a, self.b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
        self.solver = self
        n = len(self.a)
        self.state_shape, self.n_obs, self.episode_steps = (n,), n, episode_steps
        self.action_low, self.action_high = np.array([-bound]), np.array([bound])

    def step(self, state, action):
        return state @ self.a.T + action @ self.b.T

    def observe(self, state):
        return state.copy()

    def reward(self, state, action, t):
        return quadratic_reward(state, action, 1.0, 0.1)

    def observation_reward(self, obs, action, t):
        return quadratic_reward(obs, action, 1.0, 0.1)

    def sample_initial_state(self, rng):
        return rng.uniform(-1, 1, self.n_obs)


def linear_model(a: Any, b: Any, decoder_scale: float = 1.0) -> AESINDyC:
    """Identity autoencoders and the latent map ``z' = A z + B u`` (Ξ's linear terms only);
    ``decoder_scale`` scales the state decoder's output."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    n, m = b.shape
    model = AESINDyC(Architecture(n, m, n, m, n, m, activation="identity"))
    with torch.no_grad():
        for ae in (model.state_ae, model.control_ae):
            for layer in (*ae.encoder[::2], *ae.decoder[::2]):
                layer.weight.copy_(torch.eye(layer.weight.shape[0]))
                layer.bias.zero_()
        model.state_ae.decoder[2].weight.mul_(decoder_scale)
        model.xi.zero_()
        model.xi[:n] = torch.tensor(a.T, dtype=torch.float32)  # the terms z_1 .. z_n
        model.xi[-m:] = torch.tensor(b.T, dtype=torch.float32)  # the terms u_1 .. u_m
    return model


# -- the real closed loop, composed from its parts, to check the analysis's linearisation --


def settled_covariance(observer):
    """The filter's covariance (1, k, k) after a long episode, reached by the filter itself.

    The covariance does not depend on the data, so the filter is run on zeros until it stops
    changing; its gain is then the steady gain the analysis linearises with.
    """
    n_obs, n_actions = len(observer.mean), observer.b.shape[1]
    state = observer.start(np.zeros((1, n_obs)))
    for _ in range(10_000):
        covariance = state[1]
        state = observer.advance(state, np.zeros((1, n_actions)), np.zeros((1, n_obs)))
        if np.allclose(state[1], covariance, rtol=1e-14, atol=0):
            break
    else:
        raise AssertionError("the filter's covariance did not settle")
    prior = observer.a @ state[1][0] @ observer.a.T + observer.q
    gain = prior @ np.linalg.inv(prior + observer.r)
    np.testing.assert_allclose(gain, observer.steady_gain(), rtol=1e-9, atol=1e-12)
    return state[1]


def filtered_loop(plant, policy, observer, residual=None):
    """One step of the closed loop of a policy behind a filter, as a map of its state.

    The state is ``x = (z, y_hat)``: the latent state and the filter's estimate after the
    observation of ``z``. The policy (``policy(estimates (1, k)) -> commands (1, n_u)``, in
    physical units) answers the estimate, the feedback ``residual`` (if any) adds the command
    for the noise-free observation of ``z`` and clips, the plant steps with the applied
    command, and the filter advances with it and the observation of the next state, at the
    covariance it settles to (:func:`settled_covariance`). What
    :class:`~symctl.rl.observer.ObservedController` does in a step, without sensor noise.
    """
    g = plant.step()
    covariance = settled_covariance(observer)

    def step(x):
        x = np.asarray(x, np.float64)
        n = len(x) - observer.n_states
        z, estimate = x[:n], x[n:]
        seen = plant.decode(z)[None]
        u = np.asarray(policy(estimate[None]), np.float64).reshape(1, -1)
        if residual is not None:
            u = residual(seen, u)
        z_next = np.asarray(g(z, u[0]), np.float64).ravel()
        state = observer.advance((estimate[None], covariance), u, plant.decode(z_next)[None])
        return np.r_[z_next, state[0][0]]

    return step


def central_jacobian(f, x, step):
    """Central differences of ``f`` at ``x``: coordinate ``i`` moves by ``step * max(1, |x_i|)``."""
    x = np.asarray(x, np.float64)
    columns = []
    for i, h in enumerate(step * np.maximum(1.0, np.abs(x))):
        e = np.zeros_like(x)
        e[i] = h
        columns.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(columns, axis=1)


def scalar_steady_gain(a, q, r):
    """The steady Kalman gain of ``y' = a y + w``, ``w ~ N(0, q)``, seen with noise variance ``r``.

    The positive root of the scalar Riccati equation ``p = a^2 p r / (p + r) + q`` (the prior
    variance), written out: ``p^2 + (r - a^2 r - q) p - q r = 0``.
    """
    beta = r - a * a * r - q
    p = (-beta + np.sqrt(beta * beta + 4 * q * r)) / 2
    return p / (p + r)


def assert_linearises_the_real_loop(loop, plant, controller):
    """A run's ``ppo_closed_loop`` is the Jacobian of the run's own closed loop.

    ``loop`` is the entry of ``analysis.json``, ``controller`` the run's
    :class:`ObservedController`. Its closed loop (:func:`filtered_loop` with the controller's
    policy, filter and feedback) is differenced here, independently of the analysis:

    - at the analysis's own relative step the differences take the same points, and they
      agree to float64 rounding (1e-9 against entries of order 0.01 to 1) only if the
      analysis steps the same map;
    - at half that step they agree to ``tol`` only if it is that map's derivative. The float32
      network rounds its commands, of size ``c`` (physical units), to a few times 6e-8 c;
      through ``dG/du``, whose rows sum to about 3 here, and over ``2h = 5e-3`` that is below
      1e-3 c, and the truncation error of central differences, ``h^2 / 6`` times the third
      derivative, is below 1e-6: ``tol = 1e-6 + 1e-3 c`` (on the fast runs about 6e-6,
      against errors of 1e-7 to 4e-7).

    The block through which the estimate drives the plant (the policy's share) and, with a
    feedback, the feedback's share must be far above ``tol``: a Jacobian without either, or
    with either of the wrong sign, fails.
    """
    observer, policy, residual = controller.observer, controller.policy, controller.residual
    x0, jac = np.asarray(loop["z"]), np.asarray(loop["jacobian"])
    n = len(x0) - observer.n_states
    # the point: a latent state and the filter's estimate at its noise-free observation
    measured = observer.measure(plant.decode(x0[:n])[None])[0]
    np.testing.assert_allclose(x0[n:], measured, rtol=0, atol=1e-12)
    real = filtered_loop(plant, lambda y: policy.predict(y)[0], observer, residual)
    np.testing.assert_allclose(jac, central_jacobian(real, x0, loop["step"]), rtol=0, atol=1e-9)
    c = np.abs(policy.predict(x0[None, n:])[0]).max()
    tol = 1e-6 + 1e-3 * c
    derivative = central_jacobian(real, x0, loop["step"] / 2)
    np.testing.assert_allclose(jac, derivative, rtol=0, atol=tol)
    assert np.abs(jac[:n, n:]).max() > 100 * tol, "the policy barely acts: the check is void"
    if residual is not None:
        alone = filtered_loop(plant, lambda y: policy.predict(y)[0], observer)
        share = np.abs(central_jacobian(alone, x0, loop["step"] / 2) - jac).max()
        assert share > 100 * tol, "the feedback barely acts: the check is void"


def built_once(factory: Any, name: str, build: Any) -> Path:
    """The directory ``name`` built by ``build(path)`` once for the whole test session.

    Under pytest-xdist every worker has its own base temporary directory below a common
    parent; the first worker to ask builds there, under a file lock, and the others wait.
    ``factory`` is pytest's ``tmp_path_factory``.
    """
    from filelock import FileLock

    base = factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = root / "shared" / name
    with FileLock(str(root / f"shared-{name}.lock")):
        if not (path.parent / f"{name}.done").exists():
            if path.exists():
                shutil.rmtree(path)  # a build that failed half-way
            path.parent.mkdir(parents=True, exist_ok=True)
            build(path)
            (path.parent / f"{name}.done").touch()
    return path


def prints(text: str, value: float | None) -> bool:
    """Whether ``text`` is ``value`` rounded to the significant digits ``text`` shows
    (``n/a`` stands for a missing or non-finite value)."""
    if value is None or text == "n/a":
        return text == "n/a" and (value is None or not math.isfinite(value))
    mantissa = re.sub(r"e[+-]?\d+$", "", text.lstrip("-"))
    digits = len(mantissa.replace(".", "").lstrip("0")) or 1
    return float(text) == float(f"{value:.{digits}g}")


def report_section(md: str, number: int) -> str:
    """Section ``number`` of a run's ``report.md``, without its heading."""
    return md.split(f"\n## {number}. ")[1].split("\n## ")[0]


def report_table(section: str) -> list[list[str]]:
    """The cells of the table in ``section``, its header and rule left out."""
    lines = [line for line in section.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]


def check_benchmark_table(md: str, benchmark: dict[str, Any], page: str | None = None) -> None:
    """The report's benchmark table (section 6) holds ``benchmark.json``'s numbers: a row per
    controller, case and window in its order (one for an unavailable controller), each
    number that value rounded; ``page``, the HTML report, holds the same rows."""
    rows = report_table(report_section(md, 6))
    expected = [
        (name, case, window)
        for name, entry in benchmark["controllers"].items()
        for case, result in entry.get("cases", {"": {"windows": [""]}}).items()
        for window in result["windows"]
    ]
    assert [tuple(row[:3]) for row in rows] == expected  # every row, once, in order
    for name, case, window, reward, diverged, failures, latency in rows:
        entry = benchmark["controllers"][name]
        if page is not None:
            cells = (name, case, window, reward, diverged, failures, latency)
            assert "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) in page
        if not case:
            assert reward == f"unavailable: {entry['unavailable']}"
            continue
        result = entry["cases"][case]
        w = result["windows"][window]
        mean, std = reward.split(" ± ")
        assert prints(mean, w["per_step_mean"]) and prints(std, w["per_step_std"]), reward
        assert diverged == f"{result['diverged']}/{len(result['seeds'])}"
        assert failures == str(entry["failures"])
        median, p95 = re.fullmatch(r"(\S+) \((\S+)\)", latency).groups()
        assert prints(median, entry["latency_ms"]["median"]), latency
        assert prints(p95, entry["latency_ms"]["p95"]), latency
    head = report_section(md, 6).split("\n\n")[1]
    assert f"seeds {', '.join(map(str, benchmark['seeds']))};" in head
    assert f"MPC horizon {benchmark['horizon']})" in head
