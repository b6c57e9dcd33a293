"""The report's figures: closed loops in space and time, learning curves, spectra, the surrogate.

:func:`closed_loop_rollout` runs any controller (SB3's ``predict``) on a real task for one
seed and keeps the true full states; the ``plot_*`` functions draw a :class:`Rollout`, a
run's ``metrics.json``, its ``analysis.json`` or a fitted :class:`~symctl.surrogate.AESINDyC`
with its :class:`~symctl.data.TransitionBuffer`. Each returns a matplotlib ``Figure``;
nothing is shown or saved here (``fig.savefig(path)`` does that). matplotlib is imported
lazily and uses whatever backend is active (tests and reports use Agg).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from symctl.controllers.base import Controller
from symctl.data.buffer import TransitionBuffer
from symctl.envs._base import BatchedPDE, PDETask
from symctl.envs.navier_stokes import lid_schedule
from symctl.envs.tasks import BurgersTask, NavierStokesTask
from symctl.surrogate.fit import normalised_error, stable_split
from symctl.surrogate.model import AESINDyC

__all__ = [
    "Rollout",
    "closed_loop_rollout",
    "plot_eigenvalues",
    "plot_latent_trajectories",
    "plot_learning_curve",
    "plot_reconstruction",
    "plot_space_time",
    "plot_velocity_field",
    "reconstruction_error",
]

Array = NDArray[np.float64]
LATENT_BOUND = 1e6
"""A latent rollout whose ``max |z|`` exceeds this bound (or that is non-finite) diverged."""


@dataclass(frozen=True, eq=False)
class Rollout:
    """One closed-loop episode of a real task, with its true full states.

    Attributes
    ----------
    states : ndarray, shape (T + 1, *state_shape)
        The true states: the one the controller starts from, then the one after each step.
    observations : ndarray, shape (T + 1, n_obs)
        What the controller saw (with sensor noise).
    actions : ndarray, shape (T, n_u)
        The applied actions (clipped to the task's bounds).
    rewards : ndarray, shape (T,)
        The reward of each step.
    diverged : bool
        Whether the episode diverged; the diverging step is not recorded.
    start_step : int
        Env steps before ``states[0]`` (the zero-action warm-up).
    """

    states: Array
    observations: Array
    actions: Array
    rewards: Array
    diverged: bool
    start_step: int = 0

    @property
    def steps(self) -> int:
        """Number of recorded controlled steps ``T``."""
        return len(self.actions)


def closed_loop_rollout(
    controller: Controller,
    task: PDETask,
    seed: int,
    warmup_steps: int = 0,
    steps: int | None = None,
) -> Rollout:
    """Run ``controller`` on ``task`` from the initial condition of ``seed``.

    A batch of one member seeded with ``seed`` (so the episode is the one
    :func:`~symctl.evaluation.evaluate` runs for that seed under the corrected protocol):
    ``warmup_steps`` zero-action steps, then ``steps`` steps of
    ``controller.predict(obs, state, episode_start, deterministic=True)``. A divergence ends
    the episode and keeps what was recorded before it. For figures, not for scoring.

    Parameters
    ----------
    controller : Controller
        Anything with SB3's ``predict``; it receives observations of shape ``(1, n_obs)``.
    task : PDETask
        The real task (say, from :func:`~symctl.evaluation.evaluation_task`).
    seed : int
        Seeds the initial condition and the sensor noise.
    warmup_steps : int
        Uncontrolled steps before the controller takes over (20 in the bell cases).
    steps : int, optional
        Controlled steps (default ``task.episode_steps - warmup_steps``).

    Returns
    -------
    Rollout
    """
    steps = task.episode_steps - warmup_steps if steps is None else steps
    if warmup_steps < 0 or steps < 0 or warmup_steps + steps > task.episode_steps:
        raise ValueError(
            f"need warmup_steps, steps >= 0 with warmup_steps + steps <= episode_steps = "
            f"{task.episode_steps}, got {warmup_steps} and {steps}"
        )
    batch = BatchedPDE(task, 1)
    batch.seed([int(seed)])
    obs = batch.reset()
    states, observations, actions, rewards = [], [], [], []
    diverged = False
    for _ in range(warmup_steps):
        out = batch.step(np.zeros((1, task.n_actions)))
        obs, diverged = out["obs"], bool(out["diverged"][0])
        if diverged:
            break
    states.append(batch.states[0].copy())
    observations.append(obs[0].copy())
    state: Any = None
    for k in range(0 if diverged else steps):
        action, state = controller.predict(obs, state, np.array([k == 0]), deterministic=True)
        a = batch.check_action(np.asarray(action, dtype=np.float64).reshape(1, -1), 1)
        out = batch.step(a)
        if out["diverged"][0]:
            diverged = True
            break
        obs = out["obs"]
        states.append(batch.states[0].copy())
        observations.append(obs[0].copy())
        actions.append(a[0])
        rewards.append(float(out["reward"][0]))
    return Rollout(
        states=np.array(states),
        observations=np.array(observations),
        actions=np.array(actions).reshape(-1, task.n_actions),
        rewards=np.array(rewards, dtype=np.float64),
        diverged=diverged,
        start_step=warmup_steps,
    )


def plot_space_time(rollout: Rollout, task: PDETask, title: str = "") -> Any:
    r"""The closed loop in space and time.

    Burgers: the state :math:`x(t, \xi)` and the actuator commands :math:`u_i(t)` as
    heatmaps, colour scales symmetric about zero (the state's at the 99th percentile of
    :math:`|x|`, so a rough initial state does not wash out the rest; the colour bar then
    shows the clipping). Navier–Stokes: the grid mean of the
    tracking error :math:`|U(t) - U^{ref}(t)|` and the lid command against time.
    """
    import matplotlib.pyplot as plt

    if not isinstance(task, BurgersTask | NavierStokesTask):
        raise ValueError(f"plot_space_time draws Burgers and Navier-Stokes tasks, got {task!r}")
    if rollout.steps == 0:
        raise ValueError("the rollout has no controlled steps to draw")
    dt = task.solver.control_dt if isinstance(task, BurgersTask) else task.solver.dt
    index = rollout.start_step + np.arange(len(rollout.states))  # env steps of the states
    t = index * dt
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6), layout="constrained")
    if isinstance(task, BurgersTask):
        grid, h, n_u = task.solver.grid, task.solver.length / task.solver.n_grid, task.n_actions
        y = (grid[0] - h / 2, grid[-1] + h / 2)
        panels = (  # the state's scale at the 99th percentile, the commands' at the largest
            (left, rollout.states, (t[0] - dt / 2, t[-1] + dt / 2, *y), 0.99, r"$x(t, \xi)$"),
            (right, rollout.actions, (t[0], t[-1], 0.5, n_u + 0.5), 1.0, r"$u_i(t)$"),
        )
        style = {"cmap": "RdBu_r", "aspect": "auto", "origin": "lower", "interpolation": "nearest"}
        for ax, values, extent, q, label in panels:
            bound = float(np.quantile(np.abs(values), q)) or 1.0  # symmetric about zero
            image = ax.imshow(values.T, vmin=-bound, vmax=bound, extent=extent, **style)
            clipped = np.abs(values).max() > bound
            fig.colorbar(image, ax=ax, label=label, extend="both" if clipped else "neither")
        left.set(ylabel=r"$\xi$", title="state")
        right.set(ylabel="actuator $i$", title="actuator commands", yticks=range(1, n_u + 1))
    else:
        diff = rollout.states[..., :2] - task.velocity_ref[index]
        left.plot(t, np.linalg.norm(diff, axis=-1).mean(axis=(1, 2)), color="C0")
        left.set(ylabel=r"mean over the grid of $|U(t) - U^{ref}(t)|$", title="tracking error")
        lids = lid_schedule(len(task.velocity_ref), dt)[index[1:]]
        right.stairs(rollout.actions[:, 0], t, baseline=None, color="C0", label="command")
        right.stairs(lids, t, baseline=None, ls="--", color="0.4", label=r"lid of $U^{ref}$")
        right.axhline(task.action_ref, color="0.6", ls=":", label=r"cost reference $a_{ref}$")
        right.set(ylabel="lid velocity", title="lid command")
        right.legend(fontsize="small")
    for ax in (left, right):
        ax.set_xlabel("$t$ [s]")
    end = f", diverged after t = {t[-1]:.3g} s" if rollout.diverged else ""
    fig.suptitle(title or f"{type(task).__name__}: closed loop, {rollout.steps} steps{end}")
    return fig


def plot_velocity_field(rollout: Rollout, task: PDETask, step: int = -1, title: str = "") -> Any:
    """The Navier–Stokes velocity field at ``step`` of the rollout beside the reference field.

    Streamlines of the velocity over the speed as colour (one colour scale for both panels).
    """
    import matplotlib.pyplot as plt

    if not isinstance(task, NavierStokesTask):
        raise ValueError(f"plot_velocity_field needs a NavierStokesTask, got {type(task).__name__}")
    k = range(len(rollout.states))[step]  # IndexError outside the rollout
    fields = [rollout.states[k, ..., :2], task.velocity_ref[rollout.start_step + k]]
    speeds = [np.linalg.norm(f, axis=-1) for f in fields]
    vmax = max(float(s.max()) for s in speeds) or 1.0
    grid, h = task.solver.grid, task.solver.dx / 2  # rows are y, columns x
    extent = (grid[0] - h, grid[-1] + h, grid[0] - h, grid[-1] + h)
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.2), layout="constrained")
    for ax, field, speed, name in zip(axes, fields, speeds, ("closed loop", "reference")):  # noqa: B905
        image = ax.imshow(speed, origin="lower", extent=extent, cmap="viridis", vmin=0, vmax=vmax)
        if np.any(speed > 0):
            lines = {"color": "w", "linewidth": 0.7, "density": 1.1, "arrowsize": 0.8}
            ax.streamplot(grid, grid, field[..., 0], field[..., 1], **lines)
        ax.set(xlim=extent[:2], ylim=extent[2:], xlabel="$x$", title=name)
    axes[0].set_ylabel("$y$")
    fig.colorbar(image, ax=list(axes), label="speed $|U|$")
    t = (rollout.start_step + k) * task.solver.dt
    fig.suptitle(title or f"velocity at step {rollout.start_step + k} (t = {t:.3g} s)")
    return fig


def _curve(metrics: Mapping[str, Any]) -> tuple[Array, dict[str, Array]]:
    """Interactions and, per window, ``(mean, std)`` rows of a ``metrics.json`` curve."""
    curve = metrics.get("curve") or []
    if not curve:
        raise ValueError("metrics has no learning curve (its 'curve' list is empty or missing)")
    x = np.array([p["fom_interactions"] for p in curve], dtype=np.float64)
    windows = dict.fromkeys(w for p in curve for w in p["windows"])
    keys, empty = ("per_step_mean", "per_step_std"), dict[str, Any]()
    # None (a non-finite value in the JSON) becomes NaN
    rows = {w: [[p["windows"].get(w, empty).get(k) for p in curve] for k in keys] for w in windows}
    return x, {w: np.array(r, dtype=np.float64) for w, r in rows.items()}


def plot_learning_curve(
    metrics: Mapping[str, Any],
    baseline: Mapping[str, Any] | None = None,
    paper: Mapping[str, tuple[float, int]] | None = None,
    title: str = "",
) -> Any:
    """Reward per step (mean ± std over the evaluation seeds) against real interactions.

    One line per window of the run's curve (line style by window); a ``baseline`` run (say,
    model-free PPO) in a second colour; ``paper`` points ``label -> (per-step reward, real
    interactions)`` as markers. The y-axis is symlog when the rewards span over 2 decades,
    the x-axis when the interactions do.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    styles = ("-", "--", ":", "-.")
    ys, xs = [], []
    runs = [(metrics, "C0", "run")] + ([(baseline, "C1", "baseline")] if baseline else [])
    for run, colour, default in runs:
        x, windows = _curve(run)
        name = run.get("method") or default
        for i, (w, (mean, std)) in enumerate(windows.items()):
            std = np.nan_to_num(std)
            ax.plot(x, mean, styles[i % 4], color=colour, marker="o", ms=3, label=f"{name}: {w}")
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.15, lw=0)
            ys.append(mean)
        xs.append(x)
    if paper:
        rewards = np.array([float(r) for r, _ in paper.values()])
        counts = np.array([float(n) for _, n in paper.values()])
        label = "paper (its protocol)"
        ax.scatter(counts, rewards, marker="*", s=110, color="k", zorder=3, label=label)
        for label, r, n in zip(paper, rewards, counts, strict=True):
            ax.annotate(label, (n, r), textcoords="offset points", xytext=(5, 3), fontsize=8)
        ys.append(rewards)
        xs.append(counts)
    for set_scale, values in ((ax.set_yscale, ys), (ax.set_xscale, xs)):
        size = np.abs(np.concatenate(values))
        size = size[np.isfinite(size) & (size > 0)]
        if len(size) and size.max() / size.min() > 100:  # over 2 decades
            set_scale("symlog", linthresh=float(size.min()))
    ax.set_xlabel("real-env interactions")
    ax.set_ylabel("reward per step")
    ax.legend(fontsize="small")
    ax.set_title(title or f"learning curve ({metrics.get('preset', 'run')})")
    return fig


