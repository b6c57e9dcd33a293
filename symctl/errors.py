"""Typed errors of symctl.

Every error subclasses a built-in exception, so ``except ValueError`` keeps working, and says
what was expected, what was received and how to fix it.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

__all__ = [
    "ActionError",
    "ConfigError",
    "DataError",
    "DivergenceError",
    "InitialStateError",
    "MPCConfigError",
    "NotFittedError",
    "ObservationError",
    "UnknownNameError",
    "suggest",
]


class ActionError(ValueError):
    """An action has the wrong shape or holds non-finite values."""


class ConfigError(ValueError):
    """A training config (a TOML file, a dict or a dataclass field) is invalid.

    The message names the table and the key (``[ppo] learning_rate must be > 0, got -1``).
    """


class DataError(ValueError):
    """Data given to a fit are empty, too few, of the wrong width or not finite."""


class MPCConfigError(ValueError):
    """An argument of an MPC controller is out of its range."""


class ObservationError(ValueError):
    """An observation has the wrong shape or holds non-finite values."""


class DivergenceError(FloatingPointError):
    """A fit or a rollout left the floating-point range (the message says what was restored)."""


class InitialStateError(ValueError):
    """An initial state passed through ``reset(options={"initial_state": ...})`` is invalid."""


class UnknownNameError(KeyError):
    """A preset, controller, window or option name is not known.

    The message lists the known names and the closest match.
    """

    def __init__(self, kind: str, name: str, known: Iterable[str]) -> None:
        known = sorted(known)
        self.kind, self.name, self.known = kind, name, known
        super().__init__(
            f"unknown {kind} {name!r}{suggest(name, known)}; known: {', '.join(known)}"
        )

    def __str__(self) -> str:  # KeyError would otherwise print the repr of the message
        return str(self.args[0])


class NotFittedError(RuntimeError):
    """A fitted attribute was read before ``fit`` was called."""


def suggest(name: str, known: Iterable[str]) -> str:
    """Return ``"; did you mean 'x'?"`` for the closest known name, or an empty string.

    Parameters
    ----------
    name : str
        The name that was given.
    known : iterable of str
        The names that are valid.
    """
    match = difflib.get_close_matches(name, list(known), n=1)
    return f"; did you mean {match[0]!r}?" if match else ""
