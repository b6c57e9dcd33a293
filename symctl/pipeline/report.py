"""The report stage: what a run learned and how its controllers did, beside the agent.

:func:`write_report` reads a run directory after the equations, analysis and benchmark
stages and writes

::

    DIR/report/report.md     renders on GitHub: equations in $$ blocks, figures beside it
    DIR/report/index.html    one self-contained file: figures embedded, equations as MathML
                             (rendered by the browser itself, no script or network)
    DIR/report/*.png         the figures

Both documents are rendered from one list of :class:`Section` objects, so they cannot say
different things. Every file is written atomically; the report directory is derived from the
run's artifacts and rewritten by every call, so the run's ``MANIFEST.json`` does not list it.
"""

from __future__ import annotations

import base64
import html
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from symctl.artifacts import atomic_path, atomic_write_text, read_json
from symctl.config import PAPER_RESULTS
from symctl.pipeline import figures
from symctl.pipeline.control import BENCHMARK_HEAD, benchmark_rows, build_controller, run_plant
from symctl.rl.train import make_surrogate
from symctl.runs import (
    ANALYSIS_FORMAT,
    BENCHMARK_FORMAT,
    VERSIONS_FORMAT,
    CorruptArtifactError,
    RunFileError,
    load_buffer,
    load_surrogate,
    read_run,
    stage_file,
)
from symctl.symbolic.expressions import to_markdown, to_mathml
from symctl.symbolic.latent_model import LatentModel
from symctl.symbolic.plots import plot_coefficients, plot_threshold_sweep
from symctl.symbolic.sweep import threshold_sweep

__all__ = ["SECTIONS", "Figure", "Section", "Table", "write_report"]

#: Titles of the report's sections, in order.
SECTIONS = (
    "The run",
    "Latent equations",
    "Sparsity",
    "Learning curve",
    "Stability and controllability",
    "Controllers on the real PDE",
    "Autoencoders and latent trajectories",
)

SWEEP = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.15, 0.3, 1.0)


@dataclass(frozen=True)
class Table:
    """A table: a header row and rows of cells (text)."""

    head: list[str]
    rows: list[list[str]]


@dataclass(frozen=True)
class Figure:
    """A PNG in the report directory with its caption."""

    filename: str
    caption: str


@dataclass(frozen=True)
class Equations:
    """The latent equations, as Markdown ``$$`` blocks and as MathML elements."""

    markdown: str
    mathml: list[str]


Block = str | Table | Figure | Equations


@dataclass
class Section:
    """A titled part of the report: paragraphs (str), tables, figures and equations."""

    title: str
    blocks: list[Block] = field(default_factory=list)


def _read(directory: Path, name: str, command: str, schema: tuple[str, int]) -> Any:
    """A stage's JSON output, checked against the manifest and for its format version."""
    return read_json(stage_file(directory, name, command), *schema)


def _fmt(value: float | None, digits: int = 4) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def _save(fig: Any, out: Path, name: str) -> str:
    import matplotlib.pyplot as plt

    with atomic_path(out / name) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return name


def write_report(
    directory: str | os.PathLike[str], baseline: str | os.PathLike[str] | None = None
) -> Path:
    """Write ``DIR/report/`` (see the module docstring); returns the report directory.

    Parameters
    ----------
    directory : path
        A Dyna run after ``symctl equations``, ``symctl analyze`` and ``symctl benchmark``.
    baseline : path, optional
        A model-free run whose learning curve is drawn beside the run's.

    Raises
    ------
    MissingStageError
        If a stage's output is missing (the message names the command to run).
    """
    import matplotlib

    matplotlib.use("Agg")  # files only; never a window
    rp = run_plant(directory)
    run = rp.info.directory
    analysis = _read(run, "analysis.json", "analyze", ANALYSIS_FORMAT)
    benchmark = _read(run, "benchmark.json", "benchmark", BENCHMARK_FORMAT)
    versions = read_json(run / "versions.json", *VERSIONS_FORMAT).get("packages")
    if not isinstance(versions, dict):
        raise CorruptArtifactError(f"{run}/versions.json lists no packages", run / "versions.json")
    out = run / "report"
    out.mkdir(exist_ok=True)
    buffer = load_buffer(run, verify=False)  # run_plant verified the run
    sections = [
        _run_section(rp, versions),
        _equations_section(rp.plant.latent, _noise_floor(buffer, _task(rp))),
        _sparsity_section(rp, buffer, out),
        _curve_section(rp, baseline, out),
        _analysis_section(analysis, out),
        _benchmark_section(rp, benchmark, out),
        _autoencoder_section(rp, buffer, out),
    ]
    title = f"symctl report: {rp.info.config.name}, seed {rp.info.seed}"
    atomic_write_text(out / "report.md", to_markdown_document(title, sections))
    atomic_write_text(out / "index.html", to_html_document(title, sections, out))
    return out


