"""An RGBDFrame message from image arrays: shared by every producer of frames (the camera's
sources, the simulator)."""

from __future__ import annotations

import time

import numpy as np

from common.messages import CameraCalibration, Header, RawImage, RGBDFrame


def frame_from_arrays(color: np.ndarray, depth_m_or_raw: np.ndarray, K: np.ndarray, *, depth_scale: float, camera: str,
                      pose: np.ndarray | None = None, stamp_ns: int | None = None, D: np.ndarray | None = None) -> RGBDFrame:
    """An RGBDFrame from an RGB uint8 image and depth: uint16 raw units (with ``depth_scale`` m/unit) or float metres."""
    h, w = color.shape[:2]
    if depth_m_or_raw.dtype != np.uint16:
        raw = np.clip(np.nan_to_num(depth_m_or_raw, nan=0.0, posinf=0.0) / depth_scale, 0, 65535).round().astype(np.uint16)
    else:
        raw = depth_m_or_raw
    calib = CameraCalibration.pinhole(K, w, h, pose)
    if D is not None:
        calib.D = np.asarray(D, np.float64)
    return RGBDFrame(header=Header(stamp_ns or time.time_ns(), camera, 0), color=RawImage.of(np.ascontiguousarray(color), "rgb8"),
                     depth=RawImage.of(np.ascontiguousarray(raw), "16UC1"), depth_scale=depth_scale, calibration=calib)
