r"""``reports/RESULTS.md``: what holds today, every number rendered from committed JSON.

Run (nothing is measured; it reads what the other commands wrote)::

    python benchmarks/results_page.py [--markdown reports/RESULTS.md]

Sources, each with the command that writes it (named again on the page, with its commit):

- ``results/leaderboard/leaderboard.json``: ``symctl leaderboard`` on the runs of
  ``benchmarks/leaderboard/sweep.toml`` (every controller on the ``test`` initial conditions);
- ``results/output-error-dyna.json``: ``benchmarks/output_error_dyna.py`` (the output-error
  presets against their linear-identification presets, paired, on ``test``);
- ``results/model-quality.json``: ``benchmarks/model_quality.py`` (how well each latent model
  predicts the real PDE);
- ``results/headroom.json``: ``benchmarks/headroom.py`` (the true PDE in place of a model: what
  a nonlinear model could add).

The numbers, seeds, families and model kinds in the sentences are read from the same JSON as
the tables; the method's description (the bootstrap, the Holm families, the target) is
fixed text. ``tests/test_reports.py`` checks that the committed page is what this script
renders.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import headroom
import model_quality
import output_error_dyna

from symctl.artifacts import atomic_write_text
from symctl.pipeline.leaderboard import LEADERBOARD_FORMAT, LEARNED, headline_table
from symctl.results import read_result

ROOT = Path(__file__).resolve().parents[1]
LEADERBOARD = Path("results/leaderboard/leaderboard.json")
OUTPUT_ERROR = Path("results/output-error-dyna.json")
MODEL_QUALITY = Path("results/model-quality.json")
HEADROOM = Path("results/headroom.json")
COMMAND = "python benchmarks/results_page.py"


def _read(path: Path, fmt: tuple[str, int]) -> dict[str, Any]:
    """A committed result, its format and version checked."""
    return read_result(ROOT / path, fmt)


def _origin(path: Path, data: dict[str, Any]) -> str:
    """``path``, its command and the commit it was written at."""
    prov = data["provenance"]
    git = prov.get("git") or {}
    commit = str(git.get("commit", "unknown"))[:10] + (" (dirty)" if git.get("dirty") else "")
    return f"`{path}` (`{prov.get('command', '?')}`, commit {commit})"


def _diff(entry: dict[str, Any] | None) -> str:
    """``+d [lo, hi] verdict`` of a paired comparison."""
    if not entry:
        return "—"
    low, high = entry["ci95"]
    return f"{entry['diff']:+.3g} [{low:+.3g}, {high:+.3g}] ({entry['verdict']})"


def _learned(board: dict[str, Any], window: str) -> list[tuple[str, dict[str, Any]]]:
    """The learned controllers of a case with their stats in ``window``."""
    return [
        (name, entry["windows"][window])
        for name, entry in board["controllers"].items()
        if entry.get("kind") == "learned" and window in entry.get("windows", {})
    ]


def _best_learned(board: dict[str, Any]) -> tuple[str, dict[str, Any]] | None:
    """The learned controller with the best mean in the case's headline window, if any."""
    learned = _learned(board, board["window"])
    return max(learned, key=lambda pair: pair[1]["mean"]) if learned else None