# -- sections --------------------------------------------------------------------------------


def _run_section(rp: Any, versions: dict[str, str]) -> Section:
    m, cfg = rp.info.metrics, rp.info.config
    rows = [
        ["preset", cfg.name],
        ["training seed", str(rp.info.seed)],
        ["fast (cut budgets, not for reporting)", str(rp.info.fast).lower()],
        ["method", f"{cfg.method} (k_dyn = {cfg.ppo_updates_per_collection + 1})"],
        ["real-env interactions for training", f"{m['fom_interactions']:,}"],
        ["wall time", f"{m['wall_time_s']:.1f} s"],
        ["evaluation case", rp.case],
    ]
    rows += [[f"version of {name}", v] for name, v in versions.items()]
    return Section(SECTIONS[0], [Table(["item", "value"], rows)])


def _noise_floor(buffer: Any, task: Any) -> float | None:
    """The normalised error of a model that predicted the noise-free observations exactly.

    The held-out errors compare predictions with noisy sensor readings: ``n_obs sigma^2``
    over the readings' spread ``mean |y - mean(y)|^2`` is what the noise alone contributes
    (None without sensor noise).
    """
    sigma = float(getattr(task, "observation_noise_std", 0.0))
    y = np.asarray(buffer.next_observations, np.float64)
    spread = float(((y - y.mean(axis=0)) ** 2).sum(axis=1).mean()) if len(y) else 0.0
    if sigma == 0 or spread == 0:
        return None
    return min(1.0, y.shape[1] * sigma**2 / spread)


def _equations_section(latent: LatentModel, noise_floor: float | None = None) -> Section:
    p = latent.provenance
    if p.get("mode") == "edited":
        text = (
            f"An edited model ({p.get('edited_from')}) on the run's autoencoders: "
            f"{latent.active_terms} active of {latent.coefficients.size} coefficients, not "
            "fitted to data (no held-out errors). This is the model the MPC and the analysis "
            "use; the surrogate env PPO trained on used the run's own model."
        )
    else:
        rollouts = (p.get("rollout_error_sparse"), p.get("rollout_error_dense"))
        diverged = " (n/a: the rollout diverged)" if None in rollouts else ""
        noise = (
            ""
            if noise_floor is None
            else " The targets are noisy sensor readings: their noise alone accounts for "
            f"{_fmt(noise_floor, 3)}, what a model predicting the noise-free field exactly "
            "would score."
        )
        text = (
            f"The {p.get('mode', 'deployed')} sparse model at threshold {p.get('threshold')}: "
            f"{latent.active_terms} active of {latent.coefficients.size} coefficients. "
            f"Held-out one-step error {_fmt(p.get('one_step_error_sparse'), 3)} against the "
            f"dense model's {_fmt(p.get('one_step_error_dense'), 3)}; rollout error "
            f"{_fmt(rollouts[0], 3)} against {_fmt(rollouts[1], 3)}{diverged} (1 is no better "
            f"than predicting the mean).{noise} This is the model the surrogate env, the MPC "
            "and the analysis use."
        )
    return Section(SECTIONS[1], [text, Equations(to_markdown(latent), to_mathml(latent))])


def _sparsity_section(rp: Any, buffer: Any, out: Path) -> Section:
    blocks: list[Block] = []
    blocks.append(
        Figure(
            _save(plot_coefficients(rp.plant.latent), out, "xi.png"),
            "Ξ of the deployed model: one row per library term, one column per equation; "
            "removed terms are blank.",
        )
    )
    try:
        dense = load_surrogate(rp.info.directory, dense=True, verify=False)  # run_plant did
    except RunFileError as err:
        return Section(SECTIONS[2], [*blocks, f"No threshold sweep: {err}"])
    fits = rp.info.metrics["threshold"]["dense_fits"]
    surrogate = make_surrogate(rp.info.config, rp.info.seed).warm_start(dense, n_fits=fits)
    points = threshold_sweep(surrogate, buffer, SWEEP, refit=False)
    name = _save(plot_threshold_sweep(points), out, "threshold.png")
    blocks.append(
        Figure(
            name,
            "The dense model with the terms below each threshold hidden (no refit): active "
            "terms and held-out errors against the threshold, and the error against the "
            "number of terms; `symctl equations DIR --threshold T` refits at a chosen one.",
        )
    )
    rows = [
        [
            f"{p['threshold']:g}",
            str(p["active_terms"]),
            _fmt(p["one_step_error"], 3),
            _fmt(_finite_or_none(p["rollout_error"]), 3),
        ]
        for p in points
    ]
    blocks.append(Table(["threshold", "active terms", "one-step error", "rollout error"], rows))
    return Section(SECTIONS[2], blocks)


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and np.isfinite(value) else None


