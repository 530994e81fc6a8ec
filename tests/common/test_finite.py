import numpy as np
import pytest

from common.finite import nonfinite_fields
from common.messages import Header, RobotState


@pytest.mark.unit
def test_nonfinite_fields_are_named():
    assert nonfinite_fields(RobotState()) == []
    s = RobotState(ee_position=np.array([0.0, np.inf, 0.0]), gripper=float("nan"), header=Header(stamp_ns=1))
    assert nonfinite_fields(s) == ["ee_position", "gripper"]
