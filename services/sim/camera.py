"""Pinhole RGB-D cameras in the table frame, rendered with pybullet.

Conventions (those of ``common.pinhole``, which projects and deprojects with them): intrinsics
``K`` (3x3) map camera coordinates to pixels (u, v) = (column, row) with pixel centres at
integer coordinates; extrinsics ``T_table_camera`` (4x4) is the camera's pose in the table
frame in the OpenCV convention (x right, y down, z forward). Depth is the
z coordinate in the camera frame (metres, float32), linearised from the z-buffer;
**0 where nothing was hit** within [near, far] (no return, as a real RGB-D camera reports
it), never the far plane.

The principal point is the one each renderer really rasterises with (measured by
deprojecting the rendered table against z = 0, see tests/services/sim/test_sim_camera.py):

* TinyRenderer (pybullet's CPU default): cx = W/2, cy = H/2 - 1;
* EGL / OpenGL: cx = (W-1)/2, cy = (H-1)/2 (the OpenGL pixel-centre convention).

Both share f = (H/2) / tan(fov/2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from services.sim.quiet import import_pybullet

from services.sim.config import CameraPose, Lighting

p = import_pybullet()

# OpenCV camera axes -> OpenGL camera axes (y and z flip).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Frame:
    """One rendered view."""

    camera: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres along the optical axis
    K: np.ndarray  # (3, 3) float64
    T_table_camera: np.ndarray  # (4, 4) float64
    segmentation: np.ndarray | None = None  # (H, W) int32 body ids (-1: none)


RENDERERS = ("tiny", "egl")


def intrinsics(width: int, height: int, fov_deg: float, renderer: str = "tiny") -> np.ndarray:
    """K of a symmetric frustum with vertical field of view ``fov_deg``, as ``renderer``
    ("tiny" or "egl") rasterises it (see the module docstring)."""
    f = (height / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    if renderer == "tiny":
        cx, cy = width / 2.0, height / 2.0 - 1.0
    elif renderer == "egl":
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    else:
        raise ValueError(f"unknown renderer {renderer!r}; known: {', '.join(RENDERERS)}")
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_table_camera (OpenCV axes) of a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=float)
    if abs(float(z @ up)) > 0.999:  # looking straight along up: pick another up vector
        up = np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def view_matrix(T_table_camera: np.ndarray) -> list[float]:
    """pybullet's (column-major) view matrix for a camera pose in OpenCV axes."""
    V = _CV_TO_GL @ np.linalg.inv(T_table_camera)
    return V.T.reshape(-1).tolist()


def projection_matrix(width: int, height: int, fov_deg: float, near: float, far: float) -> list[float]:
    return list(p.computeProjectionMatrixFOV(fov_deg, width / height, near, far))


# The z-buffer value of a pixel where nothing was drawn: 1.0 with EGL, the largest float32
# below 1 with TinyRenderer. (A surface there would lie within ~10 um of the far plane.)
EMPTY_ZBUF = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


def linearize_depth(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL z-buffer in [0, 1] -> metric depth along the optical axis (float32); 0 where the
    buffer holds the far plane (nothing rendered there: invalid depth)."""
    zbuf = np.asarray(zbuf, dtype=np.float64)
    depth = far * near / (far - (far - near) * zbuf)
    depth[zbuf >= EMPTY_ZBUF] = 0.0
    return depth.astype(np.float32)


@dataclass(frozen=True)
class CameraSpec:
    """A camera with a fixed or per-frame pose."""

    name: str
    fov_deg: float
    near: float
    far: float
    T_table_camera: np.ndarray  # fixed pose, or the latest pose for wrist cameras

    @classmethod
    def from_pose(cls, name: str, pose: CameraPose) -> "CameraSpec":
        return cls(name, pose.fov_deg, pose.near, pose.far, look_at(pose.eye, pose.target))


def render(bc, spec: CameraSpec, width: int, height: int, lighting: Lighting, renderer: int,
           segmentation: bool = False) -> Frame:
    """Render ``spec`` with the client ``bc`` (TinyRenderer or hardware OpenGL)."""
    view = view_matrix(spec.T_table_camera)
    proj = projection_matrix(width, height, spec.fov_deg, spec.near, spec.far)
    flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = bc.getCameraImage(
        width, height, view, proj,
        lightDirection=list(lighting.direction), lightColor=list(lighting.color),
        lightAmbientCoeff=lighting.ambient, lightDiffuseCoeff=lighting.diffuse,
        lightSpecularCoeff=lighting.specular, shadow=int(lighting.shadows),
        renderer=renderer, flags=flags)
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
    depth = linearize_depth(np.asarray(zbuf).reshape(height, width), spec.near, spec.far)
    seg_img = None
    if segmentation:
        seg_img = np.asarray(seg, dtype=np.int32).reshape(height, width)
        seg_img = np.where(seg_img >= 0, seg_img & ((1 << 24) - 1), -1).astype(np.int32)
    K = intrinsics(width, height, spec.fov_deg, "tiny" if renderer == p.ER_TINY_RENDERER else "egl")
    return Frame(spec.name, np.ascontiguousarray(rgba[..., :3]), depth, K,
                 spec.T_table_camera.copy(), seg_img)
