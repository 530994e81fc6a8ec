"""What is cloned from the demonstrator outright: a missing aperture reading never decides the gripper."""

import numpy as np
import pytest

from common.graph.cloning import GRIP_THRESHOLD, clone_gripper
from common.graph.demo import ImitationDemo
from tests.helpers.graph_scenes import pinched_push_frames

pytestmark = pytest.mark.unit


def test_a_missing_aperture_does_not_open_a_pinched_gripper():
    moving = np.ones((31, 1), bool)
    pinched = np.full(31, 0.02)
    assert clone_gripper(pinched, moving) == "closed"
    one_missing = pinched.copy()
    one_missing[12] = np.nan  # seen: one NaN in 31 frames turned the cloned gripper "open"
    assert clone_gripper(one_missing, moving) == "closed"
    eight_missing = pinched.copy()
    eight_missing[::4] = np.nan
    assert clone_gripper(eight_missing, moving) == "closed"
    assert clone_gripper(np.full(31, np.nan), moving) == "open"  # nothing measured: the task's open gripper
    misread = pinched.copy()
    misread[[12, 20, 24]] = GRIP_THRESHOLD + 0.008  # seen from an off-default camera: a pinch read 4.1-4.8 cm in 3 frames
    assert clone_gripper(misread, moving) == "closed"
    spread = pinched.copy()
    spread[10:] = GRIP_THRESHOLD + 0.01  # a hand open on most of the moving steps opens it
    assert clone_gripper(spread, moving) == "open"
    assert clone_gripper(np.full(31, 0.09), moving) == "open"


def test_a_parsed_pinched_push_with_missing_readings_is_cloned_closed():
    frames = pinched_push_frames()
    assert ImitationDemo.from_frames(frames).gripper == "closed"
    ap = frames.aperture.copy()
    ap[[3, 15, 20]] = np.nan
    d = ImitationDemo.from_frames(type(frames)(**{**frames.__dict__, "aperture": ap}))
    assert d.gripper == "closed" and np.all(np.isfinite(d.apertures)) and np.all(d.apertures < GRIP_THRESHOLD)


def test_the_robot_gripper_at_reset_is_the_tasks_where_the_task_fixes_it():
    from common.graph.demo import robot_gripper

    wide = np.full(10, 0.09)  # the person's fingers open: on push-straight-grasped they carry the block
    moving = np.ones((10, 1), bool)
    assert robot_gripper("push-straight-grasped", wide, moving) == "closed"  # the task holds it closed (paper 4.1)
    assert robot_gripper("push-straight", wide, moving) == "open"  # cloned
    assert robot_gripper("stack", wide, moving) == "task"  # the schedule drives it


def _rotx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_the_tilt_is_the_hands_turn_about_the_table_x_axis_gaps_bridged():
    """A hand (thumb tip, index tip, wrist) holding a can and turning 0.2 rad a step about x from step
    5 to 15: the tilt steps are +0.2 there (tipping the top towards -y, as the pour action does), 0
    elsewhere; a turn about z gives no tilt; a step with no reading is bridged."""
    from common.graph.cloning import clone_tilt_steps

    T = 20
    base = np.array([[-0.04, 0.0, 0.03], [-0.04, 0.01, -0.02], [-0.08, 0.03, 0.1]])
    angle = np.clip(np.arange(T) - 5, 0, 10) * 0.2
    hand = np.stack([base @ _rotx(a).T + [0.0, 0.1, 0.05] for a in angle])
    steps = clone_tilt_steps(hand)
    assert steps.shape == (T,) and steps[-1] == 0.0
    np.testing.assert_allclose(steps[:-1], np.diff(angle), atol=1e-9)
    top = np.array([0.0, 0.0, 1.0]) @ _rotx(angle[-1]).T
    assert top[1] < 0  # positive tilt tipped the top towards -y
    gappy = hand.copy()
    gappy[8] = np.nan
    np.testing.assert_allclose(clone_tilt_steps(gappy)[:-1], np.diff(angle), atol=0.02)  # a steady turn, bridged
    c, s = np.cos(0.1), np.sin(0.1)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    spun = np.stack([base @ np.linalg.matrix_power(rz, t).T for t in range(T)])
    assert np.abs(clone_tilt_steps(spun)).max() < 1e-9
    assert not clone_tilt_steps(np.full((T, 3, 3), np.nan)).any()


def test_follow_steps_go_where_the_path_goes_within_the_speed_or_keep_the_offset():
    from common.graph.cloning import follow_steps

    T = 10
    path = np.zeros((T, 3))
    path[:, 0] = np.linspace(0.0, 0.09, T)  # 1 cm a step along x
    start = np.array([-0.05, 0.0, 0.0])  # 5 cm behind the path's start
    steps = follow_steps(path, start, 0.02)
    assert np.abs(steps).max() <= 0.02 + 1e-12 and not steps[-1].any()
    end = start + steps.sum(0)
    np.testing.assert_allclose(end, path[-1], atol=1e-9)  # caught up: 2 cm a step against the path's 1
    kept = follow_steps(path, start, 0.02, keep_offset=True)
    np.testing.assert_allclose(kept[:-1, 0], 0.01)  # only the path's own moves
    np.testing.assert_allclose(start + kept.sum(0), start + path[-1] - path[0])
    gappy = path.copy()
    gappy[3:5] = np.nan
    np.testing.assert_allclose(follow_steps(gappy, start, 0.02, keep_offset=True), kept, atol=1e-12)
    assert not follow_steps(np.full((T, 3), np.nan), start, 0.02).any()
