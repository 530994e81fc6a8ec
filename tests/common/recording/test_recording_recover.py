"""common/recording/recover.py (``veg recover``): a cut-off file rewritten as a complete one."""

import pytest

from common.recording.info import info
from common.recording.reader import cut_off, read
from common.recording.recover import recover
from tests.helpers.small_recordings import cut_in_half

pytestmark = pytest.mark.unit


def test_a_cut_off_file_recovers_up_to_its_last_complete_chunk(tmp_path):
    full, cut = cut_in_half(tmp_path)
    readable = [r.payload for r in read(cut)]
    assert 0 < len(readable) < 200
    got = recover(cut, tmp_path / "fixed.mcap")
    assert got.messages == len(readable) and got.channels == 1 and got.stopped
    assert not cut_off(tmp_path / "fixed.mcap")
    assert [r.payload for r in read(tmp_path / "fixed.mcap")] == readable
    assert info(tmp_path / "fixed.mcap").metadata["veg.recovered"]["messages"] == str(len(readable))
    # A complete file is copied as it was, saying so.
    again = recover(full, tmp_path / "copy.mcap")
    assert (again.messages, again.stopped) == (200, "")
    with pytest.raises(FileExistsError, match="choose a new name"):
        recover(full, tmp_path / "copy.mcap")
