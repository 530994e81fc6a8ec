import cv2
import numpy as np
import pytest

from services.objects.config import SynthConfig
from services.objects.synth import Crop, Generator, SceneSource


def _sources():
    rng = np.random.default_rng(0)
    bg = rng.integers(90, 140, size=(96, 128, 3)).astype(np.uint8)
    disk = np.hypot(*np.mgrid[-8:9, -8:9]) <= 8
    ring = disk & (np.hypot(*np.mgrid[-8:9, -8:9]) > 4)
    sq = np.ones((12, 14), bool)
    objs = {"disk": Crop(np.full((17, 17, 3), (240, 200, 10), np.uint8), disk, (30.0, 40.0)),
            "ring": Crop(np.full((17, 17, 3), (120, 30, 160), np.uint8), ring, (80.0, 60.0)),
            "box": Crop(np.full((12, 14, 3), (200, 60, 20), np.uint8), sq, (60.0, 20.0))}
    hand = Crop(np.full((30, 20, 3), (230, 180, 150), np.uint8), np.ones((30, 20), bool), (64.0, 10.0))
    return [SceneSource(bg, objs, [hand])], list(objs)


@pytest.mark.unit
@pytest.mark.slow
def test_generator_masks_agree_with_its_boxes():
    sources, names = _sources()
    gen = Generator(sources, names, SynthConfig(p_overlap=0.6), seed=1)
    occluded = overlaps = 0
    for _ in range(200):
        s = gen.sample()
        assert s.rgb.shape == (96, 128, 3) and s.semantic.shape == (96, 128) and s.amodal.shape == (3, 96, 128)
        for k in range(len(names)):
            vis = s.semantic == k + 1
            assert not (vis & ~s.amodal[k]).any()  # the visible part lies inside the amodal mask
            if s.amodal[k].any():
                ys, xs = np.nonzero(s.amodal[k])
                assert s.boxes[k].tolist() == [xs.min(), ys.min(), xs.max(), ys.max()]  # amodal box = its mask's
                occluded += int(vis.sum() < s.amodal[k].sum())
            else:
                assert np.isnan(s.boxes[k]).all() and not vis.any()
        overlaps += int((s.amodal.sum(0) > 1).any())
    assert occluded > 20 and overlaps > 20  # partial occlusion happens: amodal boxes beyond the visible mask


@pytest.mark.unit
def test_pasted_pixels_carry_the_crop_colours():
    sources, names = _sources()
    cfg = SynthConfig(intensity=0.0, distractors=(0, 0), p_occluder=0.0, max_rotation_deg=0.0, scale=(1.0, 1.0))
    gen = Generator(sources, names, cfg, seed=2)
    s = gen.sample()
    for k, n in enumerate(names):
        vis = s.semantic == k + 1
        if vis.sum() > 10:
            colour = sources[0].objects[n].rgb[0, 0].astype(float)
            got = np.median(s.rgb[vis].astype(float), axis=0)
            assert np.abs(got - colour).max() <= 22  # only the brightness jitter of +-20


@pytest.mark.unit
def test_generator_refuses_a_name_without_a_crop():
    sources, names = _sources()
    with pytest.raises(ValueError, match="'mug' has no crop"):
        Generator(sources, names + ["mug"])


@pytest.mark.unit
@pytest.mark.slow
def test_training_windows_cut_the_image_and_its_labels_alike_and_mostly_hold_an_object():
    sources, names = _sources()
    gen = Generator(sources, names, seed=3)
    with_object = 0
    for _ in range(100):
        s = gen.sample()
        w = gen.crop(s, 48)
        assert w.rgb.shape == (48, 48, 3) and w.semantic.shape == (48, 48) and w.amodal.shape == (3, 48, 48)
        # the window is a piece of the sample: find where, and every array agrees with it
        d = cv2.matchTemplate(s.rgb.astype(np.float32), w.rgb.astype(np.float32), cv2.TM_SQDIFF)
        hits = [(y, x) for y, x in zip(*np.unravel_index(np.argsort(d, axis=None)[:5], d.shape)) if np.array_equal(s.semantic[y:y + 48, x:x + 48], w.semantic)
                and np.array_equal(s.amodal[:, y:y + 48, x:x + 48], w.amodal)]
        assert hits
        for k in range(len(names)):
            if w.amodal[k].any():
                ys, xs = np.nonzero(w.amodal[k])
                assert w.boxes[k].tolist() == [xs.min(), ys.min(), xs.max(), ys.max()]
            else:
                assert np.isnan(w.boxes[k]).all()
        with_object += int((w.semantic > 0).any())
    assert with_object > 70  # around an object 70 % of the time, and random windows hit some too
    assert gen.crop(gen.sample(), 500).rgb.shape == (96, 128, 3)  # a window larger than the image: the whole image
