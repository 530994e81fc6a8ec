"""Every mutation of PILQR's defining pieces fails at least one test.

Each mutation (and the untouched copy) is its own pytest process on its own copy of the
controller; they are independent, so they run side by side, one per core (about 2x on the
project's 2 cores), started once for the module and read by each test. A mutated copy's run
stops at its first failing test (``-x``): one failure is what "caught" means."""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor

import pytest

from tests.services.controller import mutations

pytestmark = pytest.mark.process

UNMUTATED = mutations.Mutation("none", "optimizer.py", "class TrajectoryOptimizer:", "class TrajectoryOptimizer:",
                               tuple(sorted({t for mm in mutations.MUTATIONS for t in mm.tests})))


@pytest.fixture(scope="module")
def runs(request: pytest.FixtureRequest):
    """name -> Future of the failed test ids, for the mutations this session selected (``-k`` runs fewer)."""
    here = request.node.nodeid
    selected = [it for it in request.session.items if it.nodeid.startswith(here)]
    names = {it.callspec.params["mutation"].name for it in selected if hasattr(it, "callspec")}
    want = [m for m in mutations.MUTATIONS if m.name in names]
    if any(it.name == "test_unmutated_copy_passes" for it in selected):
        want.append(UNMUTATED)
    pool = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2))
    futures: dict[str, Future] = {m.name: pool.submit(mutations.run, m, first_only=m is not UNMUTATED) for m in want}
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


@pytest.mark.parametrize("mutation", mutations.MUTATIONS, ids=lambda m: m.name)
def test_mutation_is_caught(mutation, runs):
    failed = runs[mutation.name].result()
    assert failed, f"mutation {mutation.name} survived {mutation.tests}"


def test_unmutated_copy_passes(runs):
    # The check means something only if the untouched copy passes (every test of every file named).
    assert runs[UNMUTATED.name].result() == []
