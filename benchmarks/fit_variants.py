r"""Nonlinear autoencoders and bagged ensembles for the output-error fit: do they help? Measured.

Run on the leaderboard's runs of the default FO presets (about ten minutes on one core)::

    python benchmarks/fit_variants.py \
        --json results/fit-variants.json --markdown reports/fit-variants.md

and re-render the Markdown from the JSON alone with ``--from results/fit-variants.json``.

On each run's buffer, every variant starts from the instrumental initialisation of
``benchmarks/model_quality.py`` (linear autoencoders of the run's latent sizes) and is
fitted by output error as the default presets' fresh last refit is (1,500 iterations,
windows of 20), unthresholded:

- ``output error``: that fit, linear autoencoders and library (the default presets' model;
  on FO the conserved coordinate held as the presets' fit holds it, ``OutputErrorFit.hold_mean``,
  and in the bagged members too);
- ``tanh autoencoders``: both autoencoders made nonlinear, :data:`HIDDEN` tanh units, set
  to the linear start through units in their linear range (gain :data:`GAIN`; the other
  units start near zero), then the same fit (only the conserved update held);
- ``tanh autoencoders, quadratic``: the same with the quadratic library;
- ``bagged, median``: :data:`MEMBERS` fits on random :data:`SUBSAMPLE` of the buffer's
  episodes (subagging, as E-SINDy does with bootstraps), one model of the element-wise median
  of their parameters (they share the start, so their coordinates agree);
- ``bagged, mean prediction``: the same members, their decoded predictions averaged (not a
  single sparse model: the bound on what bagging can give).

The deployed model of the run is measured beside them. Scores as in
``benchmarks/model_quality.py`` on its held-out trajectories: the normalised 20-step error
per action family, from one encoded noisy observation and from the noise-free one.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import time
from collections.abc import Sequence
from typing import Any, cast

import model_quality as mq
import numpy as np
import result_cli
import torch

from symctl.surrogate import AESINDyC, OutputErrorFit, fit_output_error
from symctl.surrogate.autoencoder import Autoencoder

FORMAT = ("symctl-fit-variants", 1)
DEFAULT_RUNS = {
    "burgers-fo-nu001": "runs/leaderboard/burgers-fo-nu001-k5/seed-0",
    "burgers-fo": "runs/leaderboard/burgers-fo-k5/seed-0",
}
VARIANTS = (
    "deployed",
    "output error",
    "tanh autoencoders",
    "tanh autoencoders, quadratic",
    "bagged, median",
    "bagged, mean prediction",
)
HIDDEN, GAIN = 32, 0.05
MEMBERS, SUBSAMPLE = 5, 0.8
HELD_OUT = 16


@torch.no_grad()
def _tanh_copy(linear: Autoencoder, hidden: int, gain: float, rng: torch.Generator) -> Autoencoder:
    """A tanh autoencoder equal to the linear ``linear`` to first order at zero.

    ``k`` hidden units carry ``gain`` times the linear coordinates (tanh's linear range) and
    the next layer divides by it; the other units get weights of 1e-2 scale, so they start
    nearly disconnected but have gradients.
    """
    k = linear.n_latent
    out = Autoencoder(linear.n_in, hidden, k, activation="tanh")
    out.mean.copy_(linear.mean)
    out.scale.copy_(linear.scale)
    e1, e2 = cast(torch.nn.Linear, linear.encoder[0]), cast(torch.nn.Linear, linear.encoder[2])
    d1, d2 = cast(torch.nn.Linear, linear.decoder[0]), cast(torch.nn.Linear, linear.decoder[2])
    encode_w = e2.weight[:, :k] @ e1.weight[:k]  # the linear maps themselves
    encode_b = e2.weight[:, :k] @ e1.bias[:k] + e2.bias
    decode_w = d2.weight[:, :k] @ d1.weight[:k]
    decode_b = d2.weight[:, :k] @ d1.bias[:k] + d2.bias
    modules = (out.encoder[0], out.encoder[2], out.decoder[0], out.decoder[2])
    layers = [cast(torch.nn.Linear, m) for m in modules]
    for layer in layers:
        layer.weight.copy_(1e-2 * torch.randn(layer.weight.shape, generator=rng))
        layer.bias.zero_()
    o1, o2, p1, p2 = layers
    o1.weight[:k], o1.bias[:k] = gain * encode_w, gain * encode_b
    o2.weight[:, :k] = torch.eye(k) / gain
    p1.weight[:k] = gain * torch.eye(k)
    p1.bias[:k] = 0.0
    p2.weight[:, :k] = decode_w / gain
    p2.bias.copy_(decode_b)
    return out


def tanh_model(start: AESINDyC, degree: int, seed: int = 0) -> AESINDyC:
    """``start`` (linear autoencoders) with tanh autoencoders and a library of ``degree``."""
    arch = dataclasses.replace(
        start.architecture,
        activation="tanh",
        hidden_state=HIDDEN,
        hidden_control=HIDDEN,
        state_degree=degree,
    )
    model = AESINDyC(arch)
    rng = torch.Generator().manual_seed(seed)
    model.state_ae = _tanh_copy(start.state_ae, HIDDEN, GAIN, rng)
    model.control_ae = _tanh_copy(start.control_ae, HIDDEN, GAIN, rng)
    with torch.no_grad():  # the start's rows of Xi carry over, the others start at zero
        model.xi.zero_()
        old = [tuple(e) for e in start.library.exponents]
        for i, e in enumerate(model.library.exponents):
            if tuple(e) in old:
                model.xi[i] = start.xi[old.index(tuple(e))]
        model.xi.mul_(model.mask)  # (the architecture's mask: a conserved coordinate's)
    return model


class MeanPrediction:
    """Members' decoded rollouts averaged (a :class:`model_quality.Predictor` in obs space)."""

    def __init__(self, members: list[mq.TorchModel]) -> None:
        self.members = members

    def encode(self, observations: np.ndarray) -> np.ndarray:
        """Every member's latent state, side by side."""
        return np.concatenate([m.encode(observations) for m in self.members], axis=1)

    def _split(self, z: np.ndarray) -> list[np.ndarray]:
        return np.split(z, len(self.members), axis=1)

    def decode(self, z: np.ndarray) -> np.ndarray:
        """The mean of the members' decoded observations."""
        return np.mean([m.decode(p) for m, p in zip(self.members, self._split(z), strict=True)], 0)

    def step(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Every member one step on."""
        parts = zip(self.members, self._split(z), strict=True)
        return np.concatenate([m.step(p, u) for m, p in parts], axis=1)


def median_model(members: list[AESINDyC]) -> AESINDyC:
    """One model of the element-wise median of the members' parameters."""
    out = copy.deepcopy(members[0])
    states = [m.state_dict() for m in members]
    out.load_state_dict(
        {
            k: torch.stack([s[k].double() for s in states]).median(0).values.to(v.dtype)
            for k, v in states[0].items()
        }
    )
    return out


def subsample(buffer: Any, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """The transitions of a random ``fraction`` of the buffer's episodes."""
    episodes = np.unique(buffer.episode_ids)
    keep = rng.choice(episodes, max(1, round(fraction * len(episodes))), replace=False)
    return np.flatnonzero(np.isin(buffer.episode_ids, keep))


def score(model: mq.Predictor, held_out: dict[str, mq.Trajectories]) -> dict[str, Any]:
    """20-step errors per family from the encoded noisy and from the noise-free observation."""
    return mq.finite(
        {
            "noisy start": {
                f: mq.horizon_errors(model, d.noisy, d)["20"] for f, d in held_out.items()
            },
            "noise-free start": {
                f: mq.horizon_errors(model, d.clean, d)["20"] for f, d in held_out.items()
            },
        }
    )


def measure(name: str, directory: str) -> dict[str, Any]:
    case = mq.load_case(name, directory)
    held_out = {f: mq.simulate(case, f, HELD_OUT) for f in mq.FAMILIES}
    settings = OutputErrorFit()  # the tanh autoencoders: only the update is held
    linear = OutputErrorFit(hold_mean=mq.holds_mean(case))  # as the presets' fit
    rows: dict[str, Any] = {}

    def record(variant: str, predictor: mq.Predictor, tic: float, **extra: Any) -> None:
        rows[variant] = {
            **score(predictor, held_out),
            "wall_time_s": time.perf_counter() - tic,
            **extra,
        }
        mq.log(f"{name} {variant}: {rows[variant]['noisy start']}")

    record("deployed", mq.TorchModel(copy.deepcopy(case.deployed)), time.perf_counter())
    start = mq.instrumental_start(case, 1)
    tic = time.perf_counter()
    plain = copy.deepcopy(start)
    fit_output_error(plain, case.buffer, settings=linear)
    record("output error", mq.TorchModel(plain), tic)
    for variant, degree in (("tanh autoencoders", 1), ("tanh autoencoders, quadratic", 2)):
        tic = time.perf_counter()
        model = tanh_model(start if degree == 1 else mq.instrumental_start(case, 2), degree)
        result = fit_output_error(model, case.buffer, settings=settings)
        record(variant, mq.TorchModel(model), tic, diverged_iteration=result.diverged_iteration)
    tic = time.perf_counter()
    rng = np.random.default_rng(0)
    members = []
    for _ in range(MEMBERS):
        member = copy.deepcopy(start)
        fit_output_error(member, case.buffer, subsample(case.buffer, SUBSAMPLE, rng), linear)
        members.append(member)
    record("bagged, median", mq.TorchModel(median_model(members)), tic)
    record("bagged, mean prediction", MeanPrediction([mq.TorchModel(m) for m in members]), tic)
    return {"run": directory, "hold_mean": linear.hold_mean, "variants": rows}


# -- the report ----------------------------------------------------------------------------


def _mean(values: dict[str, float | None]) -> float | None:
    v = [x for x in values.values() if x is not None]
    return float(np.mean(v)) if len(v) == len(values) else None


def _cell(value: float | None) -> str:
    return "diverged" if value is None else f"{value:.3f}"


def markdown(result: dict[str, Any]) -> str:
    prov = result["provenance"]
    lines = [
        f"<!-- generated by `{prov['command']}` at commit {(prov['git']['commit'] or '?')[:7]} -->",
        "",
        "# Nonlinear autoencoders and bagging for the output-error fit",
        "",
        "Regenerate with `python benchmarks/fit_variants.py --json results/fit-variants.json "
        "--markdown reports/fit-variants.md`; re-render with `--from results/fit-variants.json`.",
        "",
        "Each variant is fitted to the run's buffer from the same instrumental start as the "
        "default presets' fresh last refit (module docstring of the benchmark), unthresholded; "
        "`deployed` is the run's own sparse model. Normalised 20-step error on the held-out "
        f"trajectories of `benchmarks/model_quality.py` ({HELD_OUT} per action family): "
        "random / smooth / closed-loop, and their mean.",
        "",
    ]
    for name, case in result["cases"].items():
        lines += [f"## {name} (`{case['run']}`)", ""]
        for start in ("noisy start", "noise-free start"):
            lines += [
                f"From the {start.removesuffix(' start')} observation:",
                "",
                "| variant | random | smooth | closed-loop | mean | fit time |",
                "|---|---|---|---|---|---|",
            ]
            for variant in VARIANTS:
                row = case["variants"][variant]
                cells = [_cell(row[start][f]) for f in mq.FAMILIES]
                lines.append(
                    f"| {variant} | {' | '.join(cells)} | {_cell(_mean(row[start]))} | "
                    f"{row['wall_time_s']:.0f} s |"
                )
            lines.append("")
    return "\n".join(lines)


def measure_all(args: argparse.Namespace) -> dict[str, Any]:
    """Every run's measurements, and the settings."""
    runs = {**DEFAULT_RUNS, **dict(v.split("=", 1) for v in args.runs)}
    cases = {name: measure(name, directory) for name, directory in runs.items()}
    settings = {
        "hidden": HIDDEN,
        "gain": GAIN,
        "members": MEMBERS,
        "subsample": SUBSAMPLE,
        "held_out": HELD_OUT,
        "fit": dataclasses.asdict(OutputErrorFit()),
    }
    return {"settings": settings, "cases": cases}


def main(argv: Sequence[str] | None = None) -> None:
    options = result_cli.parser(__doc__, "fit-variants")
    options.add_argument("--runs", nargs="*", default=[], metavar="CASE=DIR")
    result_cli.run(options, argv, "benchmarks/fit_variants.py", FORMAT, markdown, measure_all)


if __name__ == "__main__":
    main()
