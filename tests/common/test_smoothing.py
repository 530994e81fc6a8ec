"""The one track smoother: Savitzky-Golay keeps a straight track and its speed, bridges gaps, and says what
happens outside a node's sightings."""

import numpy as np
import pytest

from common.smoothing import savgol_track, window_frames

pytestmark = pytest.mark.unit

STAMPS = np.arange(20) * 0.4


def _line() -> np.ndarray:
    x = np.zeros((20, 2, 3))
    x[:, 0, 0] = 0.02 * STAMPS  # 2 cm/s along x
    x[:, 1] = [0.1, 0.2, 0.0]  # still
    return x


def test_a_straight_track_keeps_its_positions_and_speed():
    pos, vel = savgol_track(_line(), STAMPS, 0.9, 2)
    np.testing.assert_allclose(pos, _line(), atol=1e-12)
    np.testing.assert_allclose(vel[2:-2, 0], [[0.02, 0, 0]] * 16, atol=1e-12)  # the ends are held (mode nearest)
    np.testing.assert_allclose(vel[:, 1], 0.0, atol=1e-12)


def test_gaps_are_bridged_and_the_outside_held_or_unknown():
    x = _line()
    x[:3, 0] = np.nan  # not seen yet
    x[8:10, 0] = np.nan  # a gap
    held, _ = savgol_track(x, STAMPS, 0.9, 2, "hold")
    unknown, _ = savgol_track(x, STAMPS, 0.9, 2, "nan")
    assert np.all(np.isfinite(held[:, 0])) and np.allclose(held[:3, 0], x[3, 0], atol=1e-3)
    assert np.all(np.isnan(unknown[:3, 0])) and np.all(np.isfinite(unknown[3:, 0]))
    np.testing.assert_allclose(unknown[8:10, 0], _line()[8:10, 0], atol=1e-12)  # bridged on the line


def test_a_node_never_seen_stays_unknown_and_bad_input_is_named():
    x = _line()
    x[:, 1] = np.nan
    pos, vel = savgol_track(x, STAMPS, 0.9, 2)
    assert np.all(np.isnan(pos[:, 1])) and np.all(np.isnan(vel[:, 1]))
    with pytest.raises(ValueError, match="track"):
        savgol_track(np.zeros((20, 2)), STAMPS, 0.9, 2)
    with pytest.raises(ValueError, match="stamps"):
        savgol_track(_line(), STAMPS[::-1], 0.9, 2)
    with pytest.raises(ValueError, match="outside"):
        savgol_track(_line(), STAMPS, 0.9, 2, "extrapolate")


def test_the_window_is_odd_above_the_order_and_within_the_track():
    assert window_frames(0.9, 2, 0.4, 30) == 3
    assert window_frames(4.0, 2, 0.4, 30) == 11
    assert window_frames(40.0, 2, 0.4, 8) == 7
