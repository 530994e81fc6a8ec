"""``veg imitate``'s refusals come before any worker starts (exit 2, one message)."""

import pytest

from services.controller.prepare import check_demo, check_run
from services.controller.run_config import RunConfig

pytestmark = pytest.mark.unit


def test_point_edges_on_ground_truth_are_refused_at_the_flags_and_learned_pour_is_not():
    # seen: pour was refused only after both workers had started, each printing its usage text
    for config in (RunConfig(task="pour", demo_groundtruth=True), RunConfig(task="pour", perception="groundtruth")):
        with pytest.raises(ValueError, match="point edges weigh 1.0.*ground truth has none"):
            check_run(config)
    check_run(RunConfig(task="pour", record_demo=True))  # learned perception: point nodes from the descriptors service
    check_demo(RunConfig(task="pour", cost="stand-in"))  # the stand-in cost has no graph


def test_a_parsed_pour_demonstration_needs_its_descriptor_views_and_model(tmp_path):
    from dataclasses import replace

    from tests.services.graph.test_graph_node_points import point_demo

    demo = point_demo("pour", 20)
    bare = replace(demo, frames=replace(demo.frames, views={k: v for k, v in demo.frames.views.items() if k != "descriptors"}))
    bare.save(tmp_path / "bare.npz")
    demo.save(tmp_path / "full.npz")
    with pytest.raises(ValueError, match="descriptor images"):
        check_demo(RunConfig(task="pour", rigs=("robot-0",), demo=str(tmp_path / "bare.npz")))
    with pytest.raises(ValueError, match="--descriptors-model"):
        check_demo(RunConfig(task="pour", rigs=("robot-0",), demo=str(tmp_path / "full.npz")))


def test_veg_imitate_refuses_pour_on_ground_truth_before_any_worker(veg):
    r = veg("imitate", "--task", "pour", "--demo-groundtruth")
    assert r.returncode == 2 and "point edges weigh 1.0" in r.stderr, r.stderr
    assert r.stderr.count("usage:") == 1 and "sim@" not in r.stderr and "graph@" not in r.stderr  # its own usage, no worker's


def test_a_run_given_its_own_retimed_demonstration_again_keeps_it():
    """A run's own imitation_demo.npz passed as --demo: registered again, its plan is not retimed twice."""
    import numpy as np

    from common.graph.demo import ImitationDemo
    from services.controller.prepare import retime
    from tests.common.graph.test_graph_demo import graph

    reg, _ = ImitationDemo.from_frames(graph()).registered({"a": np.array([0.0, 0.0, 0.02]), "b": np.array([0.2, 0.0, 0.01])}, "learned")
    once = retime(reg, np.array([-0.25, 0.0, 0.02]))
    assert once.timing["changed"]
    said = []
    assert retime(once, np.array([-0.25, 0.0, 0.02]), said.append) is once and "retimed already" in said[0]
