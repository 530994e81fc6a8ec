"""Nested ``key=value`` overrides of the scene, walked by common.fields."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from services.sim.config import CameraPose, SceneConfig, _from_dict, parse_overrides

pytestmark = pytest.mark.unit


def test_partial_nested_override_keeps_the_other_nested_fields():
    cfg = SceneConfig.from_dict({"robot_camera": {"fov_deg": 40.0}, "lighting": {"shadows": True}})
    assert cfg.robot_camera.fov_deg == 40.0 and cfg.robot_camera.eye == SceneConfig().robot_camera.eye
    assert cfg.lighting.shadows is True and cfg.lighting.ambient == SceneConfig().lighting.ambient
    assert SceneConfig.from_dict({"robot_camera": CameraPose((1, 0, 1), (0, 0, 0))}).robot_camera.eye == (1, 0, 1)


def test_tuple_items_are_coerced_and_counted():
    cfg = SceneConfig.from_dict(parse_overrides(["demo_table_color=1,0,0,1", "robot_camera.target=0,0,0"]))
    assert cfg.demo_table_color == (1.0, 0.0, 0.0, 1.0) and all(type(v) is float for v in cfg.demo_table_color)
    assert cfg.robot_camera.target == (0.0, 0.0, 0.0)
    assert SceneConfig.from_dict({"demo_table_color": None}).demo_table_color is None  # optional
    with pytest.raises(ValueError, match=r"'table_color' has a malformed value \(1, 0, 0\) \(expected tuple\[float, float, float, float\]\)"):
        SceneConfig.from_dict(parse_overrides(["table_color=1,0,0"]))
    with pytest.raises(ValueError, match="'table_color' must not be None"):
        SceneConfig.from_dict({"table_color": None})
    with pytest.raises(ValueError, match="'robot_camera.eye' has a malformed value 'far'"):
        SceneConfig.from_dict({"robot_camera": {"eye": "far"}})
    with pytest.raises(ValueError, match=r"'lighting.direction' has a malformed value \(1, 'up', 0\)"):
        SceneConfig.from_dict(parse_overrides(["lighting.direction=1,up,0"]))


def test_bools_ints_and_strings_are_strict():
    for d, name in (({"lighting": {"shadows": 1}}, "lighting.shadows"), ({"clutter": True}, "clutter"), ({"block": 3}, "block")):
        with pytest.raises(ValueError, match=f"field '{name}' has a malformed value"):
            SceneConfig.from_dict(d)
    with pytest.raises(ValueError, match="lighting must be a mapping"):
        SceneConfig.from_dict({"lighting": 3})


def test_field_types_overrides_cannot_set_raise():
    @dataclass(frozen=True)
    class WithList:
        names: list[str] = field(default_factory=list)

    with pytest.raises(ValueError, match="field 'names' of type list\\[str\\] cannot be set by an override"):
        _from_dict(WithList, {"names": ["a"]})

    @dataclass(frozen=True)
    class Odd:
        x: set = field(default_factory=set)

    with pytest.raises(TypeError, match="Odd.x has an unsupported type set"):
        _from_dict(Odd, {"x": 1})
