"""``veg imitate``'s refusals come before any worker starts (exit 2, one message)."""

import pytest

from services.controller.prepare import check_demo, check_run
from services.controller.run_config import RunConfig

pytestmark = pytest.mark.unit


def test_a_task_with_point_edges_is_refused_at_the_flags_not_by_its_graph_services():
    # seen: pour was refused only after both workers had started, each printing its usage text
    for config in (RunConfig(task="pour", demo_groundtruth=True), RunConfig(task="pour", perception="groundtruth")):
        with pytest.raises(ValueError, match="point edges weigh 1.0"):
            check_run(config)
    with pytest.raises(ValueError, match="point edges weigh 1.0"):
        check_demo(RunConfig(task="pour", rigs=("robot-0",), demo="pour.npz"))  # veg controller's check too
    check_demo(RunConfig(task="pour", cost="stand-in"))  # the stand-in cost has no graph


def test_veg_imitate_refuses_pour_before_any_worker(veg):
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
