"""The real-hand backend: MediaPipe Hands in its own process and environment, on real photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.hands.mediapipe_backend import BackendError, MediaPipeHands, environment
from tests.conftest import SHARED

REAL = SHARED / "data" / "real" / "hands"
ENV_OK, WHY = environment()
needs_env = pytest.mark.skipif(not ENV_OK, reason=WHY)


def read(path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


@pytest.mark.process
@needs_env
def test_finds_the_hand_in_a_real_photo_where_the_annotators_put_it():
    gt = __import__("json").loads((REAL / "mmpose_testdata/onehand10k/test_onehand10k.json").read_text())
    img_id = next(im["id"] for im in gt["images"] if im["file_name"] == "1402.jpg")
    k = np.asarray(next(a["keypoints"] for a in gt["annotations"] if a["image_id"] == img_id), float).reshape(21, 3)
    with MediaPipeHands() as mp:
        hands = mp.detect(read(REAL / "mmpose_testdata/onehand10k/1402.jpg"))
        assert hands, "MediaPipe found no hand in onehand10k/1402.jpg"
        err = np.linalg.norm(hands[0].uv - k[:, :2], axis=1)[k[:, 2] > 0]
        assert np.median(err) < 15.0  # pixels, against human labels
        # a blank image has no hand: the detection above is not a constant answer
        assert mp.detect(np.full((240, 320, 3), 127, np.uint8)) == []
        with pytest.raises(ValueError, match="shape"):
            mp.detect(np.zeros((10, 10), np.uint8))


@pytest.mark.unit
def test_missing_environment_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("VEG_MEDIAPIPE_PYTHON", str(tmp_path / "nope" / "python"))
    ok, why = environment()
    assert not ok and "make mediapipe-env" in why
    with pytest.raises(BackendError, match="make mediapipe-env"):
        MediaPipeHands()


@pytest.mark.process
@needs_env
def test_the_service_node_lifts_a_real_hand_with_the_mediapipe_backend():
    from common.messages import CameraCalibration, Header, RawImage, RGBDFrame
    from services.hands.config import HandsConfig
    from services.hands.node import HandsNode, MediaPipeBackend

    rgb = read(REAL / "mmpose_testdata/onehand10k/1402.jpg")
    h, w = rgb.shape[:2]
    K = np.array([[500.0, 0, (w - 1) / 2], [0, 500.0, (h - 1) / 2], [0, 0, 1]])
    depth = np.full((h, w), 800, np.uint16)  # a wall 0.8 m in front of the camera
    frame = RGBDFrame(header=Header(0, "front", 7), color=RawImage.of(rgb, "rgb8"), depth=RawImage.of(depth, "16UC1"),
                      calibration=CameraCalibration.pinhole(K, w, h))
    node = HandsNode(HandsConfig(backend="mediapipe"), MediaPipeBackend(static=True))
    try:
        msgs = [node.process(frame) for _ in range(node.config.grasp_dwell)]
    finally:
        node.close()
    msg = msgs[0]
    assert msg.detected and msg.backend == "mediapipe" and msg.header.seq == 7
    assert np.allclose(msg.xyz[:, 2], 0.8, atol=1e-6)  # identity pose: camera frame = table frame
    # the grasp state is unknown until grasp_dwell apertures are in, then known
    assert np.isfinite(msg.aperture) and msg.grasp == ""
    assert msgs[-1].grasp in ("open", "closed")


@pytest.mark.unit
def test_retry_views_map_back_to_the_image():
    from services.hands.mediapipe_worker import RETRY_VIEWS, view_affine

    w, h = 300, 200
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    for zoom, mirror, turn in RETRY_VIEWS:
        A, W, H = view_affine(w, h, zoom, mirror, turn)
        assert W == H == round(zoom * max(w, h))
        v = corners @ A[:, :2].T + A[:, 2]
        assert (v >= 0).all() and (v[:, 0] <= W - 1).all() and (v[:, 1] <= H - 1).all()  # the whole image is in the view
        back = cv2.invertAffineTransform(A)
        assert np.allclose(v @ back[:, :2].T + back[:, 2], corners)
        # mirrored views swap left and right, turned ones put the image's top at the side
        top_left, top_right = v[0], v[1]
        if turn == 0:
            assert (top_left[0] > top_right[0]) == mirror and np.isclose(top_left[1], top_right[1])
        else:
            assert np.isclose(top_left[0], top_right[0])


@pytest.mark.process
@needs_env
def test_a_retry_view_of_a_real_photo_gives_the_annotated_landmarks_back():
    """The geometry the worker's retry uses, on a photo with human labels: the hand found in a
    zoomed-out, mirrored, turned view lands on the labels once mapped back."""
    from services.hands.mediapipe_worker import view_affine

    gt = __import__("json").loads((REAL / "mmpose_testdata/onehand10k/test_onehand10k.json").read_text())
    img_id = next(im["id"] for im in gt["images"] if im["file_name"] == "1402.jpg")
    k = np.asarray(next(a["keypoints"] for a in gt["annotations"] if a["image_id"] == img_id), float).reshape(21, 3)
    rgb = read(REAL / "mmpose_testdata/onehand10k/1402.jpg")
    A, W, H = view_affine(rgb.shape[1], rgb.shape[0], 2.0, True, 90)
    view = cv2.warpAffine(rgb, A, (W, H), borderValue=(0, 0, 0))
    with MediaPipeHands() as mp:
        hands = mp.detect(view, static=True)
    assert hands, "no hand in the retry view of onehand10k/1402.jpg"
    back = cv2.invertAffineTransform(A)
    uv = hands[0].uv @ back[:, :2].T + back[:, 2]
    assert np.median(np.linalg.norm(uv - k[:, :2], axis=1)[k[:, 2] > 0]) < 15.0
    # without mapping back the landmarks are far off: the check above is not vacuous
    assert np.median(np.linalg.norm(hands[0].uv - k[:, :2], axis=1)[k[:, 2] > 0]) > 50.0
