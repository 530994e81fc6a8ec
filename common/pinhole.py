"""The one pinhole camera model of the project: table-frame points to pixels and back.

Conventions (every function here, and every caller):

* **pixels** are ``(u, v)`` = (column, row): u grows to the right, v downwards, and a pixel's
  centre is at integer coordinates (pixel ``(u, v)`` is ``image[v, u]``). Arrays that hold
  (row, col) index pairs (``np.argwhere``) are turned into ``(u, v)`` at the call site
  (``rc[:, ::-1]``).
* **camera frame**: OpenCV axes, x right, y down, z forward along the optical axis.
* **depth** ``z``: metres along the optical axis (the camera-frame z, not the ray length);
  0, negative or non-finite is invalid (no return), as the RGB-D frames carry it.
* **K**: the 3x3 intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (``CameraCalibration.K``).
* **T_table_camera**: the camera's pose in the table frame, the 4x4 transform from camera to
  table coordinates (``CameraCalibration.pose``, ``services.sim`` frames' ``T_table_camera``).
  Given as None, points are in the camera frame.

Argument order: points or pixels first, then depth, then ``K``, then ``T_table_camera``.
Everything is vectorised over leading dimensions (an (H, W, 2) pixel grid deprojects to
(H, W, 3) points). A wrong shape raises ``ValueError`` naming the argument.
"""

from __future__ import annotations

import numpy as np


def _intrinsics(K) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got shape {K.shape}")
    if not np.allclose(K[2], (0.0, 0.0, 1.0)) or K[1, 0] != 0.0 or K[0, 0] == 0.0 or K[1, 1] == 0.0:
        raise ValueError(f"K must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    return K


def _pose(T) -> np.ndarray | None:
    if T is None:
        return None
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f"T_table_camera must be 4x4, got shape {T.shape}")
    return T


def _last(name: str, a, n: int) -> np.ndarray:
    a = np.asarray(a, float)
    if a.ndim == 0 or a.shape[-1] != n:
        raise ValueError(f"{name} must be (..., {n}), got shape {a.shape}")
    return a


def pixel_grid(height: int, width: int) -> np.ndarray:
    """(height, width, 2) float pixels ``(u, v)`` of every pixel of an image: ``grid[v, u] == (u, v)``."""
    v, u = np.mgrid[0:height, 0:width].astype(float)
    return np.stack([u, v], axis=-1)


def project(points, K, T_table_camera=None) -> tuple[np.ndarray, np.ndarray]:
    """Points (..., 3) (table frame; camera frame when ``T_table_camera`` is None) -> pixels
    ``(u, v)`` (..., 2) and their depths z (...,) along the optical axis.

    A point at or behind the camera (z <= 0) gets z <= 0 and pixels that mean nothing (inf or
    NaN at z = 0): callers keep ``z > 0``."""
    P = _last("points", points, 3)
    K, T = _intrinsics(K), _pose(T_table_camera)
    if T is not None:  # table -> camera: R^T (p - t)
        P = (P - T[:3, 3]) @ T[:3, :3]
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * x / z + K[0, 1] * y / z + K[0, 2]
        v = K[1, 1] * y / z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def deproject(pixels, depth, K, T_table_camera=None) -> np.ndarray:
    """Pixels ``(u, v)`` (..., 2) at depths (...,) along the optical axis -> points (..., 3), in
    the table frame with ``T_table_camera``, else in the camera frame. NaN depth gives NaN points."""
    uv = _last("pixels", pixels, 2)
    z = np.asarray(depth, float)
    if z.shape != uv.shape[:-1]:
        raise ValueError(f"depth must be one per pixel, shape {uv.shape[:-1]}, got shape {z.shape}")
    K, T = _intrinsics(K), _pose(T_table_camera)
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    P = np.stack([x * z, y * z, z], axis=-1)
    if T is not None:
        P = P @ T[:3, :3].T + T[:3, 3]
    return P


def lift(pixels, depth_image, K, T_table_camera=None) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(u, v)`` (..., 2) with a depth image (H, W) -> points (..., 3) and valid (...,).

    The depth is read at each pixel's nearest pixel centre and the point is put on the ray
    through the pixel itself (integer pixels: exactly that pixel's point). Valid: inside the
    image with valid depth (> 0, finite); invalid pixels' points are NaN."""
    uv = _last("pixels", pixels, 2)
    d = np.asarray(depth_image)
    if d.ndim != 2:
        raise ValueError(f"depth_image must be (H, W), got shape {d.shape}")
    h, w = d.shape
    with np.errstate(invalid="ignore"):
        iu, iv = np.rint(uv[..., 0]), np.rint(uv[..., 1])
        inside = np.isfinite(iu) & np.isfinite(iv) & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    z = np.where(inside, d[np.where(inside, iv, 0).astype(int), np.where(inside, iu, 0).astype(int)], np.nan)
    z = z.astype(float)
    with np.errstate(invalid="ignore"):
        ok = inside & np.isfinite(z) & (z > 0)
    return deproject(uv, np.where(ok, z, np.nan), K, T_table_camera), ok
