"""The equations stage: a run's sparse latent model as a file, LaTeX, Markdown and text.

:func:`export_equations` reads a Dyna run directory and writes

::

    DIR/latent_model.json   the LatentModel (exact JSON) with its provenance
    DIR/equations.tex       the equations, one LaTeX ``align`` block
    DIR/equations.md        the same in ``$$`` blocks (renders on GitHub)
    DIR/c/                  with ``c_code``: C source of the latent map, its Jacobians and
                            the encoders/decoder (CasADi code generation)

Four modes, and every output says which one it is:

- ``deployed`` (no threshold, or the run's own): the sparse model training ended with, the
  model the surrogate env, the MPC and the analysis use;
- ``refit`` (another threshold): the run's dense model (``surrogate-dense/``) is thresholded
  at the new value and refit on the run's buffer with the run's settings, as training does;
  the refit surrogate is written to ``DIR/surrogate-threshold-T/`` and the latent model names
  it, so later stages use the encoders that belong to it;
- ``display`` (``display_only``): the deployed model, with terms below the threshold hidden
  from the printout only;
- ``edited`` (``model_file``): a latent model a user edited (a ``latent_model.json``, read
  as JSON only: :meth:`~symctl.symbolic.latent_model.LatentModel.from_json`; made, for one,
  with :func:`~symctl.symbolic.expressions.from_sympy`), on the run's autoencoders. Its sizes
  must be the surrogate's; its terms may go beyond the library. ``symctl analyze`` and
  ``symctl benchmark`` then study and race that model; ``symctl equations DIR`` without it
  restores the deployed one (the run's ``surrogate/`` is never changed).

Every file is written atomically and recorded in the run's ``MANIFEST.json`` as the
``equations`` stage's (:func:`symctl.artifacts.recording_stage`): rerunning the stage
replaces that record, and an interrupted run of it leaves its files unrecorded, which the
later stages refuse.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from symctl.artifacts import atomic_write_text, read_manifest, recording_stage
from symctl.rl.train import make_surrogate
from symctl.runs import RunFileError, RunInfo, load_buffer, load_surrogate, read_run, verify_run
from symctl.surrogate import AESINDyC, ThresholdResult, load_model, save_model, threshold
from symctl.symbolic.expressions import terms_table, to_latex, to_markdown, to_text
from symctl.symbolic.latent_model import LatentModel

__all__ = ["FORMATS", "EquationsResult", "export_equations", "rethreshold"]

FORMATS = ("latex", "text", "markdown", "json")


@dataclass(frozen=True)
class EquationsResult:
    """What :func:`export_equations` wrote.

    Attributes
    ----------
    latent : LatentModel
        The model (its ``provenance`` holds the mode, threshold and errors).
    mode : {"deployed", "refit", "display", "edited"}
    threshold : float
        The model's threshold (``deployed``, ``refit``) or the display threshold.
    precision : int
        Decimals of the printed coefficients.
    files : list of Path
        What the stage wrote: the model, the equations, the refit surrogate's directory and
        the C code's (where written).
    """

    latent: LatentModel
    mode: str
    threshold: float
    precision: int
    files: list[Path] = field(default_factory=list)

    @property
    def display_threshold(self) -> float:
        """The threshold that hides terms in the printout (zero unless ``display``)."""
        return self.threshold if self.mode == "display" else 0.0

    def label(self) -> str:
        """One line saying which model this is and what its sparsity cost."""
        p = self.latent.provenance
        errors = ""
        if p.get("one_step_error_sparse") is not None:
            errors = (
                f"; held-out one-step error {p['one_step_error_sparse']:.3g} "
                f"(dense {_number(p['one_step_error_dense'])})"
            )
        if "rollout_error_sparse" in p:
            errors += (
                ", rollout error "
                f"{_number(p['rollout_error_sparse'])} (dense {_number(p['rollout_error_dense'])})"
            )
        active = f"{self.latent.active_terms} active terms"
        if self.mode == "display":
            return (
                f"deployed model of {p['run']} (threshold {p['threshold']:g}, {active}), "
                f"terms below {self.threshold:g} hidden in this printout only; the model is "
                f"unchanged{errors}"
            )
        if self.mode == "edited":
            return (
                f"edited model ({p.get('edited_from')}) on the autoencoders of {p['run']}, "
                f"{active}; not fitted to data"
            )
        what = "deployed sparse model" if self.mode == "deployed" else "model refit"
        return f"{what} of {p['run']} at threshold {self.threshold:g}, {active}{errors}"

    def render(self, fmt: str = "latex") -> str:
        """The equations in one of :data:`FORMATS`, headed by :meth:`label`."""
        shown, digits = self.display_threshold, self.precision
        if fmt == "latex":
            return f"% {self.label()}\n{to_latex(self.latent, digits, shown)}"
        if fmt == "text":
            return f"# {self.label()}\n{to_text(self.latent, digits, shown)}"
        if fmt == "markdown":
            return f"{self.label()}\n\n{to_markdown(self.latent, digits, shown)}"
        if fmt == "json":
            table = {
                "mode": self.mode,
                "label": self.label(),
                "terms": terms_table(self.latent, shown),
            }
            return json.dumps(table, indent=1, allow_nan=False)
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")


def _number(value: float | None) -> str:
    return "diverged" if value is None else f"{value:.3g}"


def rethreshold(info: RunInfo, value: float) -> tuple[AESINDyC, ThresholdResult]:
    """The run's dense model thresholded at ``value`` and refit on its buffer.

    With the run's own threshold this repeats the run's final thresholding exactly.
    """
    dense = load_surrogate(info.directory, dense=True)
    buffer = load_buffer(info.directory)
    fits = (info.metrics.get("threshold") or {}).get("dense_fits")
    if fits is None:
        raise RunFileError(f"{info.directory}/metrics.json does not say how often it was fit")
    surrogate = make_surrogate(info.config, info.seed).warm_start(dense, n_fits=int(fits))
    result = threshold(surrogate, buffer, value, info.config.surrogate.threshold_rounds)
    return surrogate.model_, result


def export_equations(
    directory: str | os.PathLike[str],
    threshold_value: float | None = None,
    display_only: bool = False,
    precision: int = 3,
    c_code: bool = False,
    model_file: str | os.PathLike[str] | None = None,
) -> EquationsResult:
    """Write the run's latent model and its equations (see the module docstring).

    Parameters
    ----------
    directory : path
        A Dyna run directory written by ``symctl train``.
    threshold_value : float, optional
        Another threshold than the run's: refit (or, with ``display_only``, hide terms).
    display_only : bool
        Only hide terms below ``threshold_value`` in the printout.
    precision : int
        Decimals of the printed coefficients.
    c_code : bool
        Also generate C code of the CasADi functions in ``DIR/c/``.
    model_file : path, optional
        An edited latent model to deploy on the run's autoencoders (mode ``edited``).

    Raises
    ------
    RunFileError
        If the run is not a Dyna run or lacks a file the mode needs.
    ValueError
        For a negative threshold or precision, ``display_only`` without a threshold, a
        threshold with ``model_file``, or a model file that is not a latent model of the
        surrogate's sizes.
    """
    if precision < 0:
        raise ValueError(f"precision must be >= 0, got {precision}")
    if threshold_value is not None and threshold_value < 0:
        raise ValueError(f"threshold must be >= 0, got {threshold_value}")
    if display_only and threshold_value is None:
        raise ValueError("display_only needs a threshold to hide terms below")
    if model_file is not None and threshold_value is not None:
        raise ValueError("an edited model is deployed as it is: it takes no threshold")
    verify_run(directory, skip_stages=("equations",))  # its own outputs are rewritten
    info = read_run(directory, verify=False)
    if info.config.method != "dyna":
        raise RunFileError(
            f"{info.directory} is a model-free run ({info.config.name}): it has no latent model"
        )
    record = info.metrics.get("threshold") or {}
    run_threshold = float(record.get("threshold", info.config.surrogate.threshold))
    provenance: dict[str, Any] = {
        "run": info.directory.name,
        "preset": info.config.name,
        "seed": info.seed,
        "fast": info.fast,
        "threshold": run_threshold,
        "surrogate": "surrogate",
        "one_step_error_sparse": record.get("one_step_error_after"),
        "one_step_error_dense": record.get("one_step_error_before"),
        "rollout_error_sparse": record.get("rollout_error_after"),
        "rollout_error_dense": record.get("rollout_error_before"),
    }
    refit_name = None
    edited = None
    if model_file is not None:
        mode, shown = "edited", run_threshold
        edited = _read_model_file(model_file)
        # the autoencoders of the model it was edited from (a refit one's are its own)
        name = str(edited.provenance.get("surrogate", "surrogate"))
        if f"{name}/surrogate.json" not in read_manifest(info.directory).files:
            raise ValueError(f"{model_file} names a surrogate {name!r} the run does not hold")
        model = load_model(info.directory / name)
        _check_sizes(model_file, edited, model)
        provenance.update(edited_from=Path(model_file).name, surrogate=name)
        for key in list(provenance):  # the run's held-out errors are not this model's
            if key.endswith(("_error_sparse", "_error_dense")):
                del provenance[key]
    elif threshold_value is None or (threshold_value == run_threshold and not display_only):
        mode, shown = "deployed", run_threshold
        model = load_surrogate(info.directory, verify=False)
    elif display_only:
        mode, shown = "display", float(threshold_value)
        model = load_surrogate(info.directory, verify=False)
        provenance["display_threshold"] = shown
    else:
        mode, shown = "refit", float(threshold_value)
        model, result = rethreshold(info, shown)
        name = refit_name = f"surrogate-threshold-{shown:g}"
        provenance.update(
            threshold=shown,
            surrogate=name,
            one_step_error_sparse=result.one_step_error_after,
            one_step_error_dense=result.one_step_error_before,
            rollout_error_sparse=result.rollout_error_after,
            rollout_error_dense=result.rollout_error_before,
            refit_rounds=result.rounds,
            converged=result.converged,
        )
    provenance["mode"] = mode
    for key, value in provenance.items():  # a diverged rollout has an infinite error
        if isinstance(value, float) and not math.isfinite(value):
            provenance[key] = None
    if edited is None:
        latent = LatentModel.from_model(model, **provenance)
    else:
        latent = replace(edited, provenance={**provenance, "edited": True})
    out = EquationsResult(latent, mode, shown, precision)
    files = [info.directory / "latent_model.json", info.directory / "equations.tex"]
    files.append(info.directory / "equations.md")
    names = [f.name for f in files] + [n for n in (refit_name,) if n] + (["c"] if c_code else [])
    with recording_stage(info.directory, "equations", lambda: names):
        if refit_name is not None:
            files.append(save_model(model, info.directory / refit_name))
        atomic_write_text(files[0], latent.to_json() + "\n")
        atomic_write_text(files[1], out.render("latex") + "\n")
        atomic_write_text(files[2], f"# Latent equations\n\n{out.render('markdown')}\n")
        if c_code:
            files.append(_generate_c(model, latent, info.directory / "c"))
    return EquationsResult(latent, mode, shown, precision, files)


def _read_model_file(path: str | os.PathLike[str]) -> LatentModel:
    """The latent model of a ``latent_model.json`` (JSON only, never executed)."""
    try:
        return LatentModel.from_json(Path(path).read_bytes())
    except ValueError as err:
        raise ValueError(f"{path} is not a latent model file: {err}") from None


def _check_sizes(path: str | os.PathLike[str], latent: LatentModel, model: AESINDyC) -> None:
    """Refuse a latent model whose sizes are not those of the autoencoders it will sit on."""
    sizes = (model.library.n_state, model.library.n_control)
    if (latent.n_state, latent.n_control) != sizes:
        raise ValueError(
            f"{path} has {latent.n_state} states and {latent.n_control} controls; the run's "
            f"autoencoders have {sizes[0]} and {sizes[1]}"
        )


def _generate_c(model: AESINDyC, latent: LatentModel, directory: Path) -> Path:
    from symctl.symbolic.to_casadi import (
        autoencoder_functions,
        generate_c,
        latent_jacobians,
        latent_map,
    )

    functions = [latent_map(latent), latent_jacobians(latent)]
    functions += autoencoder_functions(model.state_ae, "state")
    functions.append(autoencoder_functions(model.control_ae, "control")[0])
    return generate_c(functions, directory, "symctl_latent")