def _complex(pairs: Any) -> NDArray[np.complex128]:
    """``[[re, im], ...]`` (entries may be None) as complex numbers, the None ones dropped."""
    values = [complex(p[0], p[1]) for p in pairs or [] if p is not None and None not in p]
    return np.array(values, dtype=np.complex128)


def plot_eigenvalues(analysis: Mapping[str, Any], title: str = "") -> Any:
    """The latent spectra of ``analysis.json`` against the unit circle.

    Open-loop eigenvalues of each equilibrium (or of the fallback point), LQR closed-loop
    eigenvalues where a gain exists, and PPO's latent closed loop (``ppo_closed_loop``).
    """
    import matplotlib.pyplot as plt

    points = [(f"$z^*_{i}$", e) for i, e in enumerate(analysis.get("equilibria") or [])]
    if analysis.get("fallback"):
        points.append(("target (no equilibrium)", analysis["fallback"]))
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    angle = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(angle), np.sin(angle), color="0.6", lw=1, ls="--", label="unit circle")
    for i, (name, point) in enumerate(points):
        colour = f"C{i % 10}"
        eig = _complex(point.get("eigenvalues"))
        radius = point.get("spectral_radius")
        rho = "" if radius is None else rf", $\rho$ = {radius:.3g}"
        ax.scatter(
            eig.real, eig.imag, marker="x", s=50, color=colour, label=f"{name} open loop{rho}"
        )
        lqr = _complex(point.get("closed_loop_eigenvalues"))
        if len(lqr):
            ring = {"marker": "o", "s": 45, "facecolors": "none", "edgecolors": colour}
            ax.scatter(lqr.real, lqr.imag, label=f"{name} LQR", **ring)  # type: ignore[arg-type]
    loop = analysis.get("ppo_closed_loop") or {}
    ppo = _complex(loop.get("eigenvalues"))
    if len(ppo):
        label = "PPO and filter closed loop" if loop.get("with_observer") else "PPO closed loop"
        ax.scatter(ppo.real, ppo.imag, marker="^", s=45, color="k", label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(r"Re $\lambda$")
    ax.set_ylabel(r"Im $\lambda$")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1))
    run = f" of {analysis['run']}" if analysis.get("run") else ""
    ax.set_title(title or f"latent eigenvalues{run}")
    return fig


