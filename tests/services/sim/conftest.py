"""Shared fixtures of the simulator tests: one SimNode per module (pybullet is not thread-safe)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.sim.config import SimConfig
from services.sim.node import SimNode


@pytest.fixture(scope="module")
def node() -> Iterator[SimNode]:
    n = SimNode(SimConfig())
    yield n
    n.close()
