"""Every test says which layer it is in (pyproject.toml's markers), so ``make test-fast``
(``-m "unit and not slow"``) runs exactly the quick tests that start no process and train nothing."""

from __future__ import annotations

import pytest

from tests.conftest import UNMARKED

pytestmark = pytest.mark.unit


def test_every_collected_test_is_unit_process_or_train(request: pytest.FixtureRequest):
    """``unit``: no process, bus or Zenoh session, no training; ``process``: starts processes or
    Zenoh sessions; ``train``: trains a model. ``process`` and ``train`` may go together, ``unit``
    goes alone, and only a ``unit`` test is ``slow`` (the simulator, or half a second or more).
    Mark a module with ``pytestmark = pytest.mark.<layer>``, or each test where a module mixes."""
    assert request.config.stash[UNMARKED] == []
