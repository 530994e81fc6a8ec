import dataclasses

import pytest

from services.graph.config import GraphConfig


def test_every_field_has_help():
    for f in dataclasses.fields(GraphConfig):
        assert f.metadata.get("help"), f.name


@pytest.mark.parametrize("field,value", [
    ("savgol_window_s", 0.0), ("savgol_order", 7), ("motion_threshold", 0.0), ("min_motion_frames", 0),
    ("alpha", 0.0), ("n_points", 0), ("match_max_distance", 0.0), ("tip_pairing", "sideways"),
])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        GraphConfig(**{field: value})
