"""Saving and loading a fitted :class:`~symctl.surrogate.model.AESINDyC` in safe formats.

A saved model is a directory with two files:

- ``surrogate.json``: the format and its version, the architecture, the polynomial library
  (exponent table), the mask, the input normalisation, the shapes of all weights, and the
  package versions;
- ``surrogate.pt``: the ``state_dict`` (weights, mask and input normalisation), read back
  with ``torch.load(weights_only=True)``, which unpickles tensors only.

Loading rebuilds the model from the JSON, checks the library against the rebuilt one and
the weights against the JSON, and refuses anything that does not match.
"""

from __future__ import annotations

import json
import os
from importlib.metadata import version
from pathlib import Path
from typing import Any

import torch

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
    torch.save(state, path / _WEIGHTS)
    (path / _JSON).write_text(json.dumps(description, indent=1) + "\n")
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
        description: dict[str, Any] = json.loads((path / _JSON).read_text())
    except (OSError, json.JSONDecodeError) as err:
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
        stored_library = PolynomialLibrary.from_dict(description["library"])
        mask = torch.tensor(description["mask"], dtype=torch.float32)
        model = AESINDyC(architecture)
    except Exception as err:  # any malformed or mismatched description is a file error
        raise _fail(path, f"malformed description: {err}") from None
    if stored_library.to_dict() != model.library.to_dict():
        raise _fail(path, "the stored library differs from the one of the architecture")
    expected = {name: tuple(t.shape) for name, t in model.state_dict().items()}
    if found != expected:
        raise _fail(
            path, f"weights do not match the architecture: expected {expected}, found {found}"
        )
    if not all(torch.isfinite(t).all() for t in state.values()):
        raise _fail(path, "the weights hold non-finite values")
    if not torch.equal(state["mask"], mask) or not torch.all((mask == 0) | (mask == 1)):
        raise _fail(path, "the mask must be 0/1 and equal in the weights and the description")
    model.load_state_dict(state)
    if description.get("normalisation") != _normalisation(model):
        raise _fail(path, "the normalisation in the weights differs from the described one")
    model.eval()
    return model