def _tensor(model: AESINDyC, x: Any) -> torch.Tensor:
    return torch.tensor(np.asarray(x), dtype=next(model.parameters()).dtype)  # a copy


def reconstruction_error(model: AESINDyC, buffer: TransitionBuffer) -> dict[str, float]:
    r"""Normalised reconstruction errors of both autoencoders over the whole buffer.

    .. math:: e_x = \frac{\sum_t \lVert o_t - \psi_x(\varphi_x(o_t))\rVert^2}
                         {\sum_t \lVert o_t - \bar o\rVert^2},

    and :math:`e_u` alike for the actions and the control autoencoder (``inf`` when a
    reconstruction is not finite).

    Returns
    -------
    dict
        ``{"state": e_x, "control": e_u}``.
    """
    if len(buffer) == 0:
        raise ValueError("reconstruction_error needs a non-empty buffer")
    with torch.no_grad():
        x, u = _tensor(model, buffer.observations), _tensor(model, buffer.actions)
        x_hat = model.decode(model.encode(x))
        u_hat = model.control_ae.decode(model.encode_control(u))
        return {"state": normalised_error(x, x_hat), "control": normalised_error(u, u_hat)}


def plot_reconstruction(
    model: AESINDyC, buffer: TransitionBuffer, n: int = 1, image: bool | None = None
) -> Any:
    r"""``n`` held-out observations against their reconstructions :math:`\psi_x(\varphi_x(o))`.

    The observations are spread over the validation episodes of the surrogate's default
    split (``val_fraction=0.2, seed=0``). 1-D observations (Burgers sensors) are drawn as
    lines; Navier–Stokes velocity fields (``2 m^2`` values in (row, column, component) order)
    as images of the speed :math:`|(u, v)|`. The title gives :func:`reconstruction_error`.

    Parameters
    ----------
    image : bool, optional
        Draw speed images (default: when ``n_obs = 2 m^2`` with ``m >= 10``).
    """
    import matplotlib.pyplot as plt

    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    error = reconstruction_error(model, buffer)["state"]
    _, val = stable_split(buffer, 0.2, 0) if len(buffer) > 1 else (None, np.arange(len(buffer)))
    rows = val[np.linspace(0, len(val) - 1, n).round().astype(int)]
    obs = np.asarray(buffer.observations[rows])
    with torch.no_grad():
        recon = model.decode(model.encode(_tensor(model, obs))).double().numpy()
    m = int(np.sqrt(buffer.n_obs / 2))
    square = 2 * m * m == buffer.n_obs
    if image and not square:
        raise ValueError(f"image=True needs n_obs = 2 m^2, got {buffer.n_obs}")
    if image or (image is None and square and m >= 10):
        speed = [np.linalg.norm(a.reshape(n, m, m, 2), axis=-1) for a in (obs, recon)]
        vmax = max(float(s.max()) for s in speed) or 1.0
        size = (6.5, 3 * n + 0.4)
        fig, axes = plt.subplots(n, 2, figsize=size, layout="constrained", squeeze=False)
        for i, ax_row in enumerate(axes):
            for ax, s, name in zip(ax_row, speed, ("observation", "reconstruction"), strict=True):
                shown = ax.imshow(s[i], origin="lower", cmap="viridis", vmin=0, vmax=vmax)
                ax.set_title(f"{name} {rows[i]}", fontsize="small")
                ax.set(xticks=[], yticks=[])
        fig.colorbar(shown, ax=axes, label="speed $|(u, v)|$")
    else:
        size = (7, 2.4 * n + 0.6)
        fig, axes = plt.subplots(n, 1, figsize=size, layout="constrained", squeeze=False)
        for i, ax in enumerate(axes[:, 0]):
            ax.plot(obs[i], color="k", lw=1, label="observation $o$")
            ax.plot(recon[i], color="C1", ls="--", label=r"$\psi_x(\varphi_x(o))$")
            ax.set_ylabel(f"transition {rows[i]}")
        axes[0, 0].legend(fontsize="small")
        axes[-1, 0].set_xlabel("sensor")
    fig.suptitle(
        rf"state reconstruction error $\|o - \psi(\varphi(o))\|^2 / \|o - \bar o\|^2$ = {error:.3g}"
    )
    return fig


