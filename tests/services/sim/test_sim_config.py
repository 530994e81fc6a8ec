"""Scene variation: one dataclass, seeded, validated with errors that name the field."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim import tasks as tk
from services.sim.config import SceneConfig, SimConfig, parse_overrides
from services.sim.node import SimNode
from common.preview import contact_sheet


@pytest.mark.unit
def test_from_dict_nested_and_overrides() -> None:
    cfg = SceneConfig.from_dict(parse_overrides(
        ["clutter=3", "block=square", "lighting.ambient=0.4", "robot_camera.eye=0.6,0,0.5",
         "table_color=0.2,0.3,0.4,1", "lighting.shadows=true"]))
    assert cfg.clutter == 3 and cfg.block == "square" and cfg.lighting.ambient == 0.4
    assert cfg.robot_camera.eye == (0.6, 0.0, 0.5) and cfg.lighting.shadows is True
    assert SceneConfig.from_dict(cfg.to_dict()) == cfg
    assert SceneConfig.from_dict(None) == SceneConfig()


@pytest.mark.unit
@pytest.mark.parametrize("d,field", [
    ({"clutter": -1}, "clutter"),
    ({"clutter": 2.5}, "clutter"),
    ({"block": "sphere"}, "block"),
    ({"colour": 1}, "colour"),
    ({"lighting": {"ambient": "bright"}}, "lighting.ambient"),
    ({"lighting": {"glow": 1}}, "lighting.glow"),
    ({"robot_camera": {"eye": [0, 0]}}, "eye"),
    ({"perturbation_diameter": 0.5}, "perturbation_diameter"),
    ({"table_color": [2, 0, 0, 1]}, "table_color"),
])
def test_bad_fields_are_named(d: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        SceneConfig.from_dict(d)


@pytest.mark.unit
def test_sim_config_validation() -> None:
    with pytest.raises(ValueError, match="renderer"):
        SimConfig(renderer="vulkan")
    with pytest.raises(ValueError, match="width x height"):
        SimConfig(width=100, height=100)
    with pytest.raises(ValueError, match="substeps"):
        SimConfig.from_dict({"substeps": "many"})
    with pytest.raises(ValueError, match="override"):
        parse_overrides(["clutter"])


@pytest.mark.unit
@pytest.mark.slow
@pytest.mark.parametrize("task", ["push-straight", "stack-simple", "pour"])
def test_seeds_perturb_within_the_6cm_ball(node: SimNode, task: str) -> None:
    layout = tk.LAYOUTS[task]
    starts, ees = [], []
    for seed in range(6):
        node.reset(task, seed)
        sc = node.scene
        for role, xy in layout.objects.items():
            assert np.linalg.norm(sc.start_xy[role] - np.asarray(xy)) <= 0.03 + 1e-9
        assert np.linalg.norm(sc.ee_start - np.asarray(layout.ee)) <= 0.03 + 1e-9
        pos = node.ground_truth()["objects"]
        starts.append(np.concatenate([pos[name][:2] for name in sorted(sc.roles.values())]))
        ees.append(node.robot_state().ee_position)
        # The robot really starts where it was sampled.
        assert np.linalg.norm(ees[-1] - sc.ee_start) < 0.01
    starts = np.array(starts)
    assert len({tuple(np.round(s, 6)) for s in starts}) == len(starts)
    assert np.ptp(starts, axis=0).max() > 0.01
    assert np.ptp(np.array(ees), axis=0).max() > 0.01


@pytest.mark.unit
@pytest.mark.slow
def test_zero_perturbation_is_nominal(node: SimNode) -> None:
    node.reset("stack", 3, {"perturbation_diameter": 0.0})
    assert np.allclose(node.scene.start_xy["block"], tk.LAYOUTS["stack"].objects["block"])


@pytest.mark.unit
@pytest.mark.slow
def test_clutter_and_substitution(node: SimNode) -> None:
    node.reset("stack", 2, {"clutter": 5, "block": "square"})
    names = set(node.ground_truth()["objects"])
    assert "orange_square" in names and "yellow_octagon" not in names
    assert sum(n.startswith("distractor_") for n in names) == 5
    node.reset("pour", 2, {"can": "tall_can", "n_spheres": 15})
    names = node.ground_truth()["objects"]
    assert "tall_can" in names and sum(n.startswith("sphere_") for n in names) == 15
    assert node.ground_truth()["roles"]["can"] == "tall_can"


@pytest.mark.unit
@pytest.mark.slow
def test_lighting_and_table_colour_change_the_image(node: SimNode) -> None:
    node.reset("push-straight", 0)
    base = node.render("front").rgb.astype(int)
    node.reset("push-straight", 0, {"table_color": [0.2, 0.5, 0.2, 1.0]})
    green = node.render("front").rgb.astype(int)
    node.reset("push-straight", 0, {"lighting": {"ambient": 0.3, "diffuse": 0.3}})
    dark = node.render("front").rgb.astype(int)
    assert np.abs(green - base).mean() > 10
    assert dark.mean() < base.mean() - 10


@pytest.mark.unit
def test_contact_sheet(tmp_path) -> None:
    import cv2

    frames = [np.full((24, 32, 3), i, np.uint8) for i in range(10)]
    out = contact_sheet(frames, tmp_path / "sheet.png", labels=False)
    img = cv2.imread(str(out))
    assert img.shape == (24, 96, 3)
    assert [img[0, 0, 0], img[0, 40, 0], img[0, 90, 0]] == [0, 5, 9]
    with pytest.raises(ValueError):
        contact_sheet([], tmp_path / "x.png")
