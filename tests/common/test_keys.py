import pytest
import zenoh

from common import keys

pytestmark = pytest.mark.unit


def test_layout():
    assert keys.stream("robot", "camera", "front", "rgbd") == "veg/robot/camera/front/rgbd"
    assert keys.rpc("demo", "sim", "reset") == "veg/demo/@rpc/sim/reset"
    assert keys.alive("robot", "sim", "host-12") == "veg/robot/@alive/sim/host-12"
    assert keys.camera_rgbd("demo", "front") == "veg/demo/camera/front/rgbd"


def test_recorder_pattern_skips_rpc_and_liveliness():
    pattern = zenoh.KeyExpr(keys.rig_streams("robot"))
    assert pattern.intersects(zenoh.KeyExpr("veg/robot/camera/front/rgbd"))
    assert not pattern.intersects(zenoh.KeyExpr(keys.rpc("robot", "sim", "reset")))
    assert not pattern.intersects(zenoh.KeyExpr(keys.alive("robot", "sim", "x")))
    assert not pattern.intersects(zenoh.KeyExpr("veg/demo/camera/front/rgbd"))


@pytest.mark.parametrize("bad", ["Robot", "", "a/b", "*", "@x", "a b"])
def test_bad_parts_are_named(bad):
    with pytest.raises(keys.KeyFormatError, match="rig"):
        keys.stream(bad, "camera", "front")


def test_remap_and_parse():
    assert keys.remap_rig("veg/robot/camera/front/rgbd", "demo") == "veg/demo/camera/front/rgbd"
    t = keys.AliveToken.parse("veg/robot/@alive/sim/h-1")
    assert (t.rig, t.service, t.instance) == ("robot", "sim", "h-1")
    with pytest.raises(ValueError):
        keys.AliveToken.parse("veg/robot/sim/h-1")
