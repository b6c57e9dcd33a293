"""Saving and loading a fitted :class:`~symctl.surrogate.model.AESINDyC` in safe formats.

A saved model is a directory with two files:

- ``surrogate.json``: the format and its version, the architecture, the polynomial library
  (exponent table), the mask, the input normalisation, the shapes of all weights, and the
  package versions;
- ``surrogate.pt``: the ``state_dict`` (weights, mask and input normalisation), read back
  with ``torch.load(weights_only=True)``, which unpickles tensors only.

Both are written atomically (a temporary file renamed onto the final name), the weights
first. Loading rebuilds the model from the JSON, checks the library against the rebuilt one
and the weights against the JSON, and refuses anything that does not match; the sizes the
JSON gives are checked against the weights before anything is allocated from them.
"""

from __future__ import annotations

import json
import math
import os
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

from symctl.artifacts import atomic_write, atomic_write_json
from symctl.surrogate.library import PolynomialLibrary
from symctl.surrogate.model import AESINDyC, Architecture

__all__ = ["FORMAT", "SurrogateFileError", "load_model", "save_model"]

FORMAT, FORMAT_VERSION = "symctl-aesindyc", 1
_JSON, _WEIGHTS = "surrogate.json", "surrogate.pt"


class SurrogateFileError(ValueError):
    """A saved surrogate is missing, malformed or does not match its description."""


def save_model(model: AESINDyC, directory: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``directory`` (created if needed); returns the directory."""
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    state = model.state_dict()
    description = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        **model.describe(),
        "mask": model.mask.int().tolist(),
        "normalisation": _normalisation(model),
        "shapes": {name: list(tensor.shape) for name, tensor in state.items()},
        "versions": {"symctl": version("symctl"), "torch": torch.__version__},
    }
    atomic_write(path / _WEIGHTS, lambda handle: torch.save(state, handle))
    atomic_write_json(path / _JSON, description)  # no NaN: load_model would refuse it
    return path


def _normalisation(model: AESINDyC) -> dict[str, list[float]]:
    """The input normalisation of both autoencoders (also in the weights), for reading."""
    return {
        "state_mean": model.state_ae.mean.tolist(),
        "state_scale": model.state_ae.scale.tolist(),
        "control_mean": model.control_ae.mean.tolist(),
        "control_scale": model.control_ae.scale.tolist(),
    }


def _fail(path: Path, message: str) -> SurrogateFileError:
    return SurrogateFileError(f"{path}: {message}")


def load_model(directory: str | os.PathLike[str]) -> AESINDyC:
    """Read a model written by :func:`save_model`.

    Raises
    ------
    SurrogateFileError
        If a file is missing or malformed, the format or its version is unknown, the library
        or the mask differ from the ones the architecture and weights give, or a weight has
        the wrong shape.
    """
    path = Path(directory)
    try:
        description: dict[str, Any] = json.loads((path / _JSON).read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as err:  # JSON and UTF-8 errors: ValueError
        raise _fail(path, f"cannot read {_JSON}: {err}") from None
    if not isinstance(description, dict):
        raise _fail(path, f"{_JSON} must hold an object")
    if description.get("format") != FORMAT or description.get("format_version") != FORMAT_VERSION:
        raise _fail(path, f"not a {FORMAT} file of version {FORMAT_VERSION}")
    try:
        state = torch.load(path / _WEIGHTS, weights_only=True, map_location="cpu")
    except Exception as err:  # torch raises several types for a corrupt or unsafe file
        raise _fail(path, f"cannot read {_WEIGHTS} as plain tensors: {err}") from None
    if not isinstance(state, dict) or not all(isinstance(t, torch.Tensor) for t in state.values()):
        raise _fail(path, f"{_WEIGHTS} must hold a dict of tensors")
    found = {name: tuple(t.shape) for name, t in state.items()}
    try:
        # compare the description with the tensors before building anything from its sizes
        described = {name: tuple(shape) for name, shape in description["shapes"].items()}
        if described != found:
            raise ValueError(f"described shapes {described} differ from the weights' {found}")
        architecture = Architecture(**description["architecture"])
        _check_library_size(architecture, found["xi"][0])
        with torch.device("meta"):  # the sizes, without allocating any memory
            expected = {n: tuple(t.shape) for n, t in AESINDyC(architecture).state_dict().items()}
    except Exception as err:  # any malformed or mismatched description is a file error
        raise _fail(path, f"malformed description: {err}") from None
    if found != expected:
        raise _fail(
            path, f"weights do not match the architecture: expected {expected}, found {found}"
        )
    try:
        model = AESINDyC(architecture)
        sizes = {k: v for k, v in model.library.to_dict().items() if k != "exponents"}
        stored = description["library"]
        if {k: stored.get(k) for k in sizes} != sizes:  # then its library is as small
            raise ValueError(f"the stored library's sizes differ from the architecture's {sizes}")
        PolynomialLibrary.from_dict(stored)  # checks the stored exponent table
        mask = torch.tensor(description["mask"], dtype=torch.float32)
    except Exception as err:  # any malformed or mismatched description is a file error
        raise _fail(path, f"malformed description: {err}") from None
    if not all(torch.isfinite(t).all() for t in state.values()):
        raise _fail(path, "the weights hold non-finite values")
    if not torch.equal(state["mask"], mask) or not torch.all((mask == 0) | (mask == 1)):
        raise _fail(path, "the mask must be 0/1 and equal in the weights and the description")
    model.load_state_dict(state)
    if description.get("normalisation") != _normalisation(model):
        raise _fail(path, "the normalisation in the weights differs from the described one")
    model.eval()
    return model


def _check_library_size(a: Architecture, rows: int, largest: int = 10**6) -> None:
    r"""Refuse library sizes that cannot give ``rows`` terms, before the library is built.

    The state monomials alone number :math:`\binom{n_x + p_x}{p_x} - 1`, the control ones
    :math:`\binom{n_u + p_u}{p_u} - 1`, and the cross terms are picked from all
    :math:`\binom{n_x + n_u + p_x}{p_x}` monomials: every bound is checked before the next
    one, so no big number is ever computed.
    """
    n_x, n_u, p_x, p_u = a.n_latent_state, a.n_latent_control, a.state_degree, a.control_degree
    for name, value in (("latent sizes", n_x + n_u), ("degrees", p_x + p_u)):
        if type(value) is not int or value > 2 * rows + 2:
            raise ValueError(f"the {name} {value!r} cannot give {rows} library terms")
    if min(n_x, p_x) < 1 or min(n_u, p_u) < 0:
        raise ValueError(f"invalid library sizes {(n_x, n_u, p_x, p_u)}")
    if math.comb(n_x + p_x, p_x) - 1 > rows or (n_u and math.comb(n_u + p_u, p_u) - 1 > rows):
        raise ValueError(f"the architecture's library has more than {rows} terms")
    if a.cross_terms and math.comb(n_x + n_u + p_x, p_x) > largest:
        raise ValueError("the architecture's library is implausibly large")
