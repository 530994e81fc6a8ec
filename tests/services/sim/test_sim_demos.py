"""Each scripted demonstration solves its own task, physically, under the task's success check."""

from __future__ import annotations

import numpy as np
import pytest

from common.tasks import TASKS
from services.sim.hand import KEYPOINTS
from services.sim.node import SimNode, run_demonstration

pytestmark = [pytest.mark.unit, pytest.mark.slow]


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("seed", [0, 7])
def test_demonstration_succeeds(node: SimNode, task: str, seed: int) -> None:
    states = list(run_demonstration(node, task, seed))
    assert len(states) == TASKS[task].episode_length + 1
    assert [s.t for s in states] == list(range(len(states)))
    assert node.success(), f"{task} seed {seed}: demonstration did not succeed"


@pytest.mark.parametrize("task", list(TASKS))
def test_not_solved_at_start(node: SimNode, task: str) -> None:
    node.reset(task, 0, rig="demo")
    assert not node.success()
    node.reset(task, 0, rig="robot")
    assert not node.success()


@pytest.mark.parametrize("task,variation", [
    ("push-straight", {"block": "square"}),
    ("stack", {"block": "square"}),
    ("pour", {"can": "tall_can"}),
    ("push-direction-change", {"clutter": 4}),
])
def test_demonstration_with_substitution_or_clutter(node: SimNode, task: str, variation: dict) -> None:
    for _ in run_demonstration(node, task, 3, variation):
        pass
    assert node.success()


def test_keypoints_and_aperture_follow_the_grasp(node: SimNode) -> None:
    states = list(run_demonstration(node, "stack", 0))
    for s in states:
        assert set(s.keypoints) == set(KEYPOINTS)
        assert all(v.shape == (3,) and np.all(np.isfinite(v)) for v in s.keypoints.values())
        gap = np.linalg.norm(s.keypoints["thumb_tip"] - s.keypoints["index_tip"])
        assert gap == pytest.approx(s.aperture, abs=1e-6)
    ap = np.array([s.aperture for s in states])
    held = np.array([s.grasping is not None for s in states])
    # Open at the start and end, closed on the block (5 cm across plus the fingers) while held.
    assert ap[0] > 0.085 and ap[-1] > 0.085
    assert held.any() and np.all((ap[held] > 0.06) & (ap[held] < 0.075))
    assert not held[0] and not held[-1]
    # The block moved with the hand: it ends on the ring.
    gt = node.ground_truth()
    assert np.linalg.norm(gt["objects"]["yellow_octagon"][:2] - gt["objects"]["purple_ring"][:2]) < 0.02
    assert gt["aperture"] == pytest.approx(states[-1].aperture, abs=1e-9)


def test_push_moves_block_by_contact_not_grasp(node: SimNode) -> None:
    states = list(run_demonstration(node, "push-straight", 1))
    assert all(s.grasping is None for s in states)
    start = node.scene.start_xy["block"]
    end = node.ground_truth()["objects"]["yellow_octagon"][:2]
    assert np.linalg.norm(end - start) > 0.1


def test_pour_moves_liquid(node: SimNode) -> None:
    states = list(run_demonstration(node, "pour", 2))
    inside = node.spheres_in_mug()
    assert inside.mean() > 0.5
    assert states[-1].grasping == "can"
