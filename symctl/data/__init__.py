"""Real-environment data: the transition buffer a surrogate is fitted on."""

from symctl.data.buffer import (
    BufferFileError,
    TransitionBuffer,
    TransitionDataError,
    WarmupFullError,
)

__all__ = ["BufferFileError", "TransitionBuffer", "TransitionDataError", "WarmupFullError"]
