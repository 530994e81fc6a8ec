"""Registration of the demonstration onto the robot scene from perceived start positions (ImitationDemo.registered,
services/objects/locate.py)."""

import numpy as np
import pytest

from common.graph.attention import rotation_z
from common.graph.demo import ImitationDemo
from tests.helpers.graph_scenes import demo_graph


def _start(demo: ImitationDemo, angle: float, shift=(0.05, -0.02, 0.0)) -> dict[str, np.ndarray]:
    """The demonstration's start arrangement turned by ``angle`` about its anchor and moved: a robot scene's."""
    p = demo.plan
    a = p.objects[0, p.names.index(demo.layout.anchors[0])]
    return {n: (p.objects[0, j] - a) @ rotation_z(angle).T + a + np.asarray(shift) for j, n in enumerate(p.names)}


@pytest.mark.unit
def test_the_demonstration_turns_onto_the_perceived_start_with_its_yaw_and_says_by_what(tmp_path):
    demo = demo_graph()
    reg, ang = demo.registered(_start(demo, np.radians(20)), "learned")
    assert np.isclose(np.degrees(ang), 20) and reg.registration["by"] == "learned" and np.isclose(reg.registration["turn_deg"], 20)
    assert np.isclose(reg.yaw, demo.yaw + np.radians(20))
    a = demo.layout.anchors[0]
    j, k = reg.plan.names.index(a), 1 - reg.plan.names.index(a)
    want = (demo.plan.objects[-1, k] - demo.plan.objects[-1, j]) @ rotation_z(np.radians(20)).T  # offsets turned, lengths kept
    assert np.allclose(reg.plan.objects[-1, k] - reg.plan.objects[-1, j], want)
    back = ImitationDemo.load(reg.save(tmp_path / "d.npz"))
    assert back.registration == reg.registration and np.allclose(back.plan.objects, reg.plan.objects)
    # an unregistered demonstration says so
    assert ImitationDemo.load(demo.save(tmp_path / "raw.npz")).registration is None


@pytest.mark.unit
def test_registration_needs_two_of_the_demonstrations_objects_seen():
    demo = demo_graph()
    start = _start(demo, 0.3)
    start.pop(demo.plan.names[1])
    with pytest.raises(ValueError, match="needs at least two of the demonstration's objects"):
        demo.registered(start, "learned")
    with pytest.raises(ValueError, match="needs at least two"):
        demo.registered({**start, demo.plan.names[1]: np.full(3, np.nan)}, "learned")


def _untrained(tmp_path, names):
    from common.training import save_model
    from services.objects.config import UNetSettings
    from services.objects.detector import UNet

    st = UNetSettings(n_objects=2, width=4, levels=2)
    return str(save_model(tmp_path / "m.pt", UNet(st), st, meta={"names": list(names), "depth_offset_m": {}}))


@pytest.mark.process
def test_imitate_with_learned_perception_stops_when_the_model_cannot_register_the_demonstration(procs, tmp_path):
    """Registration uses what the objects model sees, never the simulator's poses: a model of other
    objects is refused by name, and one that sees nothing stops the run before any worker starts."""
    from services.objects.locate import perceived_start

    with pytest.raises(ValueError, match=r"names \['a', 'b'\] are not objects of task push-straight"):
        perceived_start(_untrained(tmp_path, ["a", "b"]), "push-straight", 0)
    blind = _untrained(tmp_path, ["purple_ring", "yellow_octagon"])  # untrained: finds nothing
    r = procs.run_veg("imitate", "--task", "push-straight", "--demo-groundtruth", "--objects-model", blind, "--out", str(tmp_path / "y"), timeout=120)
    assert r.returncode == 1 and "needs at least two of the demonstration's objects" in r.stderr, r.stderr[-2000:]
    assert "NAMED ORACLE, the demonstration side only" in r.stderr and "started sim@" not in r.stderr
