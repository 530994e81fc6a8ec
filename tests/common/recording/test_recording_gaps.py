"""common/recording/gaps.py: missing sequence numbers per key."""

import pytest

from common.recording.gaps import GapCounter

pytestmark = pytest.mark.unit


def test_gap_counter_counts_jumps_per_key_and_starts_afresh_when_seq_goes_back():
    g = GapCounter()
    assert [g.see("a", s) for s in (0, 1, 2, 7, 8)] == [0, 0, 0, 4, 0]
    assert [g.see("b", s) for s in (10, 12)] == [0, 1]  # a key's first seq misses nothing
    assert g.see("a", 0) == 0 and g.see("a", 2) == 1  # a restarted publisher, then a gap after it
    assert g.see("a", 2) == 0 and g.see("a", None) == 0  # a repeat, a payload without seq
    assert g.by_key == {"a": 5, "b": 1} and g.total == 6


def test_a_missing_seq_that_arrives_late_is_taken_off_the_count():
    """Seen: a recorder paused while a publisher with a long history streamed recorded every frame,
    the missed ones recovered after newer ones, and still said 30 were missing."""
    g = GapCounter(from_start=True)
    assert [g.see("k", s) for s in (0, 1, 5, 2, 3, 6, 4)] == [0, 0, 3, 0, 0, 0, 0]
    assert g.by_key == {"k": 0} and g.total == 0
    assert [g.see("k", s) for s in (9, 0, 1)] == [2, 0, 0]  # 7 and 8 lost for good, then the publisher restarts
    assert g.total == 2
