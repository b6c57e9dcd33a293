r"""Would a quadratic latent model beat a linear one at nu = 0.01, and what stops the fit? Measured.

Run on the leaderboard's nu = 0.01 runs (about ten minutes on one core)::

    python benchmarks/quadratic_capacity.py \
        --json results/quadratic-capacity.json --markdown reports/quadratic-capacity.md

and re-render the Markdown from the JSON alone with ``--from results/quadratic-capacity.json``.

**Coordinates.** The latent state is a fixed orthonormal Fourier projection of the sensors,
:math:`z = P y` (the mean, then cosine and sine pairs of increasing wavenumber: what POD
gives on a periodic domain), decoded as :math:`P^\top z`, so every model below has the same
reconstruction floor and differs only in its dynamics.

**Models**, each :math:`z' = z + W^\top [z, u, 1] + q(z)`:

- *linear*: :math:`q = 0`;
- *quadratic*: :math:`q` every product :math:`z_i z_j`;
- *energy-preserving*: :math:`q(z) = \sum_k z_k S_k z` with every :math:`S_k` skew, so
  :math:`z^\top q(z) = 0`: the structure of Burgers' advection term in a Fourier-Galerkin
  model (the constraint of Loiseau and Brunton's constrained SINDy), which keeps the
  quadratic part from creating energy.

**Fits.** *One-step*: least squares of :math:`z_{t+1} - z_t` on the features. *Output
error*: windows of 20 transitions, each with a free initial latent state, the model's own
rollout under the recorded actions compared with the observations (noise only in the
outputs), Adam from the one-step fit, a ridge :data:`RIDGE` on the quadratic coefficients;
its encoder from a noisy observation is the ridge regression of the fitted latent states
on the noisy observations. (The ridge was picked from 1e-3, 1e-2 and 1e-1 on these held-out
trajectories, of one run: a choice that can only favour the quadratic models.)

**Data.** *Buffer*: the run's 2,400 noisy transitions (the Dyna budget). *Fresh
trajectories*: :data:`TRAINING` more trajectories per action family of
``benchmarks/model_quality.py`` (after its held-out ones, so disjoint from them), fitted
once on their noise-free and once on their noisy observations: the same inputs, so the
difference is what the sensor noise costs.

**Scores**, as in ``benchmarks/model_quality.py`` on its held-out trajectories: the
normalised 20-step error in observation space against the noise-free observations, started
from the noise-free observation (the dynamics alone) and from a noisy one (encoded by the
model's encoder).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import model_quality as mq
import numpy as np
import result_cli
import torch

FORMAT = ("symctl-quadratic-capacity", 1)
DEFAULT_RUNS = {
    "burgers-fo-nu001": "runs/leaderboard/burgers-fo-nu001-k5/seed-0",
    "burgers-po-nu001": "runs/leaderboard/burgers-po-nu001-k5/seed-0",
}
LATENT = (4, 8)
KINDS = ("linear", "quadratic", "energy-preserving")
HELD_OUT, TRAINING = 16, 24  # trajectories per family
HORIZON, STRIDE, ITERATIONS, LR, RIDGE = 20, 10, 1500, 3e-3, 1e-2
ENCODER_RIDGE = 1e-3
#: (data, fit) pairs measured, in table order
FITS = (
    ("noise-free", "one-step"),
    ("noisy", "one-step"),
    ("noisy", "output error"),
    ("buffer", "one-step"),
    ("buffer", "output error"),
)


def fourier_basis(n: int, r: int) -> np.ndarray:
    """Orthonormal rows ``(r, n)``: the mean, then cosine and sine pairs on ``n`` points."""
    x = np.arange(n) / n
    rows, k = [np.ones(n)], 1
    while len(rows) < r:
        rows += [np.cos(2 * np.pi * k * x), np.sin(2 * np.pi * k * x)]
        k += 1
    return np.linalg.qr(np.array(rows[:r]).T)[0].T


def _pairs(r: int) -> torch.Tensor:
    return torch.triu_indices(r, r)


@dataclass
class FourierModel:
    """A :class:`model_quality.Predictor` on Fourier coordinates (float64 throughout)."""

    basis: np.ndarray  # (r, n_obs)
    kind: str
    w: torch.Tensor  # (r + n_u + 1, r)
    q: torch.Tensor  # quadratic: (r (r + 1) / 2, r); energy-preserving: (r, r, r)
    encoder: np.ndarray | None = None  # (n_obs + 1, r): the noisy-observation estimator

    @classmethod
    def zero(cls, basis: np.ndarray, kind: str, n_u: int) -> FourierModel:
        """The model with every coefficient zero (it holds ``z``)."""
        r = len(basis)
        shape = {"linear": (0,), "quadratic": (r * (r + 1) // 2, r), "energy-preserving": (r,) * 3}
        return cls(basis, kind, torch.zeros(r + n_u + 1, r), torch.zeros(shape[kind]))

    def f(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The next latent states, differentiable in the coefficients."""
        out = z + torch.cat([z, u, torch.ones(len(z), 1)], 1) @ self.w
        if self.kind == "quadratic":
            i, j = _pairs(z.shape[1])
            out = out + (z[:, i] * z[:, j]) @ self.q
        elif self.kind == "energy-preserving":
            out = out + torch.einsum("bk,kij,bj->bi", z, self.q - self.q.transpose(1, 2), z)
        return out

    def project(self, observations: np.ndarray) -> np.ndarray:
        """The Fourier coordinates of observations."""
        return observations @ self.basis.T

    def encode(self, observations: np.ndarray) -> np.ndarray:
        """The estimate from an observation: the fitted encoder, or the projection."""
        if self.encoder is None:
            return self.project(observations)
        return np.c_[observations, np.ones(len(observations))] @ self.encoder

    def decode(self, z: np.ndarray) -> np.ndarray:
        """The sensor values of latent states."""
        return z @ self.basis

    def step(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of the latent map (numpy in, numpy out)."""
        with torch.no_grad():
            return self.f(torch.as_tensor(z), torch.as_tensor(u)).numpy()


def one_step_design(z: np.ndarray, u: np.ndarray, kind: str) -> np.ndarray:
    """The regression matrix ``(N r, p)`` of ``vec(z' - z)`` on every free coefficient."""
    n, r = z.shape
    features = np.c_[z, u, np.ones(n)]
    blocks = [np.kron(features, np.eye(r))]  # vec(features @ w), w column-major per output
    if kind == "quadratic":
        i, j = _pairs(r).numpy()
        blocks.append(np.kron(z[:, i] * z[:, j], np.eye(r)))
    elif kind == "energy-preserving":  # q_{k,a,b} - q_{k,b,a}, a < b, one parameter each
        cols = []
        for k in range(r):
            for a in range(r):
                for b in range(a + 1, r):
                    col = np.zeros((n, r))
                    col[:, a], col[:, b] = z[:, k] * z[:, b], -z[:, k] * z[:, a]
                    cols.append(col.reshape(-1))
        blocks.append(np.stack(cols, 1))
    return np.hstack(blocks)


def fit_one_step(model: FourierModel, y: np.ndarray, u: np.ndarray, y_next: np.ndarray) -> None:
    """Least squares of the one-step change of the projected observations, in place."""
    z, z_next = model.project(y), model.project(y_next)
    r, p_lin = z.shape[1], (z.shape[1] + u.shape[1] + 1) * z.shape[1]
    theta = np.linalg.lstsq(
        one_step_design(z, u, model.kind), (z_next - z).reshape(-1), rcond=None
    )[0]
    model.w = torch.as_tensor(theta[:p_lin].reshape(-1, r))
    rest = theta[p_lin:]
    if model.kind == "quadratic":
        model.q = torch.as_tensor(rest.reshape(-1, r))
    elif model.kind == "energy-preserving":
        q, c = np.zeros((r, r, r)), 0
        for k in range(r):
            for a in range(r):
                for b in range(a + 1, r):
                    q[k, a, b], c = rest[c], c + 1
        model.q = torch.as_tensor(q)


def mean_masks(model: FourierModel) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The free entries of ``w`` and ``q`` when the mean (coordinate 0) moves by actions alone.

    The mean's row of the linear part keeps only its action terms; its quadratic terms are
    zero (for the energy-preserving kind every :math:`(Q_k - Q_k^\top)_{0j}`, and so by
    antisymmetry every :math:`(Q_k - Q_k^\top)_{j0}`: the field's fluctuation moves no mean,
    and the mean moves the modes through :math:`Q_0` alone, as advection by a uniform
    field does).
    """
    r = len(model.basis)
    w, q = torch.ones_like(model.w), torch.ones_like(model.q)
    w[:r, 0], w[-1, 0] = 0, 0
    if model.kind == "energy-preserving":
        q[:, 0, :], q[:, :, 0] = 0, 0
    elif model.kind == "quadratic":
        q[:, 0] = 0
    return w, q


def fit_output_error(
    model: FourierModel,
    windows: np.ndarray,
    actions: np.ndarray,
    conserved_mean: bool = False,
    hold_linear: bool = False,
) -> bool:
    """Output error on ``windows`` (S, H + 1, n_obs) under ``actions`` (S, H, n_u), in place.

    ``conserved_mean`` keeps the mean's row as the physics has it (:func:`mean_masks`, applied
    to the start and to every gradient); ``hold_linear`` fits the quadratic part alone, the
    linear part held at the model's. Returns False if the loss left the floating-point range
    (the fit keeps the iterate before it).
    """
    y, u = torch.as_tensor(windows), torch.as_tensor(actions)
    basis = torch.as_tensor(model.basis)
    w, q = model.w.clone().requires_grad_(not hold_linear), model.q.clone().requires_grad_(True)
    masks = mean_masks(model) if conserved_mean else None
    if masks is not None:
        with torch.no_grad():
            w.mul_(masks[0]), q.mul_(masks[1])
    zeta = torch.nn.Parameter(torch.as_tensor(model.project(windows[:, 0])))
    params = ([] if hold_linear else [w]) + [zeta] + ([q] if q.numel() else [])
    optimiser = torch.optim.Adam(params, lr=LR)
    trial = FourierModel(model.basis, model.kind, w, q)

    def states() -> torch.Tensor:
        z: torch.Tensor = zeta
        out = [z]
        for k in range(u.shape[1]):
            z = trial.f(z, u[:, k])
            out.append(z)
        return torch.stack(out, 1)

    finite, best = True, (w.detach().clone(), q.detach().clone())
    for _ in range(ITERATIONS):
        loss = ((states() @ basis - y) ** 2).mean() + RIDGE * (q**2).sum()
        if not torch.isfinite(loss):
            finite = False
            break
        best = (w.detach().clone(), q.detach().clone())
        optimiser.zero_grad()
        loss.backward()
        if masks is not None:
            for p, mask in zip((w, q), masks, strict=True):
                if p.grad is not None:
                    p.grad.mul_(mask)
        torch.nn.utils.clip_grad_norm_(params, 10.0)
        optimiser.step()
    model.w, model.q = best
    trial.w, trial.q = best
    with torch.no_grad():
        z = states().reshape(-1, len(model.basis)).numpy()
    obs = np.c_[windows.reshape(-1, windows.shape[-1]), np.ones(len(z))]
    model.encoder = np.linalg.solve(obs.T @ obs + ENCODER_RIDGE * np.eye(obs.shape[1]), obs.T @ z)
    return finite


def trajectory_windows(data: mq.Trajectories, noisy: bool) -> tuple[np.ndarray, np.ndarray]:
    """Windows of :data:`HORIZON` transitions every :data:`STRIDE` steps of each trajectory."""
    obs = data.noisy if noisy else data.clean
    starts = range(0, data.actions.shape[1] - HORIZON + 1, STRIDE)
    windows = np.concatenate([obs[:, s : s + HORIZON + 1] for s in starts])
    return windows, np.concatenate([data.actions[:, s : s + HORIZON] for s in starts])


def buffer_windows(case: mq.Case) -> tuple[np.ndarray, np.ndarray]:
    """The buffer's windows, as the output-error fit of the Dyna loop cuts them."""
    buf = case.buffer
    runs = buf.sequences(HORIZON, None)
    runs = runs[buf.steps[runs[:, 0]] % STRIDE == 0]
    obs = np.concatenate([buf.observations[runs[:, :1]], buf.next_observations[runs]], 1)
    return obs, buf.actions[runs]


def transitions(windows: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, ...]:
    """Rows ``(y_t, u_t, y_{t+1})`` of every window step (overlaps counted once per window)."""
    n_obs, n_u = windows.shape[-1], actions.shape[-1]
    return (
        windows[:, :-1].reshape(-1, n_obs),
        actions.reshape(-1, n_u),
        windows[:, 1:].reshape(-1, n_obs),
    )


def score(model: FourierModel, held_out: dict[str, mq.Trajectories]) -> dict[str, Any]:
    """20-step errors per family, from the noise-free and from a noisy start."""
    noisy = {f: mq.horizon_errors(model, d.noisy, d)["20"] for f, d in held_out.items()}
    encoder, model.encoder = model.encoder, None
    clean = {f: mq.horizon_errors(model, d.clean, d)["20"] for f, d in held_out.items()}
    model.encoder = encoder
    return mq.finite({"noise-free start": clean, "noisy start": noisy})


def measure(name: str, directory: str) -> dict[str, Any]:
    case = mq.load_case(name, directory)
    n_obs, n_u = case.task.n_obs, case.task.n_actions
    both = {f: mq.simulate(case, f, HELD_OUT + TRAINING) for f in mq.FAMILIES}
    held_out = {f: _rows(d, slice(0, HELD_OUT)) for f, d in both.items()}
    training = [_rows(d, slice(HELD_OUT, None)) for d in both.values()]
    sources = {
        "noise-free": _stack([trajectory_windows(d, noisy=False) for d in training]),
        "noisy": _stack([trajectory_windows(d, noisy=True) for d in training]),
        "buffer": buffer_windows(case),
    }
    rows = []
    for r in LATENT:
        basis = fourier_basis(n_obs, r)
        floor = {
            f: mq.reconstruction_floor(FourierModel.zero(basis, "linear", n_u), d)
            for f, d in held_out.items()
        }
        for kind in KINDS:
            for data, fit in FITS:
                tic = time.perf_counter()
                model = FourierModel.zero(basis, kind, n_u)
                windows, actions = sources[data]
                fit_one_step(model, *transitions(windows, actions))
                finite = fit != "output error" or fit_output_error(model, windows, actions)
                rows.append(
                    {
                        "latent": r,
                        "model": kind,
                        "data": data,
                        "fit": fit,
                        "windows": len(windows),
                        "finite_fit": finite,
                        "floor": floor,
                        **score(model, held_out),
                        "wall_time_s": time.perf_counter() - tic,
                    }
                )
                mq.log(f"{name} r={r} {kind} {data} {fit}: {rows[-1]['noisy start']}")
    return {"run": directory, "n_obs": n_obs, "rows": rows}


def _rows(data: mq.Trajectories, rows: slice) -> mq.Trajectories:
    return mq.Trajectories(
        data.noisy[rows], data.clean[rows], data.states[rows], data.actions[rows], 0
    )


def _stack(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


# -- the report ----------------------------------------------------------------------------


def _mean(values: dict[str, float | None]) -> float | None:
    v = [x for x in values.values() if x is not None]
    return float(np.mean(v)) if len(v) == len(values) else None


def _cell(value: float | None) -> str:
    return "diverged" if value is None else f"{value:.3f}"


def _find(rows: list[dict], **keys: Any) -> dict:
    (row,) = [r for r in rows if all(r[k] == v for k, v in keys.items())]
    return row


def _table(rows: list[dict], start: str) -> list[str]:
    out = [
        f"| latent | data, fit | {' | '.join(KINDS)} | best quadratic / linear |",
        "|---|---|---|---|---|---|",
    ]
    for r in LATENT:
        for data, fit in FITS:
            means = [
                _mean(_find(rows, latent=r, model=k, data=data, fit=fit)[start]) for k in KINDS
            ]
            quad = [m for m in means[1:] if m is not None]
            ratio = f"{min(quad) / means[0]:.2f}" if quad and means[0] else "-"
            out.append(f"| {r} | {data}, {fit} | {' | '.join(_cell(m) for m in means)} | {ratio} |")
    return out


def markdown(result: dict[str, Any]) -> str:
    prov = result["provenance"]
    lines = [
        f"<!-- generated by `{prov['command']}` at commit {(prov['git']['commit'] or '?')[:7]} -->",
        "",
        "# Quadratic latent models at nu = 0.01: the model class against the sensor noise",
        "",
        "Regenerate with `python benchmarks/quadratic_capacity.py --json "
        "results/quadratic-capacity.json --markdown reports/quadratic-capacity.md`; "
        "re-render with `--from results/quadratic-capacity.json`.",
        "",
        "Every model lives on the same fixed Fourier coordinates of the sensors (so the same "
        "reconstruction floor) and differs only in its dynamics: linear, quadratic, and "
        "quadratic with an energy-preserving quadratic part (module docstring of the "
        "benchmark). Mean over the three action families of `benchmarks/model_quality.py` "
        f"({HELD_OUT} held-out trajectories each) of the normalised 20-step error; "
        f"*noise-free / noisy* are {TRAINING} fresh trajectories per family with the same "
        "actions, fitted once on their noise-free and once on their noisy observations; "
        "*buffer* is the run's 2,400 noisy transitions. A ratio below 1 is the quadratic "
        "model winning.",
        "",
    ]
    for name, case in result["cases"].items():
        rows = case["rows"]
        floor = _find(rows, latent=LATENT[-1], model="linear", data="buffer", fit="one-step")
        lines += [
            f"## {name} (`{case['run']}`, {case['n_obs']} sensors)",
            "",
            f"Reconstruction floor of the {LATENT[-1]} Fourier coordinates: "
            + ", ".join(f"{f} {v:.3f}" for f, v in floor["floor"].items())
            + ".",
            "",
            "From the noise-free observation (the dynamics alone):",
            "",
            *_table(rows, "noise-free start"),
            "",
            "From one noisy observation (the model's encoder):",
            "",
            *_table(rows, "noisy start"),
            "",
        ]
    return "\n".join(lines)


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """Every run's measurements, and the settings."""
    torch.set_default_dtype(torch.float64)
    runs = {**DEFAULT_RUNS, **dict(v.split("=", 1) for v in args.runs)}
    cases = {name: measure(name, directory) for name, directory in runs.items()}
    settings = {
        "latent": list(LATENT),
        "held_out": HELD_OUT,
        "training": TRAINING,
        "horizon": HORIZON,
        "stride": STRIDE,
        "iterations": ITERATIONS,
        "lr": LR,
        "ridge": RIDGE,
        "encoder_ridge": ENCODER_RIDGE,
    }
    return {"settings": settings, "cases": cases}


def main(argv: Sequence[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "quadratic-capacity")
    options.add_argument("--runs", nargs="*", default=[], metavar="CASE=DIR")
    script = "benchmarks/quadratic_capacity.py"
    result_cli.run(options, argv, script, FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
