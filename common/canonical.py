"""Pose-canonical views: an image turned about its centre so that the table's +x axis points right.

Descriptor networks are not invariant to a camera's roll about its optical axis, and a wrist
camera rolls freely; a frame carries its intrinsics K and its pose in the table frame, so the
roll can be taken out before the network sees the image. :func:`turn_for` measures the image
direction of the table's +x axis at the image centre (where the centre ray meets the table, or
one metre along it when it does not), and gives the 2x3 affine that turns the image about its
centre by that angle, onto a canvas just big enough to keep every pixel. The same transform
applies to training and inference, and pixels map both ways (:meth:`Turn.pixels`,
:meth:`Turn.back`), so a descriptor looked up at a frame's pixel is read where that pixel
landed on the canvas.

Pixels are (u, v) = (column, row) floats, as in ``common.pinhole``. Pure numpy and OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.pinhole import project


@dataclass(frozen=True)
class Turn:
    """The turn of one frame: ``A`` (2x3) maps frame pixels (u, v) to canvas pixels, ``size`` is
    the canvas (width, height), ``angle`` the turn in radians (counter-clockwise on screen)."""

    A: np.ndarray
    size: tuple[int, int]
    angle: float

    def pixels(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) frame pixels -> canvas pixels."""
        uv = np.asarray(uv, float)
        return uv @ self.A[:, :2].T + self.A[:, 2]

    def back(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) canvas pixels -> frame pixels."""
        uv = np.asarray(uv, float)
        R = self.A[:, :2]
        return (uv - self.A[:, 2]) @ np.linalg.inv(R).T

    def camera(self, K: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K', T') of the canvas as a pinhole camera: the frame's camera rolled about its optical
        axis. Exact for square pixels (fx = fy, no skew), which the turn needs (within 1 %)."""
        K, T = np.asarray(K, float), np.asarray(T, float)
        if abs(K[0, 0] - K[1, 1]) > 0.01 * K[0, 0] or abs(K[0, 1]) > 1e-9:
            raise ValueError(f"a canonical turn needs square pixels (fx = fy, no skew), got K {K.tolist()}")
        R2 = self.A[:, :2]
        f = (K[0, 0] + K[1, 1]) / 2.0
        c = R2 @ K[:2, 2] + self.A[:, 2]
        K2 = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
        Rz = np.eye(4)
        Rz[:2, :2] = R2.T  # camera' = Rz_roll camera: T' = T Rz^-1
        return K2, T @ Rz

    def image(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """The frame's image (H, W[, C], at most 4 channels) on the canvas; outside it 0."""
        import cv2

        flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        src = img.astype(np.uint8) if img.dtype == bool else img
        out = cv2.warpAffine(src, self.A, self.size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.astype(bool) if img.dtype == bool else out



def table_x_angle(K: np.ndarray, T: np.ndarray, shape: tuple[int, int]) -> float:
    """The image angle (radians, atan2(dv, du), v down) of the table's +x axis at the image centre."""
    K, T = np.asarray(K, float), np.asarray(T, float)
    h, w = shape
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
    ray = T[:3, :3] @ (np.linalg.inv(K) @ centre)
    origin = T[:3, 3]
    s = -origin[2] / ray[2] if ray[2] < -1e-6 else 1.0 / np.linalg.norm(ray)
    p = origin + s * ray
    uv, z = project(np.stack([p, p + np.array([0.01, 0.0, 0.0])]), K, T)
    if not (np.all(z > 0) and np.all(np.isfinite(uv))):
        return 0.0
    d = uv[1] - uv[0]
    if np.hypot(*d) < 1e-9:  # the axis points along the ray: any roll is as good
        return 0.0
    return float(math.atan2(d[1], d[0]))


def turn_for(K: np.ndarray, T: np.ndarray, shape: tuple[int, int]) -> Turn:
    """The turn that makes the table's +x axis point right (+u) in the image of this frame."""
    a = table_x_angle(K, T, shape)
    return turn_by(a, shape)


def turn_by(angle: float, shape: tuple[int, int]) -> Turn:
    """Turn an (H, W) image by ``angle`` (radians; the direction at ``angle`` ends up pointing right)."""
    h, w = shape
    c, s = math.cos(angle), math.sin(angle)
    # a direction (cos a, sin a) (v down) must become (1, 0): multiply by the rotation by -a
    R = np.array([[c, s], [-s, c]])
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    turned = (corners - centre) @ R.T
    lo, hi = turned.min(0), turned.max(0)
    size = (int(math.ceil(hi[0] - lo[0] + 1 - 1e-6)), int(math.ceil(hi[1] - lo[1] + 1 - 1e-6)))
    # canvas centre at the middle of the canvas
    t = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0]) - R @ centre
    return Turn(np.hstack([R, t[:, None]]), size, float(angle))