def plot_latent_trajectories(
    model: AESINDyC, buffer: TransitionBuffer, episode: int | None = None
) -> Any:
    r"""Encoded latent states of one episode against the latent model's rollout.

    Solid: :math:`\varphi_x(o_t)`; dashed: :math:`z_{t+1} = \Theta(z_t, \varphi_u(u_t))\Xi`
    from :math:`z_0 = \varphi_x(o_0)` under the recorded actions, cut where it leaves
    ``|z| <= 1e6`` or stops being finite.

    Parameters
    ----------
    episode : int, optional
        An episode id of the buffer (default: that of its last transition).
    """
    import matplotlib.pyplot as plt

    if len(buffer) == 0:
        raise ValueError("plot_latent_trajectories needs a non-empty buffer")
    ids = buffer.episode_ids
    episode = int(ids[-1]) if episode is None else int(episode)
    rows = np.flatnonzero(ids == episode)
    if not len(rows):
        raise ValueError(f"episode {episode} is not in the buffer; it holds {np.unique(ids)}")
    obs = np.vstack([buffer.observations[rows], buffer.next_observations[rows[-1:]]])
    with torch.no_grad():
        z = model.encode(_tensor(model, obs))
        rolled = model.rollout(z[:1], _tensor(model, buffer.actions[rows])[None])[0]
        encoded = z.double().numpy()
        path = np.vstack([encoded[:1], rolled.double().numpy()])
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(path).all(axis=1) | (np.abs(path).max(axis=1) > LATENT_BOUND)
    cut = int(np.argmax(bad)) if bad.any() else len(path)
    t = buffer.steps[rows[0]] + np.arange(len(obs))
    n_lat = encoded.shape[1]
    size = (7, 1.5 * n_lat + 1)
    fig, axes = plt.subplots(
        n_lat, 1, figsize=size, sharex=True, layout="constrained", squeeze=False
    )
    rollout_label = "latent rollout" + (f" (diverged at t = {t[cut]})" if cut < len(path) else "")
    axes = axes[:, 0]
    for i, ax in enumerate(axes):
        ax.plot(t, encoded[:, i], color=f"C{i % 10}", label=r"$\varphi_x(o_t)$")
        ax.plot(t[:cut], path[:cut, i], "--", color=f"C{i % 10}", label=rollout_label)
        if 0 < cut < len(path):
            ax.plot(t[cut - 1], path[cut - 1, i], "x", color="k", ms=8)
        ax.set_ylabel(f"$z_{{{i + 1}}}$")
    axes[0].legend(fontsize="small", loc="upper right")
    axes[-1].set_xlabel("step $t$")
    fig.suptitle(f"latent states of episode {episode}")
    return fig
