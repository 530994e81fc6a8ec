"""Grasp and release with hysteresis; the demonstration's gripper schedule for the controller."""

from __future__ import annotations

import numpy as np
import pytest

from common.gripper import (Hysteresis, demo_gripper_schedule, demo_states, episode_states, event_step_error, grasp_events,
                                  measured_apertures, schedule_text, wait_for_arrival)

pytestmark = pytest.mark.unit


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
    states = ["open"] * 7 + ["closed"] * 17 + ["open"] * 7  # 31 frames: t = 0..30, closed in 7..23
    text, override = demo_gripper_schedule(states, "stack")
    # on the plan's time axis (step k at frame k * 30 / 29), action k takes the state at step k + 1:
    # action 5 -> frame 6.2 (open), 6 -> 7.2 (closed), 21 -> 22.8 (closed), 22 -> 23.8 -> 24 (open)
    assert text == "open*6,closed*16,open*8"
    assert override.shape == (30, 4) and np.isnan(override[:, :3]).all()
    assert override[5, 3] == 1.0 and override[6, 3] == 0.0 and override[21, 3] == 0.0 and override[22, 3] == 1.0
    with pytest.raises(ValueError, match="no gripper action"):
        demo_gripper_schedule(states, "push-straight")
    with pytest.raises(ValueError, match="at least 2 frames"):
        demo_gripper_schedule(["open"], "stack")
    assert schedule_text(["closed", "closed", "open"]) == "closed*2,open*1"


def test_a_demonstration_of_any_length_is_resampled_to_the_episode():
    # 61 frames at 0.2 s (twice the episode's rate) over the same 12 s: action k takes the frame
    # nearest to step k + 1's time, (k + 1) * 12 / 29 s (the last: 12 s)
    fine = ["closed" if 12 <= t < 42 else "open" for t in range(61)]
    want = [fine[min(int(np.floor((k + 1) * 12 / 29 / 0.2 + 0.5)), 60)] for k in range(30)]
    assert episode_states(fine, np.arange(61) * 0.2, 30) == want
    assert want.index("closed") == 5 and want.count("closed") == 15
    assert demo_gripper_schedule(fine, "stack", np.arange(61) * 0.2)[0] == "open*5,closed*15,open*10"
    # uneven stamps are read by time, not by index
    st = episode_states(["open", "closed", "closed"], [0.0, 11.0, 12.0], 4)  # episode steps at 0, 4, 8, 12 s
    assert st == ["open", "closed", "closed", "closed"]  # actions 0..3 take 4, 8, 12, 12 s: frames 0, 1, 2, 2
    with pytest.raises(ValueError, match="stamps"):
        episode_states(["open", "closed"], [0.0, 0.4, 0.8], 30)


# The aperture series the sim network gave on two held-out stacking demos (bench/hands.py, task
# stack, seeds 0 and 1; 3-step median applied). True: open 9.0 cm, grasp at step 6 (7.0 cm),
# release at step 25.
STACK_SEED0 = [0.0793, 0.0807, 0.0836, 0.084, 0.0866, 0.084, 0.0743, 0.0743, 0.0743, 0.0742, 0.0742, 0.0696, 0.0691,
               0.0691, 0.0687, 0.069, 0.0687, 0.069, 0.0667, 0.0619, 0.0565, 0.0565, 0.059, 0.059, 0.059, 0.0868,
               0.0868, 0.0876, 0.0871, 0.0871, 0.0848]
STACK_SEED1 = [0.0782, 0.0782, 0.0805, 0.0807, 0.0805, 0.0781, 0.063, 0.0629, 0.0629, 0.063, 0.063, 0.0685, 0.0703,
               0.0703, 0.0643, 0.0643, 0.069, 0.069, 0.0628, 0.0628, 0.0677, 0.0677, 0.0667, 0.0667, 0.0668, 0.0858,
               0.0864, 0.0864, 0.0864, 0.0865, 0.0874]
TRUTH = [(6, "grasp"), (25, "release")]


def test_a_one_frame_misreading_does_not_release():
    # the first frame reads 7.93 cm (hand open, thumb hidden): one threshold crossing per frame
    # starts the hand closed and "releases" it at step 4
    assert grasp_events(STACK_SEED0, 0.079, 0.084, dwell=1)[1] == [(4, "release"), (6, "grasp"), (25, "release")]
    states, events = grasp_events(STACK_SEED0, 0.079, 0.084, dwell=3)
    assert events == TRUTH
    assert states[:6] == ["open"] * 6 and states[6:25] == ["closed"] * 19 and states[25:] == ["open"] * 6
    assert event_step_error(events, TRUTH, 30) == 0.0


