"""Procedural surface textures for the task objects, and the UV-mapped meshes that carry them.

The plain primitives are single-coloured and the octagon is 8-fold symmetric, so no point
descriptor could tell their points apart; real blocks and cans carry print. Here:

* **blocks** (octagon, square): a prism mesh whose faces each map to their own cell of a
  texture atlas: the block's colour with a wood-like grain, and on every face a different
  printed glyph (a digit or letter, a corner triangle, a bar, a dot) so that the faces differ;
* **cans** (can, tall can): a smooth cylinder mesh (outer wall, rim, inner wall, bottom); the
  outer wall wraps a printed label (brand text, stripes, a logo disc) once around, with a
  **seam**, a narrow vertical strip where the label's ends overlap;
* **the ring**: an octagonal annulus mesh; its top (and bottom) face printed like a painted
  wooden quoit (grain, a digit in every one of the 8 sectors, a coloured arc over three of them,
  a start arrow), its outer and inner walls a band of per-side marks, so the 8 sectors differ;
* **the mug**: the cans' cylinder mesh (plus its handle's boxes) wearing a printed mug decal
  (a sun, text, a row of dots of growing size, a stripe), glaze for rim, inside and handle.

Print version 2 (the cache files' ``-v2`` suffix): every mark that tells sides apart is about a
centimetre or more on the object, what the 320x240 cameras resolve from 0.3-0.5 m (4.6-7.7 px per
cm); the blocks' and the ring's marks are tones of their own colour (see ``_ink``).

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


# the bold marks (scale >= ~1 cm on the object: legible to a 320x240 camera at 0.3-0.5 m) are drawn in
# tones of the object's own colour and white, so that the object still reads as one colour to the
# objects service's per-scene detector (foreign inks cost its mask IoU 0.87 -> 0.83 on the stack bench)


def _ink(k: int, color) -> tuple[int, int, int]:
    """The k-th tone for bold marks: dark, light, mid-dark of ``color``, or white."""
    tones = (_dark(color, 0.3), _light(color, 0.7), _dark(color, 0.6), (245, 245, 240))
    return tones[k % len(tones)]


def block_atlas(color, seed: int) -> np.ndarray:
    """(ATLAS*CELL, ATLAS*CELL, 3) RGB uint8: one printed cell per face, alphabet-block style: a
    large glyph in a tone of the block's colour (``_ink``), a corner triangle in another tone at a
    per-face corner, a bar and a dot, on the block's colour with grain."""
    rng = np.random.default_rng(seed)
    img = grain((ATLAS * CELL, ATLAS * CELL), color, rng)
    for k, glyph in enumerate(GLYPHS):
        r, c = divmod(k, ATLAS)
        x0, y0 = c * CELL, r * CELL
        cell = img[y0:y0 + CELL, x0:x0 + CELL]
        corner = k % 4  # a filled triangle in one corner: which corner and its ink differ face to face
        pts = np.array([(0, 0), (CELL // 2, 0), (0, CELL // 2)])
        if corner in (1, 2):
            pts[:, 0] = CELL - 1 - pts[:, 0]
        if corner in (2, 3):
            pts[:, 1] = CELL - 1 - pts[:, 1]
        cv2.fillPoly(cell, [pts.astype(np.int32)], _ink(k // 4 + 1, color))
        cv2.rectangle(cell, (3, 3), (CELL - 4, CELL - 4), _dark(color, 0.55), 3)
        cv2.putText(cell, glyph, (26, 100), cv2.FONT_HERSHEY_SIMPLEX, 3.2, _ink(k, color), 14, cv2.LINE_AA)
        bx = int(rng.integers(10, CELL - 60))
        cv2.rectangle(cell, (bx, 106), (bx + 50, 120), _light(color, 0.7), -1)
        cv2.circle(cell, (int(rng.integers(18, CELL - 18)), int(rng.integers(16, 34))), 11, (20, 20, 20), -1)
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
    cv2.rectangle(label, (500, 74), (700, lab_h - 30), (245, 245, 240), -1)  # a white panel, a fifth of the way round
    cv2.polylines(label, [np.stack([xs, ys], 1)], False, (245, 245, 240), 30, cv2.LINE_AA)
    cv2.line(label, (80, lab_h - 40), (380, 90), (250, 210, 60), 36, cv2.LINE_AA)  # a yellow slash
    text, sub = LABELS.get(kind, (kind.upper(), ""))
    cv2.putText(label, text, (60, 175), cv2.FONT_HERSHEY_DUPLEX, 3.0, (250, 250, 245), 12, cv2.LINE_AA)
    cv2.putText(label, sub, (120, 330), cv2.FONT_HERSHEY_SIMPLEX, 1.6, _dark(color, 0.3), 4, cv2.LINE_AA)
    cx = 760
    cv2.circle(label, (cx, 180), 100, (250, 250, 245), -1)
    cv2.circle(label, (cx, 180), 74, _dark(color, 0.4), -1)
    cv2.putText(label, "V", (cx - 28, 205), cv2.FONT_HERSHEY_DUPLEX, 2.2, (250, 250, 245), 5, cv2.LINE_AA)
    for k in range(6):  # nutrition-like lines near the seam
        cv2.line(label, (915, 110 + 28 * k), (1000, 110 + 28 * k), (30, 30, 30), 4)
    # the seam: where the label's ends overlap, a darker strip with an edge line
    label[:, :14] = (label[:, :14] * 0.55).astype(np.uint8)
    label[:, 14:17] = 30
    img[:lab_h] = label  # image row 0 is v = 1, the top of the wall
    img[lab_h:] = np.clip(metal + 10 * rng.normal(size=(h - lab_h, w, 1)), 0, 255).astype(np.uint8)
    return img


RING_TOP = 0.75  # the ring's texture: u, v in [0, RING_TOP] x [1 - RING_TOP, 1] is the top face (planar), v < 1 - RING_TOP the walls


def ring_print(color, seed: int) -> np.ndarray:
    """(1024, 1024, 3) RGB uint8: the ring's top face (a planar map of the disc of the ring's outer
    circumradius onto the top-left 768x768 square, +x to the right, +y up) and, in the bottom quarter,
    its walls (u once around from +x counter-clockwise; outer walls above, inner walls below)."""
    rng = np.random.default_rng(seed)
    n = 1024
    img = grain((n, n), color, rng, strength=0.22)
    top = img[: int(RING_TOP * n), : int(RING_TOP * n)]  # row 0 is v = 1 (the face's +y edge)
    s = top.shape[0]
    c = (s // 2, s // 2)
    for k in range(8):  # half of sectors 0, 1, 3 and 6 painted in a tone (a bold, asymmetric pattern)
        if k in (0, 1, 3, 6):
            a0 = -math.degrees(k * math.pi / 4)  # cv2 angles run clockwise in image rows
            cv2.ellipse(top, c, (int(0.47 * s), int(0.47 * s)), 0, a0 - (22.5 if k % 2 else 0), a0 + (0 if k % 2 else 22.5),
                        _ink(k, color), -1)
    cv2.circle(top, c, int(0.2 * s), _rgb255(color).tolist(), -1)  # the hole's edge stays the ring's colour
    for k in range(8):  # sector k is centred on the flat at angle k * 45 degrees
        a = k * math.pi / 4
        r = 0.34 * s  # between the hole (~0.19 s) and the outer flats (~0.46 s)
        x, y = c[0] + r * math.cos(a), c[1] - r * math.sin(a)
        cv2.putText(top, str(k + 1), (int(x - 32), int(y + 32)), cv2.FONT_HERSHEY_SIMPLEX, 2.8, (250, 250, 245), 12, cv2.LINE_AA)
        b = a + math.pi / 8  # a tick on the corner between sectors, longer every other one
        r0, r1 = 0.24 * s, (0.31 if k % 2 else 0.28) * s
        cv2.line(top, (int(c[0] + r0 * math.cos(b)), int(c[1] - r0 * math.sin(b))),
                 (int(c[0] + r1 * math.cos(b)), int(c[1] - r1 * math.sin(b))), _dark(color, 0.3), 6, cv2.LINE_AA)
    # an orange arc over sectors 2-4 and a white start arrow at sector 1
    cv2.ellipse(top, c, (int(0.43 * s), int(0.43 * s)), 0, -157, -22, (240, 150, 40), 40, cv2.LINE_AA)
    tip = (int(c[0] + 0.44 * s), c[1])
    cv2.fillPoly(top, [np.array([tip, (tip[0] - 40, c[1] - 22), (tip[0] - 40, c[1] + 22)], np.int32)], (250, 250, 245), cv2.LINE_AA)
    cv2.circle(top, (int(c[0] + 0.28 * s * math.cos(-2.4)), int(c[1] - 0.28 * s * math.sin(-2.4))), 14, (20, 20, 20), -1)
    walls = img[int(RING_TOP * n):]
    h = walls.shape[0]
    for k in range(8):  # per side a different mark: k + 1 bars, in the outer band, one dot lower inside
        x0 = int(k * n / 8)
        cv2.line(walls, (x0, 0), (x0, h), _dark(color, 0.3), 4)
        cv2.rectangle(walls, (x0 + 8 + 6 * k, 10), (x0 + 50 + 6 * k, h // 2 - 10), _ink(k, color), -1)  # a broad block per side
        for b in range(k + 1):
            bx = x0 + 60 + b * 8
            cv2.rectangle(walls, (bx, 14), (bx + 4, h // 2 - 14), _light(color, 0.7), -1)
        cv2.circle(walls, (x0 + 20 + 8 * k, h // 2 + 60), 12, (240, 150, 40), -1)
    return img


def mug_print(color, seed: int) -> np.ndarray:
    """(512, 1024, 3) RGB uint8 in the cans' layout (``can_mesh_uv``): top 3/4 the outer wall's
    decal, u once around from +x (the handle's side) counter-clockwise; the bottom quarter glaze."""
    rng = np.random.default_rng(seed)
    h, w = 512, 1024
    lab_h = 384
    glaze = _rgb255(color)
    img = np.clip(glaze[None, None, :] * (1.0 + 0.04 * rng.normal(size=(h, w, 1))), 0, 255).astype(np.uint8)
    dec = img[:lab_h]
    cv2.rectangle(dec, (0, 0), (w, 22), (245, 245, 240), -1)  # a white lip band
    cv2.rectangle(dec, (0, lab_h - 40), (w, lab_h - 28), (245, 245, 240), -1)  # a foot stripe
    # a sun opposite the handle (u = 0.5), the text beside it, growing dots round the rest
    sx, sy = 512, 170
    cv2.rectangle(dec, (90, 250), (420, 340), (240, 150, 40), -1)  # a broad orange band under the dots
    for k in range(12):
        a = k * math.pi / 6
        cv2.line(dec, (int(sx + 80 * math.cos(a)), int(sy + 80 * math.sin(a))),
                 (int(sx + 140 * math.cos(a)), int(sy + 140 * math.sin(a))), (250, 210, 60), 18, cv2.LINE_AA)
    cv2.circle(dec, (sx, sy), 72, (250, 210, 60), -1)
    cv2.putText(dec, "GOOD", (650, 150), cv2.FONT_HERSHEY_DUPLEX, 2.4, (250, 250, 245), 12, cv2.LINE_AA)
    cv2.putText(dec, "morning", (640, 235), cv2.FONT_HERSHEY_SIMPLEX, 1.5, _dark(color, 0.3), 4, cv2.LINE_AA)
    for k in range(7):
        cv2.circle(dec, (130 + 40 * k, 100 + 22 * k), 8 + 4 * k, (250, 250, 245), -1, cv2.LINE_AA)
    cv2.polylines(dec, [np.array([[120, 300], [260, 260], [330, 320], [420, 280]], np.int32)], False, (240, 150, 40), 10, cv2.LINE_AA)
    cv2.rectangle(dec, (850, 60), (990, 330), _dark(color, 0.45), -1)  # a dark panel near the handle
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


def ring_mesh_uv(n: int, r_out: float, r_in: float, height: float) -> Mesh:
    """A flat-shaded n-gonal annulus (bottom at z = 0; corners at (k + 0.5) * 360/n degrees, flats at
    k * 360/n as ``objects._polygon_walls``; radii are circumradii) with ``ring_print``'s UVs."""
    ang = (np.arange(n) + 0.5) * (2 * math.pi / n)
    co, si = np.cos(ang), np.sin(ang)
    verts, normals, uvs, idx = [], [], [], []
    planar = lambda x, y: [RING_TOP * (x / r_out + 1) / 2, 1 - RING_TOP + RING_TOP * (y / r_out + 1) / 2]  # noqa: E731
    wall_v = (1 - RING_TOP) / 2

    def quad(pts, nrm, uv):
        base = len(verts)
        verts.extend(pts)
        normals.extend([nrm] * 4)
        uvs.extend(uv)
        idx.extend([base, base + 1, base + 2, base, base + 2, base + 3])

    for i in range(n):
        j = (i + 1) % n
        oi, oj = (r_out * co[i], r_out * si[i]), (r_out * co[j], r_out * si[j])
        ii, ij = (r_in * co[i], r_in * si[i]), (r_in * co[j], r_in * si[j])
        mid = 0.5 * (ang[i] + ang[j] + (2 * math.pi if j == 0 else 0.0))
        out = [math.cos(mid), math.sin(mid), 0.0]
        u0, u1 = i / n + 0.01 / n, (i + 1) / n - 0.01 / n  # side i -> the i-th eighth of the band
        quad([[*ii, height], [*oi, height], [*oj, height], [*ij, height]], [0.0, 0.0, 1.0],
             [planar(*ii), planar(*oi), planar(*oj), planar(*ij)])  # top
        quad([[*ij, 0.0], [*oj, 0.0], [*oi, 0.0], [*ii, 0.0]], [0.0, 0.0, -1.0],
             [planar(*ij), planar(*oj), planar(*oi), planar(*ii)])  # bottom
        quad([[*oi, 0.0], [*oj, 0.0], [*oj, height], [*oi, height]], out,
             [[u0, wall_v], [u1, wall_v], [u1, 2 * wall_v * 0.98], [u0, 2 * wall_v * 0.98]])  # outer wall
        quad([[*ij, 0.0], [*ii, 0.0], [*ii, height], [*ij, height]], [-out[0], -out[1], 0.0],
             [[u1, 0.01], [u0, 0.01], [u0, wall_v * 0.98], [u1, wall_v * 0.98]])  # inner wall
    return np.asarray(verts, float), np.asarray(idx, np.int32), np.asarray(normals, float), np.asarray(uvs, float)


def add_boxes(mesh: Mesh, boxes, uv: tuple[float, float]) -> Mesh:
    """``mesh`` plus flat-shaded boxes (half extents, centre; axis-aligned) all mapped to one texel ``uv``."""
    v, i, nrm, uvs = (list(a) for a in mesh)
    for he, c in boxes:
        he, c = np.asarray(he, float), np.asarray(c, float)
        for axis in range(3):
            for sign in (-1.0, 1.0):
                a, b = [k for k in range(3) if k != axis]
                n = np.zeros(3)
                n[axis] = sign
                corners = []
                for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                    q = np.zeros(3)
                    q[axis], q[a], q[b] = sign * he[axis], sa * he[a], sb * he[b]
                    corners.append(c + q)
                if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), n) < 0:
                    corners = corners[::-1]
                base = len(v)
                v.extend(corners)
                nrm.extend([n] * 4)
                uvs.extend([uv] * 4)
                i.extend([base, base + 1, base + 2, base, base + 2, base + 3])
    return np.asarray(v, float), np.asarray(i, np.int32), np.asarray(nrm, float), np.asarray(uvs, float)


# --------------------------------------------------------------------------- files and pybullet


def _cache_dir() -> Path:
    d = Path(os.environ.get("VEG_TEXTURE_DIR") or Path(tempfile.gettempdir()) / f"veg-textures-{os.getuid()}")
    d.mkdir(parents=True, exist_ok=True)
    return d


SEEDS = {"octagon": 11, "square": 12, "can": 21, "tall_can": 22, "ring": 31, "mug": 41}
KINDS = tuple(SEEDS)


@lru_cache(maxsize=None)
def texture_file(kind: str, color: tuple[float, ...]) -> str:
    """The PNG of object ``kind`` (octagon, square, can, tall_can, ring, mug) in ``color``, written once."""
    if kind not in SEEDS:
        raise ValueError(f"no texture for {kind!r}; known: {', '.join(KINDS)}")
    seed = SEEDS[kind]
    if kind in ("octagon", "square"):
        img = block_atlas(color, seed)
    elif kind == "ring":
        img = ring_print(color, seed)
    elif kind == "mug":
        img = mug_print(color, seed)
    else:
        img = can_label(color, kind, seed)
    name = f"{kind}-{'-'.join(f'{c:.3f}' for c in color)}-v2.png"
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
