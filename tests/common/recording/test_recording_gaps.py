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
