"""The demonstration plan retimed to what the robot can follow (common/graph/timing.py)."""

import numpy as np
import pytest

from common.graph.attention import DemoPlan
from common.graph.timing import engaged_steps, feasible_times, retime_plan
from common.gripper import episode_states

pytestmark = pytest.mark.unit

T = 30
SPEED = 0.024


def _stack_like(start_gap: float):
    """A hand that starts over the block at x = 0, is on it from step 5 to 12, carries it 0.2 m in 5
    steps (4 cm per step, faster than SPEED), and waits; the robot starts ``start_gap`` m away."""
    pinch = np.zeros((T, 3))
    pinch[:5, 2] = np.linspace(0.15, 0.02, 5)
    pinch[5:, 2] = 0.02
    pinch[12:17, 0] = np.linspace(0.04, 0.2, 5)
    pinch[17:, 0] = 0.2
    engaged = np.zeros(T, bool)
    engaged[4:] = True
    return pinch, np.array([-start_gap, 0.0, 0.02]), engaged


def test_a_plan_the_robot_can_follow_stays_as_it_is():
    pinch = np.zeros((T, 3))
    pinch[:, 0] = np.linspace(0.0, 0.2, T)  # 7 mm per step
    times, reach = feasible_times(pinch, np.array([-0.01, 0.0, 0.0]), SPEED)
    assert reach == 0.0 and np.array_equal(times, np.arange(T))


def test_a_far_start_gets_a_reach_and_the_robot_is_where_the_hand_is_at_every_engaged_step():
    pinch, start, engaged = _stack_like(0.15)
    before = np.linalg.norm(pinch - start, axis=1) - np.arange(T) * SPEED
    assert before[engaged].max() > 0.05  # on the demonstration's clock the robot is 5 cm late at the grasp
    times, reach = feasible_times(pinch, start, SPEED, engaged)
    assert reach > 0 and times[0] == 0 and np.isclose(times[-1], T - 1) and np.all(np.diff(times) >= 0)
    shown = np.rint(times).astype(int)
    at = np.array([np.interp(times, np.arange(T), pinch[:, j]) for j in range(3)]).T
    gap = np.linalg.norm(at - start, axis=1) - np.arange(T) * SPEED
    assert gap[engaged[shown] & (np.arange(T) > 0)].max() <= 1e-9
    # the carry (5 cm per step in the demonstration) is slowed to the robot's speed
    carry = (times >= 11) & (times <= 16)
    assert np.all(np.diff(at[carry, 0]) <= SPEED + 1e-9)


def test_the_gripper_schedule_moves_with_the_retimed_plan():
    pinch, start, engaged = _stack_like(0.15)
    times, _ = feasible_times(pinch, start, SPEED, engaged)
    states = ["open"] * 7 + ["closed"] * 15 + ["open"] * 8  # the hand closes at frame 7, on the block
    stamps = np.arange(T) * 0.1
    uniform, retimed = episode_states(states, stamps, T), episode_states(states, stamps, T, times)
    close_u, close_r = uniform.index("closed"), retimed.index("closed")
    assert close_r > close_u  # later: the robot is still on its way at the demonstration's step 6
    # the close comes when the retimed plan shows the hand at the frame where it closed
    assert np.rint(times[close_r + 1]) >= 7 and np.rint(times[close_r]) <= 7


def test_retime_plan_interpolates_positions_and_takes_the_nearest_anchor():
    objects = np.zeros((T, 1, 3))
    objects[:, 0, 0] = np.arange(T)
    hand = np.zeros((T, 3, 3))
    anchors = np.zeros((T, 1), bool)
    anchors[10:] = True
    p = DemoPlan(("block",), objects, hand, anchors)
    times = np.concatenate([np.zeros(4), np.linspace(0, T - 1, T - 4)])
    q = retime_plan(p, times)
    assert np.allclose(q.objects[:, 0, 0], times)
    assert np.array_equal(q.anchors[:, 0], np.rint(times + 1e-9).astype(int) >= 10)
    with pytest.raises(ValueError, match="non-decreasing"):
        retime_plan(p, times[::-1])


def test_engaged_steps_are_where_the_grip_point_is_at_an_object():
    objects = np.zeros((T, 1, 3))
    hand = np.zeros((T, 3, 3))
    hand[:10, :2, 2] = 0.2  # thumb and index 20 cm above the block for the first 10 steps
    p = DemoPlan(("block",), objects, hand, np.ones((T, 1), bool))
    e = engaged_steps(p)
    assert not e[:10].any() and e[10:].all()


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="speed"):
        feasible_times(np.zeros((T, 3)), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="pinch must be"):
        feasible_times(np.zeros((T, 2)), np.zeros(3), SPEED)
    with pytest.raises(ValueError, match="times must be"):
        episode_states(["open"] * T, np.arange(T), T, np.arange(T - 1))


def _turning_hand(T: int, rates: np.ndarray) -> DemoPlan:
    """A hand (thumb, index, wrist) rolling about the x axis by ``rates`` (rad per interval)."""
    from common.graph.points import turn_z

    angles = np.concatenate([[0.0], np.cumsum(rates)])
    base = np.array([[0.0, -0.02, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.09]])
    swap = np.array([[0, 0, 1.0], [1, 0, 0], [0, 1, 0]])  # turn_z about x: conjugate by an axis swap
    hand = np.stack([base @ (swap @ turn_z(a) @ swap.T).T + [0.1, 0.0, 0.1] for a in angles])
    return DemoPlan(("can",), np.zeros((T, 1, 3)), hand, np.ones((T, 1), bool))


def test_a_fast_turn_is_slowed_to_the_wrist_and_the_holds_give_the_time_back():
    from common.graph.timing import hand_turns, turn_times

    rates = np.r_[np.zeros(5), np.full(4, 0.45), np.zeros(10)]  # tips 1.8 rad in 4 steps, then holds: 20 steps
    p = _turning_hand(20, rates)
    assert np.allclose(hand_turns(p), rates, atol=1e-6)
    times = turn_times(hand_turns(p), 0.2)
    assert times[0] == 0 and times[-1] == pytest.approx(19) and np.all(np.diff(times) >= 0)
    plan_rate = np.interp(times, np.arange(20), np.concatenate([[0.0], np.cumsum(rates)]))
    assert np.max(np.diff(plan_rate)) <= 0.2 + 1e-6  # no episode step turns faster than the wrist
    assert np.array_equal(turn_times(hand_turns(_turning_hand(20, np.full(19, 0.1))), 0.2), np.arange(20.0))  # followable: as it is
    # a move limit binds too: the same turns with the hand also moving 5 cm an interval where it turns
    moves = np.where(rates > 0, 0.05, 0.0)
    both = turn_times(hand_turns(p), 1.0, moves, 0.024)
    shown = np.interp(both, np.arange(20), np.concatenate([[0.0], np.cumsum(moves)]))
    assert np.max(np.diff(shown)) <= 0.024 + 1e-6
    with pytest.raises(ValueError, match="rate"):
        turn_times(hand_turns(p), 0.0)
