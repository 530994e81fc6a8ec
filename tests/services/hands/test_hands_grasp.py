"""Grasp and release with hysteresis; the demonstration's gripper schedule for the controller."""

from __future__ import annotations

import numpy as np
import pytest

from services.hands.grasp import Hysteresis, demo_gripper_schedule, event_step_error, grasp_events, schedule_text


def test_hysteresis_ignores_wobble_inside_the_band():
    ap = [0.09, 0.09, 0.079, 0.076, 0.080, 0.074, 0.077, 0.081, 0.079, 0.083, 0.09]
    states, events = grasp_events(ap, 0.075, 0.082)
    assert events == [(5, "grasp"), (9, "release")]
    assert states[:5] == ["open"] * 5 and states[5:9] == ["closed"] * 4 and states[9:] == ["open"] * 2
    # one threshold at the middle (no hysteresis) would chatter on the same data
    single = (np.asarray(ap) > 0.0785).astype(int)
    assert np.count_nonzero(np.diff(single)) > 2


def test_unknown_apertures_keep_the_state_and_first_value_sets_it():
    h = Hysteresis(0.05, 0.06)
    assert h.update(float("nan")) is None and h.state is None
    assert h.update(0.03) is None and h.state == "closed"  # starts closed: no event
    assert h.update(None) is None and h.state == "closed"
    assert h.update(0.07) == "release"
    with pytest.raises(ValueError, match="close_below"):
        Hysteresis(0.08, 0.07)


def test_event_step_error():
    truth = [(8, "grasp"), (24, "release")]
    assert event_step_error([(8, "grasp"), (25, "release")], truth, 30) == 0.5
    assert event_step_error([(8, "grasp")], truth, 30) == 15.0  # a missed release costs the episode
    assert event_step_error([], [], 30) == 0.0


def test_demo_schedule_feeds_the_controller():
    states = ["open"] * 7 + ["closed"] * 17 + ["open"] * 7  # 31 frames: t = 0..30
    text, override = demo_gripper_schedule(states, "stack")
    assert text == "open*6,closed*17,open*7"
    assert override.shape == (30, 4) and np.isnan(override[:, :3]).all()
    assert override[5, 3] == 1.0 and override[6, 3] == 0.0 and override[23, 3] == 1.0
    with pytest.raises(ValueError, match="frames"):
        demo_gripper_schedule(states[:-1], "stack")
    with pytest.raises(ValueError, match="no gripper action"):
        demo_gripper_schedule(states, "push-straight")
    assert schedule_text(["closed", "closed", "open"]) == "closed*2,open*1"
