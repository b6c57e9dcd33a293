"""Fixtures: data of the known system and a surrogate fitted to it (once per session)."""

from __future__ import annotations

import pytest
from known_system import known_system_buffer, make_surrogate

from symctl.data import TransitionBuffer
from symctl.surrogate import Surrogate


@pytest.fixture(scope="session")
def known_buffer() -> TransitionBuffer:
    return known_system_buffer(60, seed=0)


@pytest.fixture(scope="session")
def fitted(known_buffer) -> Surrogate:
    return make_surrogate().fit(known_buffer)