def _curve_section(rp: Any, baseline: Any, out: Path) -> Section:
    base = None
    if baseline is not None:
        base = read_run(baseline).metrics
    paper = {}
    if rp.info.config.name in PAPER_RESULTS:
        mean, _, steps = PAPER_RESULTS[rp.info.config.name]
        paper[rp.info.config.name] = (mean, steps)
    fig = figures.plot_learning_curve(rp.info.metrics, baseline=base, paper=paper or None)
    text = (
        "Per-step reward of the deterministic policy on the real PDE (evaluation protocol, "
        "mean ± std over the evaluation seeds) against the real-env steps taken for training."
    )
    if paper:
        text += (
            " The paper's number is marked; its protocol differs (one initial condition for "
            "every seed, observations one step late), so it is a mark, not a target."
        )
    return Section(SECTIONS[3], [text, Figure(_save(fig, out, "curve.png"), "Learning curve.")])


def _analysis_section(analysis: dict[str, Any], out: Path) -> Section:
    rows = []
    for e in analysis["equilibria"]:
        rows.append(_equilibrium_row(e, "equilibrium"))
    blocks: list[Block] = []
    conserved = analysis.get("conserved_states") or []
    if conserved:
        names = ", ".join(f"$z_{{x,{j + 1}}}$" for j in conserved)  # 1-based, as printed
        blocks.append(
            f"The latent map conserves {names} at the reference command (its update is "
            "itself plus control terms, which vanish there): the equilibria form a family "
            "along it, each with an eigenvalue exactly 1, and the table's point holds it at "
            "the encoded target's value."
        )
        for e in analysis["equilibria"][:1]:
            reduced = e.get("reduced_spectral_radius")
            if reduced is not None:
                verdict = "converge to" if reduced < 1 else "do not all converge to"
                blocks.append(
                    f"Without the conserved coordinates the spectral radius at the point is "
                    f"{_fmt(reduced)}: nearby states {verdict} the family (the table's "
                    '"stable" asks for every eigenvalue inside the unit circle).'
                )
    if not analysis["equilibria"]:
        blocks.append(f"No equilibrium: {analysis['fallback']['reason']}.")
        rows.append(_equilibrium_row(analysis["fallback"], "fallback (encoded target)"))
    head = [
        "point",
        "z",
        "residual",
        "spectral radius",
        "stable",
        "ctrb rank",
        "obsv rank",
        "LQR gain",
        "closed-loop radius",
    ]
    blocks.append(Table(head, rows))
    loop = analysis["ppo_closed_loop"]
    filtered = " (with its filter's states, at the steady-state gain)" * bool(
        loop.get("with_observer")
    )
    blocks.append(
        f"PPO's closed loop{filtered} linearised at the first point: spectral radius "
        f"{_fmt(loop['spectral_radius'])} ({'stable' if loop['stable'] else 'unstable'})."
    )
    fig = figures.plot_eigenvalues(analysis)
    caption = "Eigenvalues against the unit circle: open loop, LQR and PPO closed loops."
    blocks.append(Figure(_save(fig, out, "eigenvalues.png"), caption))
    return Section(SECTIONS[4], blocks)


def _equilibrium_row(e: dict[str, Any], label: str) -> list[str]:
    gain = e.get("lqr_gain")
    gain_text = "n/a" if gain is None else "; ".join(", ".join(_fmt(v, 3) for v in r) for r in gain)
    if gain is None and e.get("lqr_failure"):
        gain_text = f"n/a ({e['lqr_failure']})"
    return [
        label,
        "[" + ", ".join(_fmt(v, 3) for v in e["z"]) + "]",
        _fmt(e.get("residual"), 3),
        _fmt(e.get("spectral_radius")),
        str(e.get("stable")).lower(),
        f"{e.get('ctrb_rank')}/{len(e['z'])}",
        f"{e.get('obsv_rank')}/{len(e['z'])}",
        gain_text,
        _fmt(e.get("closed_loop_spectral_radius")),
    ]


