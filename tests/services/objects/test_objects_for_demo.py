"""A run's detector named by the task's layout (``veg train objects --for-demo R.mcap``)."""

import numpy as np
import pytest

pytestmark = [pytest.mark.unit, pytest.mark.slow]


def _scene(task, seed, variation=None):
    from services.objects import proposals as pr
    from services.objects.config import ProposalConfig
    from services.objects.simscenes import training_pair
    from services.sim.api import SimNode, layout_positions

    with SimNode() as node:
        full, empty, _, truth = training_pair(node, task, seed, "demo", variation)
        named = {node.scene.roles[r]: xy for r, xy in layout_positions(task).items()}
    return full, pr.propose(full, empty, ProposalConfig(), 0), named, truth


def test_a_held_block_cut_in_two_by_the_fingers_is_one_named_object():
    """Seen: stack-simple's demonstration starts with the block in the hand; background subtraction
    found 3 objects for 2 names (the fingers cut the block), and the naming refused the scene."""
    from services.objects.for_demo import LAYOUT_NAMING_M, named_by_layout

    full, props, named, truth = _scene("stack-simple", 101)
    assert len(props) == 3  # the ring, and the block in two pieces
    got = named_by_layout(props, full, named, LAYOUT_NAMING_M)
    assert sorted(p.name for p in got) == sorted(named) == ["purple_ring", "yellow_octagon"]
    for p in got:  # each named mask is that object's (evaluation truth only), the block's both pieces
        inside = (truth.mask(p.name) & p.mask).sum() / p.mask.sum()
        assert inside > 0.95, (p.name, inside)
    block = next(p for p in got if p.name == "yellow_octagon")
    assert block.area == sum(q.area for q in props if (truth.mask("yellow_octagon") & q.mask).any())


def test_clutter_is_left_out_and_a_missing_object_is_named():
    from services.objects.for_demo import LAYOUT_NAMING_M, named_by_layout

    full, props, named, _ = _scene("push-straight", 4, {"clutter": 3})
    assert len(props) > 2
    got = named_by_layout(props, full, named, LAYOUT_NAMING_M)
    assert sorted(p.name for p in got) == sorted(named)
    away = {n: np.asarray(xy) + (0.0, 0.25) if n == "purple_ring" else xy for n, xy in named.items()}
    with pytest.raises(ValueError, match="where the task lays out purple_ring"):
        named_by_layout(props, full, away, LAYOUT_NAMING_M)