def test_the_hand_starts_open_unless_it_clearly_holds_something():
    # an open hand misread at 7.8 cm in its first frames: the middle-of-band start rule starts it
    # closed and the grasp is lost
    assert grasp_events(STACK_SEED1, 0.079, 0.084, dwell=1)[1] == [(25, "release")]
    assert grasp_events(STACK_SEED1, 0.079, 0.084, dwell=3)[1] == [(5, "grasp"), (25, "release")]
    # a hand that holds the block from the first frame starts closed, without an event
    states, events = grasp_events([0.058] * 19 + [0.09] * 12, 0.079, 0.084, dwell=3)
    assert events == [(19, "release")] and states[0] == "closed"


def test_dwell_events_are_dated_at_their_onset_and_live_known_later():
    ap = [0.09] * 4 + [0.06, 0.06, float("nan"), 0.06, 0.09, 0.06] + [0.09] * 3
    h = Hysteresis(0.079, 0.084, dwell=3)
    live = [(t, e) for t, e in enumerate(h.update(a) for a in ap) if e]
    assert live == [(7, "grasp"), (12, "release")]  # the unknown frame (6) neither counts nor breaks the run
    assert grasp_events(ap, 0.079, 0.084, dwell=3)[1] == [(4, "grasp"), (10, "release")]
    with pytest.raises(ValueError, match="dwell"):
        Hysteresis(0.05, 0.06, dwell=0)


# The aperture head on the bench's pour seed 1 (the can held throughout, true 7.2 cm): read in
# frames 0-10, then the can hides the tips (no aperture) to the end.
POUR_SEED1 = [0.0789, 0.0791, 0.0802, 0.0726, 0.0712, 0.0795, 0.0819, 0.0806, 0.0791, 0.0726, 0.0740] + [np.nan] * 10


def test_the_end_of_a_recording_after_its_last_measurement_makes_no_grasp():
    # the old rule held the last reading to the end before the hysteresis: the two last readings
    # below 7.9 cm plus one held value made a dwell of 3 and a spurious grasp at step 9
    a = np.asarray(POUR_SEED1)
    good = np.flatnonzero(np.isfinite(a))
    held = np.interp(np.arange(len(a)), good, a[good])
    from scipy.ndimage import median_filter
    assert grasp_events(median_filter(held, size=3, mode="nearest"), 0.079, 0.084, dwell=3)[1] == [(9, "grasp")]
    m = measured_apertures(a)
    assert np.isnan(m[11:]).all() and np.isfinite(m[:11]).all()
    assert m[10] == pytest.approx(0.0740)  # the median over measured neighbours only (9, 10, end held)
    states, events = demo_states(a, 0.079, 0.084, dwell=3)
    assert events == []  # (its own range, 0.9 cm, is too narrow for the relative band: the absolute one decides)
    # a gap between two measurements is interpolated (bracketed by them); before the first is not
    ap = [np.nan] * 2 + [0.09] * 3 + [np.nan] * 3 + [0.065] * 3 + [np.nan] * 4 + [0.065] * 3
    m = measured_apertures(ap)
    assert np.isnan(m[:2]).all() and m[6] == pytest.approx(0.0775) and m[12] == pytest.approx(0.065)
    assert demo_states(ap, 0.079, 0.084, dwell=3, relative=None)[1] == [(6, "grasp")]  # on the absolute band
    assert demo_states([np.nan] * 5, 0.079, 0.084)[1] == [] and np.isnan(measured_apertures([np.nan] * 5)).all()


# Apertures the shipped network read from a camera away from the default (bench/hands.py's held-out
# stack-simple seed 0 and push-straight-grasped seed 0, views): an open hand 1-1.5 cm short of its 9 cm
HELD_THEN_RELEASED = [5.9, 5.8, 5.8, 5.7, 5.7, 5.8, 5.8, 6.0, 6.0, 5.8, 5.7, 5.5, 5.5, 5.4, 5.4, 5.5, 5.6, 5.6, 5.7, 6.9, 7.1,
                      7.5, 7.5, 7.5, 7.5, 7.5, 7.5, 7.6, 7.8, 7.8, 7.8]  # true: released at 19
OPEN_GRASP_RELEASE = [8.8, 9.0, 9.1, 9.1, 8.8, 8.5, 6.7, 5.8, 5.8, 5.8, 5.8, 5.8, 5.9, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0, 5.9, 5.9,
                      5.9, 5.9, 5.9, 5.9, 5.9, 5.9, 8.0, 8.2, 8.5, 8.8]  # true: grasp at 6, release at 27
