"""common/recording/info.py (``veg info``): counts, rates, gaps and duration of a whole series,
and which of its files was cut off."""

import pytest

from common.recording.info import info
from common.recording.reader import read
from tests.helpers.small_recordings import ACTION, STATE, cut_in_half, two_part_series

pytestmark = pytest.mark.unit


def test_info_takes_every_part(tmp_path):
    first = two_part_series(tmp_path)
    inf = info(first)
    assert inf.messages == 14 and inf.complete and [p.messages for p in inf.parts] == [11, 3]
    chans = {c.key: c for c in inf.channels}
    assert chans[STATE].count == 13 and chans[STATE].gaps == 9 and inf.gaps == 9  # 11..19 missing between the parts
    assert chans[STATE].rate_hz == pytest.approx(12 / (2.0 + 21e-9 - 0.0), rel=1e-6)
    assert inf.duration_s == pytest.approx(2.0 + 21e-9, abs=1e-9)
    assert chans[ACTION].rate_hz == 0.0  # one message: no rate
    with pytest.raises(FileNotFoundError):
        info(tmp_path / "none.mcap")


def test_info_of_a_cut_off_file_says_so_and_counts_what_is_readable(tmp_path):
    _, cut = cut_in_half(tmp_path)
    inf = info(cut)
    assert not inf.complete and inf.messages == len(list(read(cut))) and inf.gaps == 0
