"""common/recording/reader.py: messages of a file, of a whole series, and of a file cut off
mid-write (read up to its last complete chunk)."""

import logging

import pytest

from common.recording.reader import channels, cut_off, read, read_series
from tests.helpers.small_recordings import STATE, cut_in_half, state_t, two_part_series

pytestmark = pytest.mark.unit


def test_read_series_takes_every_part_and_a_missing_recording_is_named(tmp_path):
    first = two_part_series(tmp_path)
    assert [state_t(r.payload) for r in read_series(first, topics=[STATE])] == [*range(11), 20, 21]
    with pytest.raises(FileNotFoundError, match="no such recording"):
        next(read(tmp_path / "none.mcap"))
    with pytest.raises(FileNotFoundError):
        list(read_series(tmp_path / "none.mcap"))


def test_a_cut_off_file_reads_to_its_last_complete_chunk(tmp_path, caplog):
    full, cut = cut_in_half(tmp_path)
    assert cut_off(cut) and not cut_off(full)
    with caplog.at_level(logging.WARNING, logger="veg.record"):
        seqs = [state_t(r.payload) for r in read(cut)]
    assert 0 < len(seqs) < 200 and seqs == list(range(len(seqs)))
    assert "ends early after" in caplog.text and "cut off while recording?" in caplog.text
    assert channels(cut) == [(STATE, "veg.RobotState")]  # from the messages: there is no summary