def _benchmark_section(rp: Any, benchmark: dict[str, Any], out: Path) -> Section:
    rows = benchmark_rows(benchmark)
    blocks: list[Block] = [
        f"Every controller on the real PDE with the evaluation protocol (seeds "
        f"{', '.join(map(str, benchmark['seeds']))}; MPC horizon {benchmark['horizon']}); "
        "latency per control step in ms, median (p95)."
        + (
            " The model-based controllers act, as PPO does, through the run's Kalman filter"
            " (on the observation its estimate stands for)."
            if benchmark.get("model_based_filtered")
            else ""
        ),
        Table(BENCHMARK_HEAD, rows),
    ]
    task = _task(rp)
    seed = benchmark["seeds"][0]
    for name, entry in benchmark["controllers"].items():
        if "unavailable" in entry or name == "baseline-ppo":
            continue
        controller = build_controller(name, rp, benchmark["horizon"], None, task)
        rollout = figures.closed_loop_rollout(controller, task, seed)
        fig = figures.plot_space_time(rollout, task, title=f"{name}, seed {seed}")
        blocks.append(Figure(_save(fig, out, f"space-time-{name}.png"), f"{name}, seed {seed}."))
        if rp.case.startswith("ns") and name == "ppo":
            fig = figures.plot_velocity_field(rollout, task, title=f"{name}, last step")
            caption = "Velocity field under PPO at the last step, beside the reference."
            blocks.append(Figure(_save(fig, out, "velocity-ppo.png"), caption))
    return Section(SECTIONS[5], blocks)


def _task(rp: Any) -> Any:
    from symctl.evaluation import evaluation_task

    return evaluation_task(rp.case, **rp.env_overrides)


def _autoencoder_section(rp: Any, buffer: Any, out: Path) -> Section:
    model = rp.surrogate
    errors = figures.reconstruction_error(model, buffer)
    text = (
        f"Normalised reconstruction error on the run's data: observations "
        f"{_fmt(errors['state'], 3)}, actions {_fmt(errors['control'], 3)} (1 = no better "
        "than the mean)."
    )
    blocks: list[Block] = [text]
    fig = figures.plot_reconstruction(model, buffer)
    blocks.append(Figure(_save(fig, out, "reconstruction.png"), "Observations and ψ(φ(x))."))
    fig = figures.plot_latent_trajectories(model, buffer)
    caption = "Encoded latent states of the last episode and the latent model's rollout."
    blocks.append(Figure(_save(fig, out, "latent.png"), caption))
    return Section(SECTIONS[6], blocks)


# -- rendering -------------------------------------------------------------------------------


def _md_table(table: Table) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    lines = ["| " + " | ".join(cell(h) for h in table.head) + " |"]
    lines.append("|" + "---|" * len(table.head))
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in table.rows]
    return "\n".join(lines)


def to_markdown_document(title: str, sections: list[Section]) -> str:
    """The sections as Markdown (equations in ``$$`` blocks, figures as relative links)."""
    parts = [f"# {title}"]
    for i, section in enumerate(sections, 1):
        parts.append(f"## {i}. {section.title}")
        for block in section.blocks:
            if isinstance(block, str):
                parts.append(block)
            elif isinstance(block, Table):
                parts.append(_md_table(block))
            elif isinstance(block, Figure):
                parts.append(f"![{block.caption}]({block.filename})\n\n*{block.caption}*")
            else:
                parts.append(block.markdown)
    return "\n\n".join(parts) + "\n"


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem;
       color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 0.9rem; }
td, th { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: left; }
th { background: #f3f3f3; }
figure { margin: 1rem 0; }
img { max-width: 100%; }
figcaption { font-style: italic; font-size: 0.9rem; }
math[display="block"] { margin: 0.6rem 0; font-size: 1.1rem; }
code { background: #f3f3f3; padding: 0 0.2rem; }
"""


def _inline(text: str) -> str:
    """Escaped text with `code` spans."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def to_html_document(title: str, sections: list[Section], directory: Path) -> str:
    """The sections as one self-contained HTML page (figures as data URIs, MathML)."""
    body = [f"<h1>{html.escape(title)}</h1>"]
    for i, section in enumerate(sections, 1):
        body.append(f"<section><h2>{i}. {html.escape(section.title)}</h2>")
        for block in section.blocks:
            if isinstance(block, str):
                body.append(f"<p>{_inline(block)}</p>")
            elif isinstance(block, Table):
                head = "".join(f"<th>{_inline(h)}</th>" for h in block.head)
                rows = "".join(
                    "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>"
                    for row in block.rows
                )
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif isinstance(block, Figure):
                data = base64.b64encode((directory / block.filename).read_bytes()).decode()
                body.append(
                    f'<figure><img alt="{html.escape(block.caption)}" '
                    f'src="data:image/png;base64,{data}"><figcaption>'
                    f"{_inline(block.caption)}</figcaption></figure>"
                )
            else:
                body.append('<div class="equations">' + "".join(block.mathml) + "</div>")
        body.append("</section>")
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>\n<body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )
