"""Procedural surface textures for the task objects, and the UV-mapped meshes that carry them.

The plain primitives are single-coloured and the octagon is 8-fold symmetric, so no point
descriptor could tell their points apart; real blocks and cans carry print. Here:

* **blocks** (octagon, square): a prism mesh whose faces each map to their own cell of a
  texture atlas: the block's colour with a wood-like grain, and on every face a different
  printed glyph (a digit or letter, bars, a dot) so that the faces differ;
* **cans** (can, tall can): a smooth cylinder mesh (outer wall, rim, inner wall, bottom); the
  outer wall wraps a printed label (brand text, stripes, a logo disc) once around, with a
  **seam**, a narrow vertical strip where the label's ends overlap.

Textures are generated with OpenCV from a fixed seed per object kind, so the same object
looks the same in the demonstrator's and in the robot's workspace, and are written once per
process to a cache folder (``pybullet.loadTexture`` reads files). Pure numpy/OpenCV except
:func:`texture_id`, which loads into a pybullet client (textures die with ``resetSimulation``).
"""

from __future__ import annotations

import math
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

CELL = 128  # pixels per atlas cell
ATLAS = 4  # the block atlas is ATLAS x ATLAS cells
GLYPHS = ("1", "2", "3", "4", "5", "6", "7", "8", "A", "K", "R", "Z", "E", "P", "X", "H")


def _rgb255(color) -> np.ndarray:
    return np.asarray(color[:3], float) * 255.0


def grain(shape: tuple[int, int], color, rng: np.random.Generator, strength: float = 0.18) -> np.ndarray:
    """(H, W, 3) uint8: ``color`` with a wood-like grain (warped sinusoidal rings plus noise)."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    noise = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), 6) * 25.0
    rings = np.sin((yy * 0.09 + noise * 0.15 + 0.02 * xx) * 1.3)
    fine = cv2.GaussianBlur(rng.normal(size=(h, w)).astype(np.float32), (0, 0), 1.0)
    shade = 1.0 + strength * (0.7 * rings + 0.6 * fine)
    img = _rgb255(color)[None, None, :] * shade[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _dark(color, f: float = 0.35) -> tuple[int, int, int]:
    c = _rgb255(color) * f
    return tuple(int(v) for v in c)


def _light(color, f: float = 0.55) -> tuple[int, int, int]:
    c = _rgb255(color)
    return tuple(int(v) for v in c + (255 - c) * f)


def block_atlas(color, seed: int) -> np.ndarray:
    """(ATLAS*CELL, ATLAS*CELL, 3) RGB uint8: one printed cell per face."""
    rng = np.random.default_rng(seed)
    img = grain((ATLAS * CELL, ATLAS * CELL), color, rng)
    for k, glyph in enumerate(GLYPHS):
        r, c = divmod(k, ATLAS)
        x0, y0 = c * CELL, r * CELL
        cell = img[y0:y0 + CELL, x0:x0 + CELL]
        cv2.rectangle(cell, (3, 3), (CELL - 4, CELL - 4), _dark(color, 0.55), 3)
        cv2.putText(cell, glyph, (30, 96), cv2.FONT_HERSHEY_SIMPLEX, 2.8, _dark(color, 0.25), 9, cv2.LINE_AA)
        # a few asymmetric marks: a bar and a dot at per-face places
        bx = int(rng.integers(10, CELL - 50))
        cv2.rectangle(cell, (bx, 106), (bx + 40, 116), _light(color, 0.6), -1)
        cv2.circle(cell, (int(rng.integers(14, CELL - 14)), int(rng.integers(12, 30))), 7, (20, 20, 20), -1)
    return img


LABELS = {"can": ("VEG COLA", "classic"), "tall_can": ("TALL FIZZ", "lime")}


def can_label(color, kind: str, seed: int) -> np.ndarray:
    """(512, 1024, 3) RGB uint8. Top 3/4 (v in [0.25, 1]): the outer wall's label, u going once
    around; the bottom quarter: plain metal for rim, inner wall and bottom."""
    rng = np.random.default_rng(seed)
    h, w = 512, 1024
    img = np.empty((h, w, 3), np.uint8)
    metal = np.array([175, 178, 185], float)
    lab_h = 384
    # label: the can's colour, darker and lighter bands, text, logo discs
    label = np.tile(_rgb255(color)[None, None, :], (lab_h, w, 1))
    label *= (1.0 + 0.05 * cv2.GaussianBlur(rng.normal(size=(lab_h, w)).astype(np.float32), (0, 0), 2))[..., None]
    label = np.clip(label, 0, 255).astype(np.uint8)
    cv2.rectangle(label, (0, 0), (w, 36), (200, 200, 205), -1)  # top rim band (metal)
    cv2.rectangle(label, (0, lab_h - 30), (w, lab_h), (200, 200, 205), -1)  # bottom rim band
    cv2.rectangle(label, (0, 60), (w, 74), (245, 245, 240), -1)  # white stripe
    # a wave across the label
    xs = np.arange(w)
    ys = (250 + 28 * np.sin(xs / w * 2 * math.pi * 2 + 0.7)).astype(np.int32)
    cv2.polylines(label, [np.stack([xs, ys], 1)], False, (245, 245, 240), 12, cv2.LINE_AA)
    text, sub = LABELS.get(kind, (kind.upper(), ""))
    cv2.putText(label, text, (60, 175), cv2.FONT_HERSHEY_DUPLEX, 3.0, (250, 250, 245), 8, cv2.LINE_AA)
    cv2.putText(label, sub, (120, 330), cv2.FONT_HERSHEY_SIMPLEX, 1.6, _dark(color, 0.3), 4, cv2.LINE_AA)
    cx = 760
    cv2.circle(label, (cx, 180), 70, (250, 250, 245), -1)
    cv2.circle(label, (cx, 180), 52, _dark(color, 0.4), -1)
    cv2.putText(label, "V", (cx - 28, 205), cv2.FONT_HERSHEY_DUPLEX, 2.2, (250, 250, 245), 5, cv2.LINE_AA)
    for k in range(6):  # nutrition-like lines near the seam
        cv2.line(label, (915, 110 + 28 * k), (1000, 110 + 28 * k), (30, 30, 30), 4)
    # the seam: where the label's ends overlap, a darker strip with an edge line
    label[:, :14] = (label[:, :14] * 0.55).astype(np.uint8)
    label[:, 14:17] = 30
    img[:lab_h] = label  # image row 0 is v = 1, the top of the wall
    img[lab_h:] = np.clip(metal + 10 * rng.normal(size=(h - lab_h, w, 1)), 0, 255).astype(np.uint8)
    return img


# --------------------------------------------------------------------------- UV-mapped meshes

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # vertices, indices, normals, uvs


def _cell_uv(k: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Atlas cell ``k``'s UVs for local coordinates s, t in [0, 1] (t = 0 at the cell's bottom)."""
    r, c = divmod(k, ATLAS)
    m = 0.06  # stay off the cell's border
    u = (c + m + (1 - 2 * m) * s) / ATLAS
    v = 1.0 - (r + m + (1 - 2 * m) * (1 - t)) / ATLAS
    return np.stack([u, v], axis=-1)


def prism_mesh_uv(n: int, radius: float, height: float) -> Mesh:
    """A flat-shaded n-gonal prism (bottom at z = 0, as ``objects.prism_mesh``) with atlas UVs:
    side i -> cell i, top -> cell n, bottom -> cell n + 1."""
    ang = (np.arange(n) + 0.5) * (2 * math.pi / n)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    verts, normals, uvs, idx = [], [], [], []

    def face(pts, nrm, uv):
        base = len(verts)
        verts.extend(pts)
        normals.extend([nrm] * len(pts))
        uvs.extend(uv)
        for k in range(1, len(pts) - 1):
            idx.extend([base, base + k, base + k + 1])

    st = (ring / radius + 1) / 2
    face([np.array([x, y, height]) for x, y in ring], np.array([0.0, 0, 1]), _cell_uv(n, st[:, 0], st[:, 1]))
    rb = ring[::-1]
    stb = st[::-1]
    face([np.array([x, y, 0.0]) for x, y in rb], np.array([0.0, 0, -1]), _cell_uv(n + 1, 1 - stb[:, 0], stb[:, 1]))
    for i in range(n):
        j = (i + 1) % n
        mid = 0.5 * (ang[i] + ang[j] + (2 * math.pi if j == 0 else 0.0))
        pts = [np.array([*ring[i], 0.0]), np.array([*ring[j], 0.0]), np.array([*ring[j], height]), np.array([*ring[i], height])]
        face(pts, np.array([math.cos(mid), math.sin(mid), 0.0]),
             _cell_uv(i, np.array([0.0, 1, 1, 0]), np.array([0.0, 0, 1, 1])))
    return np.asarray(verts), np.asarray(idx, np.int32), np.asarray(normals), np.asarray(uvs)


def can_mesh_uv(radius: float, height: float, wall: float, bottom: float, segments: int = 40) -> Mesh:
    """An open-top cylinder cup (bottom at z = 0): outer wall with the label's UVs (u once around,
    v in [0.25, 1] bottom to top), rim, inner wall, inner and outer bottom on the metal strip."""
    verts, normals, uvs, idx = [], [], [], []
    a = np.linspace(0, 2 * math.pi, segments + 1)  # the last column repeats the first: the seam
    r_in = radius - wall

    def strip(r0, z0, r1, z1, nrm_fn, v0, v1, flip=False):
        base = len(verts)
        for k, ak in enumerate(a):
            c, s = math.cos(ak), math.sin(ak)
            for r, z, v in ((r0, z0, v0), (r1, z1, v1)):
                verts.append([r * c, r * s, z])
                normals.append(nrm_fn(c, s))
                uvs.append([k / segments, v])
        for k in range(segments):
            i0, i1, i2, i3 = base + 2 * k, base + 2 * k + 1, base + 2 * k + 2, base + 2 * k + 3
            tri = [i0, i2, i3, i0, i3, i1]
            idx.extend(tri[::-1] if flip else tri)

    outward = lambda c, s: [c, s, 0.0]  # noqa: E731
    inward = lambda c, s: [-c, -s, 0.0]  # noqa: E731
    up = lambda c, s: [0.0, 0.0, 1.0]  # noqa: E731
    down = lambda c, s: [0.0, 0.0, -1.0]  # noqa: E731
    strip(radius, 0.0, radius, height, outward, 0.25, 1.0)  # label
    strip(radius, height, r_in, height, up, 0.2, 0.15)  # rim
    strip(r_in, height, r_in, bottom, inward, 0.12, 0.06)  # inner wall (metal)
    strip(r_in, bottom, 0.0, bottom, up, 0.05, 0.02)  # inner bottom
    strip(radius, 0.0, 0.0, 0.0, down, 0.05, 0.02, flip=True)  # outer bottom
    return np.asarray(verts, float), np.asarray(idx, np.int32), np.asarray(normals, float), np.asarray(uvs, float)


# --------------------------------------------------------------------------- files and pybullet


def _cache_dir() -> Path:
    d = Path(os.environ.get("VEG_TEXTURE_DIR") or Path(tempfile.gettempdir()) / f"veg-textures-{os.getuid()}")
    d.mkdir(parents=True, exist_ok=True)
    return d


SEEDS = {"octagon": 11, "square": 12, "can": 21, "tall_can": 22}


@lru_cache(maxsize=None)
def texture_file(kind: str, color: tuple[float, ...]) -> str:
    """The PNG of object ``kind`` (octagon, square, can, tall_can) in ``color``, written once."""
    seed = SEEDS[kind]
    img = block_atlas(color, seed) if kind in ("octagon", "square") else can_label(color, kind, seed)
    name = f"{kind}-{'-'.join(f'{c:.3f}' for c in color)}-v1.png"
    path = _cache_dir() / name
    if not path.exists():
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.png")
        cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        tmp.replace(path)
    return str(path)


def texture_id(bc, kind: str, color) -> int:
    """Load object ``kind``'s texture into the client ``bc`` (textures die with ``resetSimulation``,
    so every build loads its own: about a millisecond)."""
    tex = bc.loadTexture(texture_file(kind, tuple(float(c) for c in color)))
    if tex < 0:
        raise RuntimeError(f"pybullet could not load the {kind} texture")
    return tex
