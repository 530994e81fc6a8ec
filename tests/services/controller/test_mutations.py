"""Every mutation of PILQR's defining pieces fails at least one test (about 20 s)."""

import pytest

from tests.services.controller import mutations


@pytest.mark.parametrize("mutation", mutations.MUTATIONS, ids=lambda m: m.name)
def test_mutation_is_caught(mutation):
    failed = mutations.run(mutation)
    assert failed, f"mutation {mutation.name} survived {mutation.tests}"


def test_unmutated_copy_passes():
    # The check means something only if the untouched copy passes.
    m = mutations.Mutation("none", "optimizer.py", "class TrajectoryOptimizer:", "class TrajectoryOptimizer:",
                           tuple(sorted({t for mm in mutations.MUTATIONS for t in mm.tests})))
    assert mutations.run(m) == []
