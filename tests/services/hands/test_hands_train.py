"""Training the keypoint network on renders of the simulated hand (tiny runs: the bench measures accuracy)."""

from __future__ import annotations

import numpy as np
import pytest

from common.training import TRAINABLE, ModelFileError
from services.hands import train as hands_train
from services.hands.data import KEYPOINTS, generate
from services.hands.net import crop_affine, decode, gaussian_targets
from services.hands.node import SimBackend


@pytest.fixture(scope="module")
def renders():
    return generate(2, 6, seed=1000, tasks=("stack", "pour"))


@pytest.mark.unit
@pytest.mark.slow
def test_renders_carry_labels_that_match_the_pixels(renders):
    assert renders.rgb.shape == (12, 240, 320, 3) and renders.uv.shape == (12, len(KEYPOINTS), 2)
    # where a fingertip is marked visible (the hand in a 5x5 patch), some depth there is near the tip's own
    # (the wrist, inside the palm's edge under the sleeve, can be several cm behind what the camera sees)
    for i in range(len(renders)):
        T = renders.T[i]
        z = (renders.xyz[i] - T[:3, 3]) @ T[:3, 2]
        for k in (KEYPOINTS.index("thumb_tip"), KEYPOINTS.index("index_tip")):
            if not renders.visible[i, k]:
                continue
            u, v = np.round(renders.uv[i, k]).astype(int)
            if 0 <= u < 320 and 0 <= v < 240:
                patch = renders.depth[i][max(v - 2, 0):v + 3, max(u - 2, 0):u + 3]
                assert np.abs(patch - z[k]).min() < 0.03


@pytest.mark.unit
def test_heatmap_decoding_is_sub_cell():
    xy = np.array([[[10.3, 7.6], [3.0, 20.25]]], np.float32)
    heat = gaussian_targets(xy, np.array([[1.0, 0.5]], np.float32), 32, 32, 1.0)[0]
    got, conf = decode(heat)
    assert np.abs(got - xy[0]).max() < 0.15
    assert conf[0] > 0.8 and 0.35 < conf[1] < 0.55
    A = crop_affine(100.0, 50.0, 40.0, 64)  # the crop's centre lands on the crop's centre pixel
    assert np.allclose(A @ [100.0, 50.0, 1.0], [31.5, 31.5])


@pytest.mark.train
def test_a_tiny_training_run_lowers_the_loss_and_saves_a_loadable_model(renders, tmp_path):
    path, model, meta = hands_train.train_model(tmp_path / "hands.pt", steps=40, batch=6, lr=3e-3, data=renders, held_demos=0,
                                                progress=False, scenes=2)
    stats = __import__("common.training", fromlist=["load_model"]).load_model(path).stats
    first, last = stats.first_last(5)
    assert last < 0.85 * first, stats.losses
    assert len(meta["val_cm"]) == len(KEYPOINTS)
    be = SimBackend(path)
    uv, conf, dz, ap = be.detect(renders.rgb[0], renders.depth[0])
    assert uv.shape == (3, 2) and conf.shape == dz.shape == (3,) and np.all((conf >= 0) & (conf <= 1))
    assert 0.0 <= ap <= 0.12
    assert hands_train.ensure_model(path, progress=False) == path  # there: not trained again
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="hands.pt"):
        hands_train.ensure_model(path, progress=False)  # damaged: an error, never silently retrained


@pytest.mark.unit
def test_veg_train_hands_is_registered_and_checks_flags_first(capsys):
    assert "hands" in TRAINABLE
    with pytest.raises(SystemExit) as e:
        hands_train.main(["--seed", "3"])
    assert e.value.code == 2 and "held out" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        hands_train.main(["--steps", "0"])
    assert e.value.code == 2
