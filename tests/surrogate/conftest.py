"""Fixtures: data of the known system and a surrogate fitted to it (once per session)."""

from __future__ import annotations

import pytest
from helpers import known_surrogate, known_system_buffer

from symctl.data import TransitionBuffer
from symctl.surrogate import Surrogate


@pytest.fixture(scope="session")
def known_buffer() -> TransitionBuffer:
    return known_system_buffer(60, seed=0)


@pytest.fixture(scope="session")
def fitted(known_buffer) -> Surrogate:
    return known_surrogate().fit(known_buffer)
