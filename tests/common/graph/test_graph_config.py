import dataclasses

import pytest

from common.graph.config import GraphConfig


@pytest.mark.unit
def test_every_field_has_help():
    for f in dataclasses.fields(GraphConfig):
        assert f.metadata.get("help"), f.name


@pytest.mark.unit
@pytest.mark.parametrize("field,value", [
    ("savgol_window_s", 0.0), ("savgol_order", 7), ("motion_threshold", 0.0), ("min_motion_frames", 0), ("min_motion_distance", -0.01),
    ("alpha", 0.0), ("tip_pairing", "sideways"),
])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        GraphConfig(**{field: value})


@pytest.mark.unit
@pytest.mark.parametrize("field,value", [("n_points", 0), ("match_max_distance", 0.0), ("rigid_threshold", -0.01), ("rigid_threshold", float("nan"))])
def test_bad_point_settings_name_the_field(field, value):
    from common.graph.points import PointSettings

    with pytest.raises(ValueError, match=field):
        PointSettings(**{field: value})


@pytest.mark.unit
def test_a_config_saved_with_the_point_settings_of_version_1_still_loads():
    from common.config import to_dict

    old = {**to_dict(GraphConfig(alpha=2e-4)), "n_points": 20, "match_max_distance": 1e9, "point_rigid_threshold": 0.02}
    assert GraphConfig.from_dict(old) == GraphConfig(alpha=2e-4)
    with pytest.raises(TypeError, match="tip_pairng"):
        GraphConfig.from_dict({"tip_pairng": "nearest"})


@pytest.mark.unit
def test_flags_round_trip_and_a_bad_flag_names_itself():
    import argparse

    from common.config import add_dataclass_arguments, dataclass_from_args

    ap = argparse.ArgumentParser()
    add_dataclass_arguments(ap, GraphConfig)
    cfg = dataclass_from_args(GraphConfig, ap.parse_args(["--motion-threshold", "0.05", "--no-wrist-edge",
                                                          "--tip-pairing", "thumb-left"]))
    assert cfg == GraphConfig(motion_threshold=0.05, wrist_edge=False, tip_pairing="thumb-left")
    with pytest.raises(ValueError, match="motion_threshold"):
        dataclass_from_args(GraphConfig, ap.parse_args(["--motion-threshold", "-1"]))


@pytest.mark.process
def test_the_graph_logic_imports_no_zenoh():
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[3]

    code = ("import sys, common.graph.nodes, common.graph.cost, common.graph.attention, common.graph.points, "
            "common.graph.state, common.graph.kinematics, common.graph.cloning, common.graph.demo; "
            "print(any('zenoh' in m for m in sys.modules))")
    env = {**os.environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root, env=env)
    assert out.stdout.strip() == "False"