def _best_baseline(board: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The best controller that is neither learned nor privileged (the peer included)."""
    fair = {
        name: entry
        for name, entry in board["controllers"].items()
        if entry.get("kind") not in ("learned", "oracle") and not entry.get("privileged")
    }
    return max(fair.items(), key=lambda pair: pair[1]["mean"])


def summary(leaderboard: dict[str, Any]) -> list[str]:
    """Per case: the best learned controller against the reference, the peer and the rest."""
    lines = []
    for case, board in leaderboard["cases"].items():
        found = _best_learned(board)
        if found is None:
            lines.append(f"- `{case}`: no learned controller on this leaderboard.")
            continue
        name, stats = found
        reference = board["reference"]
        peer = stats.get("vs_peer")
        peer_text = "" if not peer else f"; difference from DMDc + MPC {_diff(peer)}"
        gap = stats.get("gap_closed")
        gap_text = "" if gap is None else f", gap to the oracle closed {gap:.4g}"
        baseline, entry = _best_baseline(board)
        lines.append(
            f"- `{case}` ({board['window']} window): the best learned controller is `{name}`, "
            f"{stats['mean']:.4g} per step{gap_text}; difference from the reference "
            f"`{reference}` {_diff(stats['paired_vs'])}{peer_text}. The best controller "
            f"without privileged information or learning is `{baseline}` ({entry['mean']:.4g})."
        )
    return lines


def _training_seeds(leaderboard: dict[str, Any]) -> str:
    """The training seeds of the learned controllers, as they are recorded."""
    seeds = sorted(
        {
            seed
            for board in leaderboard["cases"].values()
            for entry in board["controllers"].values()
            for seed in entry.get("training_seeds") or []
        }
    )
    return ", ".join(map(str, seeds)) or "none"


def _latent_models(leaderboard: dict[str, Any]) -> str:
    """What the learned controllers' latent models are, from their records."""
    kinds = {
        entry.get("latent_model")
        for board in leaderboard["cases"].values()
        for entry in board["controllers"].values()
        if entry.get("kind") == "learned" and entry.get("latent_model")
    }
    if kinds == {"linear"}:
        return (
            "Every deployed latent model here is linear (no nonlinear term is active), so the "
            "NMPC and the linear MPC optimise the same model; where their scores differ, it is "
            "their solvers and bounds, not the model."
        )
    return f"The deployed latent models are: {', '.join(sorted(map(str, kinds)))}."


def comparison_table(leaderboard: dict[str, Any]) -> list[str]:
    """Every learned controller in every window against the reference and the peer."""
    lines = [
        "| case | window | controller | mean per step | vs the reference [95 % CI], Holm | "
        "vs DMDc + MPC [95 % CI], Holm | gap closed |",
        "|---|---|---|---:|---|---|---:|",
    ]
    for case, board in leaderboard["cases"].items():
        for window in board["windows"]:
            for name, stats in _learned(board, window):
                gap = stats.get("gap_closed")
                lines.append(
                    f"| `{case}` | {window} | `{name}` | {stats['mean']:.4g} | "
                    f"`{board['reference']}` {_diff(stats['paired_vs'])} | "
                    f"{_diff(stats.get('vs_peer'))} | {'—' if gap is None else f'{gap:.4g}'} |"
                )
    return lines


def render(
    leaderboard: dict[str, Any],
    output_error: dict[str, Any],
    quality: dict[str, Any],
    room: dict[str, Any],
) -> str:
    """The page, from the four JSON documents alone."""
    members = leaderboard.get("members") or {}
    references = ", ".join(
        f"`{r}`" for r in dict.fromkeys(b["reference"] for b in leaderboard["cases"].values())
    )
    counts = ", ".join(f"{n} per {system} case" for system, n in members.items()) or "all"
    lines = [
        f"<!-- generated by `{COMMAND}` from {LEADERBOARD}, {OUTPUT_ERROR}, {MODEL_QUALITY} "
        f"and {HEADROOM} -->",
        "",
        "# What holds today",
        "",
        "Every controller on the held-out `test` initial conditions of the leaderboard "
        f"({counts}), each learned controller over its training seeds "
        f"({_training_seeds(leaderboard)}; paired two-level bootstrap, Holm-corrected within "
        "the leaderboard's declared families). Each case's reference is fixed in advance "
        f"({references}): a strong baseline a control engineer would use, not always the "
        "best one, which each case's line names. DMDc + MPC is the peer method. Higher is "
        "better. Sources:",
        "",
        f"- {_origin(LEADERBOARD, leaderboard)}",
        f"- {_origin(OUTPUT_ERROR, output_error)}",
        f"- {_origin(MODEL_QUALITY, quality)}",
        f"- {_origin(HEADROOM, room)}",
        "",
        "## The best learned controller of each case",
        "",
        *summary(leaderboard),
        "",
        "## The headline table",
        "",
        "Mean reward per step in each case's headline window; ▲ / ○ / ▼: beats, not separated "
        "from, loses to the reference (Holm); in parentheses the gap closed between zero "
        "control (0) and the oracle (1); † privileged (the true state or the true PDE).",
        "",
        headline_table(leaderboard).rstrip("\n"),
        "",
        "## Every learned controller against the reference and the peer",
        "",
        *comparison_table(leaderboard),
        "",
        "## Output error against linear identification (post hoc)",
        "",
        "The default presets fit the latent model by output error; their `-linear-id` presets "
        "identify it by instrumental variables. Output error minus linear identification per "
        "step, paired over training seeds x initial conditions (95 % CI; outside the "
        "leaderboard's declared families, so not Holm-corrected).",
        "",
        *output_error_dyna.test_table(output_error["test"]),
        "",
        "## How well the deployed latent model predicts",
        "",
        f"{max(quality['settings']['horizons'])}-step error in observation space against "
        "the noise-free field (1: predicting the mean), on held-out trajectories of the "
        f"action families {', '.join(quality['settings']['families'])}: the default "
        "preset's deployed model over the best linear model of the same latent size and data "
        "(linear identification or DMDc), from one noisy observation (`encoded`) and from "
        "the Kalman filter's estimate the controllers use (`kalman`). Issue 21's target is a "
        "ratio of at most 0.75 at nu = 0.01. " + _latent_models(leaderboard),
        "",
        *model_quality.target_table(quality),
        "",
        "## What the true physics leaves a nonlinear model to gain",
        "",
        "The true Burgers PDE in place of a learned model. From one noisy observation (the "
        "Gaussian estimate of the state), the 20-step error of the true solver / of its exact "
        "linearisation at the zero field, same trajectories and normalisation as above: the "
        "first is near the floor of any model, the difference is all that nonlinear dynamics "
        "could add.",
        "",
        *headroom.twenty_step_table(room),
        "",
        "From the noisy sensors, on every `test` initial condition: the exact linearisation's "
        "LQR behind an extended Kalman filter on the true solver (`ekf-lqr`) against the same "
        "gain behind the linearisation's Kalman filter (`lqg`), paired, with the privileged "
        "LQR on the true state, the oracle and the best learned controller beside them.",
        "",
        *headroom.control_table(room),
        "",
        "Whether a model of a latent model's size can hold the bell cases' gain, the model "
        "inside the filter changed one thing at a time (the projected true solver, the "
        "projected linearisation, linear, quadratic and energy-preserving quadratic maps "
        "fitted to noise-free and to noisy data): [latent-headroom.md](latent-headroom.md).",
        "",
        f"Learned controllers: {', '.join(LEARNED)}. Details: "
        "[results/leaderboard/leaderboard.md](../results/leaderboard/leaderboard.md), "
        "[model-quality.md](model-quality.md), [output-error-dyna.md](output-error-dyna.md), "
        "[oracle.md](oracle.md), [headroom.md](headroom.md), "
        "[latent-headroom.md](latent-headroom.md); superseded measurements: "
        "[ablations/](ablations/README.md).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Render the page from the committed JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--markdown", type=Path, default=ROOT / "reports" / "RESULTS.md")
    args = parser.parse_args(argv)
    text = render(
        _read(LEADERBOARD, LEADERBOARD_FORMAT),
        _read(OUTPUT_ERROR, output_error_dyna.FORMAT),
        _read(MODEL_QUALITY, model_quality.FORMAT),
        _read(HEADROOM, headroom.FORMAT),
    )
    atomic_write_text(args.markdown, text)


if __name__ == "__main__":
    main()
