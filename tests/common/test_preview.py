"""Contact sheets for eyeballing runs (common/preview.py)."""

import numpy as np
import pytest


@pytest.mark.unit
def test_beside_sheet_rows_share_their_steps_and_each_tile_is_labelled(tmp_path):
    import cv2

    from common.preview import beside_sheet

    demo = [np.full((60, 80, 3), 200, np.uint8) for _ in range(31)]
    robot = [np.full((120, 160, 3), 100, np.uint8) for _ in range(20)]  # other size, shorter: scaled, its last frame repeated
    png = beside_sheet([("demonstration", demo), ("robot", robot), ("empty", [])], tmp_path / "s.png", n=4)
    img = cv2.imread(str(png))
    assert img.shape == (2 * 60, 4 * 80, 3)  # two rows (the empty one left out), four steps, the first row's tile size
    assert (img[59, :, 0] == 200).all() and (img[119, :, 0] == 100).all()  # below the label band: the frames
    band = img[:24, :80, 0]
    assert (band == 70).mean() > 0.7 and (band > 200).any()  # the darkened band (0.35 x 200), and white label text on it
    with pytest.raises(ValueError, match="at least one row"):
        beside_sheet([("x", [])], tmp_path / "t.png")
