"""Where results live: ``results/*.json`` with their provenance, ``reports/*.md`` from them.

Every figure the project publishes is computed by a named command that writes one JSON file
under ``results/`` (:func:`write_result`) and renders the Markdown under ``reports/`` (or
next to the JSON) from that file alone, so a report can be regenerated without rerunning
the experiment. Each file carries a ``provenance`` object:

==============  ==========================================================================
key             value
==============  ==========================================================================
``command``     the command line that produced the file
``git``         ``{"commit": sha or null, "dirty": bool or null}`` of the source tree
``versions``    the installed versions of symctl and the libraries its numbers depend on
``date``        UTC time of writing, ISO 8601
``machine``     platform, processor, Python, and the CPUs this process may use
==============  ==========================================================================

``git.dirty`` is true when tracked files differ from the commit: such a result cannot be
reproduced from the commit alone. Outside a git checkout (an installed package) both fields
are null.
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from symctl.artifacts import atomic_write_json, read_json

__all__ = ["PROVENANCE_PACKAGES", "provenance", "read_result", "write_result"]

PROVENANCE_PACKAGES = (
    "symctl",
    "numpy",
    "scipy",
    "torch",
    "gymnasium",
    "stable-baselines3",
    "casadi",
    "osqp",
    "control",
    "sympy",
)
"""The packages whose versions a result records."""


def _git(*args: str) -> str | None:
    """Output of ``git args`` in the source tree of this package, or None outside git."""
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def _versions() -> dict[str, str | None]:
    found: dict[str, str | None] = {}
    for name in PROVENANCE_PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def provenance(command: str | Sequence[str] | None = None) -> dict[str, Any]:
    """The provenance of a result written now (see the module docstring).

    Parameters
    ----------
    command : str or sequence of str, optional
        The command that produced the result (default: this process's command line).
    """
    if command is None:
        command = [Path(sys.argv[0]).name, *sys.argv[1:]]
    if not isinstance(command, str):
        command = shlex.join(command)
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "command": command,
        "git": {
            "commit": commit.strip() if commit else None,
            "dirty": None if status is None else bool(status.strip()),
        },
        "versions": _versions(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.machine(),
            "python": platform.python_version(),
            "cpus": cpus,
        },
    }


def write_result(
    path: str | os.PathLike[str],
    fmt: tuple[str, int],
    data: dict[str, Any],
    command: str | Sequence[str] | None = None,
    origin: dict[str, Any] | None = None,
) -> Path:
    """Write ``data`` with its format and :func:`provenance` to ``path`` (atomically).

    Parameters
    ----------
    path : path
        The JSON file (its directory is created).
    fmt : (str, int)
        Format name and version, checked by :func:`read_result`.
    data : dict
        The result; must not hold the keys ``format``, ``format_version`` or ``provenance``.
    command : str or sequence of str, optional
        As for :func:`provenance`.
    origin : dict, optional
        The :func:`provenance` taken when the computation started (default: taken now); a
        long run takes it first, so that the commit it records is the code that ran.
    """
    reserved = {"format", "format_version", "provenance"} & set(data)
    if reserved:
        raise ValueError(f"a result must not set {sorted(reserved)}: write_result adds them")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    origin = provenance(command) if origin is None else origin
    record = {"format": fmt[0], "format_version": fmt[1], "provenance": origin}
    return atomic_write_json(out, {**record, **data})


def read_result(path: str | os.PathLike[str], fmt: tuple[str, int]) -> dict[str, Any]:
    """Read a result written by :func:`write_result`, checking its format and version.

    Raises
    ------
    MissingArtifactError, CorruptArtifactError, IncompatibleVersionError
        As :func:`symctl.artifacts.read_json`.
    """
    return read_json(path, *fmt)