PINCHED_PUSH = [2.7, 2.0, 1.8, 1.7, 1.5, 1.5, 1.7, 2.4, 2.6, 2.6, 2.6, 2.8, 2.9, 2.9, 2.9, 3.0, 3.4, 3.5, 3.7, 4.1, 4.1,
                3.4, 3.4, 4.4, 4.4, 2.2, 2.2, 2.5, 2.5, 2.5, 2.6]  # true: pinched throughout, no event


def test_the_relative_band_finds_releases_an_under_reading_network_hides_from_the_absolute_band():
    cm = lambda v: np.asarray(v) / 100  # noqa: E731
    assert demo_states(cm(HELD_THEN_RELEASED), relative=None)[1] == []  # 7.8 cm never crosses 8.4: the release missed
    assert demo_states(cm(HELD_THEN_RELEASED))[1] == [(19, "release")]
    assert demo_states(cm(OPEN_GRASP_RELEASE), relative=None)[1] == [(6, "grasp")]  # 8.8 at the end: never above 8.4 for 3
    assert demo_states(cm(OPEN_GRASP_RELEASE))[1] == [(6, "grasp"), (27, "release")]
    # a pinched push drifts 1.5 -> 4.4 cm: wide enough a range, but no open hand in it: the absolute band, no event
    states, events = demo_states(cm(PINCHED_PUSH))
    assert events == [] and set(states) == {"closed"}
    from common.gripper import RELATIVE_BAND
    assert RELATIVE_BAND.band(cm(PINCHED_PUSH)) == (0.079, 0.084)
    assert RELATIVE_BAND.band([0.05]) == (0.079, 0.084)  # too few readings: the absolute band



def _descent(T: int = 12) -> np.ndarray:
    """(T + 1, 3) a grip point coming down 2.4 cm a step from 15 cm onto a block at 1.5 cm (state 6 on), then held."""
    z = np.maximum(0.15 - 0.024 * np.arange(T + 1), 0.015)
    return np.stack([np.zeros(T + 1), np.zeros(T + 1), z], axis=1)


def test_a_close_waits_until_the_gripper_has_come_down_onto_the_object():
    pos = _descent()  # z: .150 .126 .102 .078 .054 .030 .015 ...: down by the end of action 5
    cmd = np.array([1.0] * 3 + [0.0] * 9)  # read from the hand: closed from action 3, 7.8 cm above the block
    out, moved = wait_for_arrival(cmd, pos)
    assert moved == [(3, 5)]  # action 5 ends at z 0.015; action 4 ends at 0.030, 1.5 cm short
    assert out.tolist() == [1.0] * 5 + [0.0] * 7


def test_a_close_where_the_gripper_is_already_down_is_left_alone_and_a_wait_is_bounded():
    pos = _descent()
    cmd = np.array([1.0] * 7 + [0.0] * 5)
    assert wait_for_arrival(cmd, pos)[1] == []  # at rest on the block from state 6
    early = np.array([1.0] + [0.0] * 11)  # closed 5 actions before it is down: waits ARRIVE_STEPS at most
    out, moved = wait_for_arrival(early, pos, steps=3)
    assert moved == [(1, 3)] and out[:3].tolist() == [1.0, 1.0, 1.0] and out[3:].tolist() == [0.0] * 9
    short = np.array([1.0] * 2 + [0.0] + [1.0] * 9)  # a one-action grasp keeps its one action
    assert wait_for_arrival(short, pos)[0][:3].tolist() == [1.0, 1.0, 0.0]


def test_a_release_waits_for_the_place_and_bad_positions_are_refused():
    T = 10
    z = np.concatenate([np.full(4, 0.08), [0.06, 0.04, 0.035, 0.035, 0.035, 0.035, 0.035]])  # lowered onto the ring
    pos = np.stack([np.zeros(T + 1), np.zeros(T + 1), z], axis=1)
    cmd = np.array([0.0] * 3 + [1.0] * 7)  # opened at action 3, 4.5 cm above where it sets the block down
    out, moved = wait_for_arrival(cmd, pos)
    assert moved == [(3, 4)] and out.tolist() == [0.0] * 4 + [1.0] * 6  # action 4 ends at 0.04: within 1 cm of 0.035
    with pytest.raises(ValueError, match=r"positions must be \(11, 3\)"):
        wait_for_arrival(cmd, pos[:-1])
