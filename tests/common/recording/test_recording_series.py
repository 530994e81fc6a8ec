"""common/recording/series.py: the files of a series (r.mcap, r.1.mcap, ...), found by name."""

import pytest

from common.recording.series import next_in_series, series

pytestmark = pytest.mark.unit


def test_series_lists_parts_in_numeric_order_and_only_its_own(tmp_path):
    first = tmp_path / "r.mcap"
    assert series(first) == [] and next_in_series(first) == (first, 0)
    for name in ("r.mcap", "r.2.mcap", "r.10.mcap", "r.1.mcap", "rr.1.mcap", "r.x.mcap", "other.1.mcap", "r.1.mcap.tmp"):
        (tmp_path / name).write_bytes(b"")
    assert series(first) == [first, tmp_path / "r.1.mcap", tmp_path / "r.2.mcap", tmp_path / "r.10.mcap"]
    assert next_in_series(first) == (tmp_path / "r.11.mcap", 11)
    assert series(tmp_path / "r.2.mcap") == [tmp_path / "r.2.mcap"]  # a numbered part names just itself
    assert series(tmp_path / "r.3.mcap") == []
    # Parts whose first file is gone still form the series.
    first.unlink()
    assert series(first)[0] == tmp_path / "r.1.mcap" and next_in_series(first)[1] == 11
