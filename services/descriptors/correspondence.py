"""Pixel correspondences between two views of a static scene, from depth and camera poses.

A view is an RGB image, a depth image (metres along the optical axis, **0 = invalid**), the
intrinsics ``K`` (pixel centres at integer coordinates) and the pose ``T`` (4x4, camera to
table frame, OpenCV axes) - what an ``RGBDFrame`` carries. Pixels here are (row, col) index
pairs (training indexes descriptor images with them); the camera model is ``common.pinhole``,
which takes (u, v) = (col, row). For a pixel of view A:

1. deproject with its depth into the table frame: ``X = T_a z K_a^-1 (u, v, 1)``;
2. project into view B: ``(u_b, v_b) = K_b X_b / z_b`` with ``X_b = T_b^-1 X``, rounded to the
   nearest pixel, inside the image;
3. **occlusion check**: B's depth at that pixel must be valid and agree with ``z_b`` within
   ``depth_tolerance`` (+ a fraction of the depth); otherwise something in front hides the
   point in B (or B's depth is missing) and there is no match.

Object masks come from the table plane, not from the simulator: a pixel is on an object when
its deprojected point lies more than ``min_height`` above the table top (z = 0 of the table
frame, known from calibration) inside the workspace box, and farther than ``min_depth`` from
the camera (the gripper's own fingers, which move with the wrist camera). This is background
subtraction against the empty table for a camera that moves: the objects service's
``proposals`` needs an empty frame of the same view, which a moving camera does not have.

Pure numpy; :func:`sample_pairs` draws matches on object pixels and non-matches on objects
and on the background, the training signal of Dense Object Nets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.pinhole import deproject, pixel_grid, project


@dataclass
class View:
    """What correspondence needs of one frame."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 invalid
    K: np.ndarray  # (3, 3)
    T: np.ndarray  # (4, 4) camera -> table
    mask: np.ndarray | None = None  # (H, W) bool object pixels (object_mask)

    @classmethod
    def of(cls, frame, mask_config: "MaskConfig | None" = None) -> "View":
        """From an ``RGBDFrame``; the object mask from the table plane."""
        v = cls(frame.color.data, frame.depth_m(), frame.calibration.K, frame.calibration.pose)
        v.mask = object_mask(v.depth, v.K, v.T, mask_config or MaskConfig())
        return v


@dataclass(frozen=True)
class MaskConfig:
    min_height: float = 0.004  # m above the table top
    min_depth: float = 0.2  # m from the camera: nearer is the gripper itself (its fingertips are ~0.16 m away)
    box_lo: tuple[float, float, float] = (-0.45, -0.5, -0.01)  # workspace box in the table frame
    box_hi: tuple[float, float, float] = (0.45, 0.5, 0.3)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    T = np.asarray(T, float)
    return pts @ T[:3, :3].T + T[:3, 3]


def object_mask(depth: np.ndarray, K: np.ndarray, T: np.ndarray, cfg: MaskConfig = MaskConfig()) -> np.ndarray:
    """(H, W) bool: valid depth, beyond ``min_depth``, above the table top inside the workspace box."""
    P = deproject(pixel_grid(*depth.shape), depth, K, T)
    lo, hi = np.asarray(cfg.box_lo), np.asarray(cfg.box_hi)
    inside = np.all((P >= lo) & (P <= hi), axis=-1)
    return (depth > cfg.min_depth) & np.isfinite(depth) & inside & (P[..., 2] > cfg.min_height)


def warp(pixels: np.ndarray, a: View, b: View, depth_tolerance: float = 0.006, relative_tolerance: float = 0.01
         ) -> tuple[np.ndarray, np.ndarray]:
    """A's pixels (N, 2) (row, col) in view B: (N, 2) integer pixels and (N,) ``ok`` (valid depth in
    A, in front of B, inside B's image, not occluded in B)."""
    pixels = np.asarray(pixels, int).reshape(-1, 2)
    z_a = a.depth[pixels[:, 0], pixels[:, 1]]
    uv, z = project(deproject(pixels[:, ::-1], z_a, a.K, a.T), b.K, b.T)  # (row, col) -> (u, v): A -> table -> B
    ok = (z_a > 0) & np.isfinite(z_a) & (z > 1e-6)
    u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
    h, w = b.depth.shape
    ok &= np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.zeros((len(pixels), 2), int)
    out[ok, 0], out[ok, 1] = v[ok].astype(int), u[ok].astype(int)
    zb = b.depth[out[:, 0], out[:, 1]]
    ok &= (zb > 0) & (np.abs(zb - z) <= depth_tolerance + relative_tolerance * z)
    return out, ok


@dataclass
class Pairs:
    """One training pair's pixels, all (N, 2) (row, col)."""

    match_a: np.ndarray
    match_b: np.ndarray
    nonmatch_a: np.ndarray  # (N * k,) rows: a match pixel of A, repeated
    nonmatch_b_object: np.ndarray  # ... against a pixel of B's objects, away from its true match
    nonmatch_b_background: np.ndarray  # ... against a background pixel of B


def sample_pairs(a: View, b: View, rng: np.random.Generator, n_matches: int = 64, nonmatches_per_match: int = 150,
                 min_nonmatch_px: float = 8.0) -> Pairs | None:
    """Matches on A's object pixels seen in B; per match ``nonmatches_per_match`` non-matches in B,
    half on B's objects (farther than ``min_nonmatch_px`` from the true match), half on the
    background (none with ``nonmatches_per_match`` 0: matches only). ``None`` when the views share no object pixel."""
    cand = np.argwhere(a.mask)
    if len(cand) == 0:
        return None
    pick = cand[rng.choice(len(cand), size=min(len(cand), 4 * n_matches), replace=False)]
    pb, ok = warp(pick, a, b)
    ok &= b.mask[pb[:, 0], pb[:, 1]]
    ma, mb = pick[ok][:n_matches], pb[ok][:n_matches]
    if len(ma) == 0:
        return None
    if nonmatches_per_match == 0:  # matches only (shared non-matches are drawn later, in the training crop)
        none = np.zeros((0, 2), int)
        return Pairs(ma, mb, none, none, none)
    obj_b, bg_b = np.argwhere(b.mask), np.argwhere(~b.mask)
    k_obj = nonmatches_per_match // 2
    k_bg = nonmatches_per_match - k_obj
    na = np.repeat(ma, k_obj, axis=0)
    nb_true = np.repeat(mb, k_obj, axis=0)
    nbo = obj_b[rng.integers(len(obj_b), size=len(na))]
    far = np.linalg.norm((nbo - nb_true).astype(float), axis=1) >= min_nonmatch_px
    na, nbo = na[far], nbo[far]
    nbg = bg_b[rng.integers(len(bg_b), size=len(ma) * k_bg)] if len(bg_b) else np.zeros((0, 2), int)
    na_bg = np.repeat(ma, k_bg, axis=0)[: len(nbg)]
    # one array of A pixels for both kinds of non-match: object ones first, then background ones
    return Pairs(ma, mb, np.concatenate([na, na_bg]), nbo, nbg)
