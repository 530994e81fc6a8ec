"""How well descriptors match: within a scene, across instances, demonstration <-> robot.

**Evaluation only**: the true correspondence of a query pixel comes from simulator ground
truth (object poses and segmentation), which training never sees. For a query pixel ``p`` on
object ``o`` in frame A:

* lift ``p`` with A's depth to the table frame, then into ``o``'s body frame (its pose in A's
  scene), optionally rescaled to another instance (octagon -> square: x, y by the ratio of the
  half widths, z by the heights; can -> tall can: radii and heights), out of the body frame
  with ``o'``'s pose in B's scene, and project into frame B;
* it counts only if B sees that point: inside the image, B's segmentation there is ``o'`` and
  B's depth agrees within ``depth_tolerance``.

The prediction is the pixel of ``o'``'s mask in B whose descriptor is nearest
(``common.matching.match_points``, what the graph does). Scores: pixel error, PCK@k
(error <= k px), and the **chance level**: the same PCK for a uniformly random pixel of
``o'``'s mask (objects span 15-60 px, so chance is far from 0).

The **shape-only ceiling** (:func:`shape_descriptors`): the same PCK for a perfect descriptor of
the object's *shape* alone, its body-frame point folded by the object's rotational symmetry
about its vertical axis (``SYMMETRY``: the octagon 8-fold, the ring 8, the mug's 14 walls, a can
a surface of revolution). A descriptor that does not read the print (or the scene around the
object) cannot tell symmetric points apart, so it cannot beat this figure; one near it has
learned the shape and ignored the texture.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from common.matching import RIGID_THRESHOLD, match_points, rigid_consensus
from common.pinhole import deproject, pixel_grid, project
from services.descriptors.correspondence import transform


@dataclass
class EvalFrame:
    """A rendered frame with what evaluation needs."""

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T: np.ndarray
    segmentation: np.ndarray  # (H, W) body ids
    bodies: dict[str, int]  # object name -> body id
    poses: dict[str, np.ndarray]  # object name -> (7,) xyz + quaternion xyzw
    desc: np.ndarray | None = None  # (H, W, D)
    shape: np.ndarray | None = None  # (H, W, 3) shape-only oracle descriptors (``shape_descriptors``)

    @classmethod
    def render(cls, node, camera: str) -> "EvalFrame":
        f = node.render(camera, segmentation=True)
        return cls(f.rgb, f.depth, f.K, f.T_table_camera, f.segmentation, dict(node.scene.names), node.object_poses())


def pose_matrix(pose7: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose7[3:7]).as_matrix()
    T[:3, 3] = pose7[:3]
    return T


# rotational symmetry about the body's z axis of each object's shape (0: a surface of revolution);
# the mug's handle and the plain cans' 12 / 8 flat walls are ignored, so there a descriptor of the
# shape alone could beat the ceiling a little (the handle and the walls' shading tell some points apart)
SYMMETRY = {"yellow_octagon": 8, "orange_square": 4, "purple_ring": 8, "mug": 14, "can": 0, "tall_can": 0}


def shape_descriptors(f: "EvalFrame", objects) -> np.ndarray:
    """(H, W, 3) float32: on each of ``objects`` its body-frame point (from depth and the
    simulator's pose) folded into one sector of its symmetry (``SYMMETRY``), a revolution's
    points to (radius, 0, z); NaN-free zeros elsewhere. Evaluation only."""
    P = deproject(pixel_grid(*f.depth.shape), f.depth, f.K, f.T)
    out = np.zeros(P.shape, np.float32)
    for o in objects:
        m = f.segmentation == f.bodies[o]
        loc = transform(np.linalg.inv(pose_matrix(f.poses[o])), P[m])
        r, th = np.hypot(loc[:, 0], loc[:, 1]), np.arctan2(loc[:, 1], loc[:, 0])
        k = SYMMETRY.get(o)
        if k is None:
            raise ValueError(f"{o}: no symmetry known for the shape-only ceiling (evaluate.SYMMETRY)")
        ph = np.mod(th, 2 * np.pi / k) if k else np.zeros_like(th)
        out[m] = np.stack([r * np.cos(ph), r * np.sin(ph), loc[:, 2]], 1)
    return out


# objects whose print covers only their outer wall: (outer radius, height) in m; their rims, insides
# (and the mug's handle) are plain, as a real can's metal and a mug's glaze are
WALL_PRINT = {"can": (0.03, 0.10), "tall_can": (0.027, 0.12), "mug": (0.045, 0.085)}


def on_print(obj: str, local: np.ndarray) -> np.ndarray:
    """(N,) bool: which body-frame points of ``obj`` lie on its printed surface (the blocks and the
    ring: all of it; a can or the mug: the outer wall, within 3 mm of its radius, below its rim)."""
    if obj not in WALL_PRINT:
        return np.ones(len(local), bool)
    radius, height = WALL_PRINT[obj]
    r = np.hypot(local[:, 0], local[:, 1])
    return (np.abs(r - radius) < 0.003) & (local[:, 2] < height - 0.002)


@dataclass
class Scores:
    errors: list[float] = field(default_factory=list)
    printed: list[bool] = field(default_factory=list)  # each query point on its object's printed surface (``on_print``)
    chance5: list[float] = field(default_factory=list)
    chance10: list[float] = field(default_factory=list)
    shape_errors: list[float] = field(default_factory=list)  # the shape-only oracle's errors on the same queries
    rigid_errors: list[float] = field(default_factory=list)  # the same best matches made rigidly consistent (``rigid_pixels``)

    def add(self, other: "Scores") -> None:
        self.errors += other.errors
        self.chance5 += other.chance5
        self.chance10 += other.chance10
        self.shape_errors += other.shape_errors
        self.rigid_errors += other.rigid_errors
        self.printed += other.printed

    def where(self, printed: bool) -> "Scores":
        """The queries on (``True``) or off the printed surface; the chance and shape-only lists follow."""
        keep = [i for i, p in enumerate(self.printed) if p == printed]
        pick = lambda xs: [xs[i] for i in keep] if len(xs) == len(self.printed) else []  # noqa: E731
        return Scores(errors=pick(self.errors), printed=[printed] * len(keep), chance5=pick(self.chance5), chance10=pick(self.chance10),
                      shape_errors=pick(self.shape_errors), rigid_errors=pick(self.rigid_errors))

    @property
    def n(self) -> int:
        return len(self.errors)

    def summary(self) -> dict[str, float]:
        e = np.asarray(self.errors, float)
        se = np.asarray(self.shape_errors, float)
        re = np.asarray(self.rigid_errors, float)
        nan = float("nan")
        if not len(e):
            return {"n": 0, "median_px": nan, "pck5": nan, "pck10": nan, "pck5_chance": nan, "pck10_chance": nan,
                    "pck5_shape": nan, "pck10_shape": nan, "pck5_rigid": nan, "pck10_rigid": nan}
        return {"n": int(len(e)), "median_px": float(np.median(e)), "pck5": float(np.mean(e <= 5)), "pck10": float(np.mean(e <= 10)),
                "pck5_chance": float(np.mean(self.chance5)) if self.chance5 else nan,
                "pck10_chance": float(np.mean(self.chance10)) if self.chance10 else nan,
                "pck5_shape": float(np.mean(se <= 5)) if len(se) else nan, "pck10_shape": float(np.mean(se <= 10)) if len(se) else nan,
                "pck5_rigid": float(np.mean(re <= 5)) if len(re) else nan, "pck10_rigid": float(np.mean(re <= 10)) if len(re) else nan}


def _points(f: "EvalFrame", pixels: np.ndarray) -> np.ndarray:
    """Table-frame points (N, 3) of integer pixels (N, 2) (row, col) at ``f``'s depth there (0 too)."""
    pixels = np.asarray(pixels, int).reshape(-1, 2)
    return deproject(pixels[:, ::-1], f.depth[pixels[:, 0], pixels[:, 1]], f.K, f.T)


def true_pixels(a: EvalFrame, pixels: np.ndarray, obj_a: str, b: EvalFrame, obj_b: str, scale: np.ndarray | None = None,
                depth_tolerance: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Where A's ``pixels`` (on ``obj_a``) fall in B on ``obj_b``: (N, 2) float (row, col) and visible (N,)."""
    local = transform(np.linalg.inv(pose_matrix(a.poses[obj_a])), _points(a, pixels))
    if scale is not None:
        local = local * scale
    uv, z = project(transform(pose_matrix(b.poses[obj_b]), local), b.K, b.T)
    rc = uv[:, ::-1]
    h, w = b.depth.shape
    ri, ci = np.rint(rc[:, 0]), np.rint(rc[:, 1])
    ok = (z > 0) & np.isfinite(ri) & (ri >= 0) & (ri < h) & (ci >= 0) & (ci < w)
    ri, ci = np.where(ok, ri, 0).astype(int), np.where(ok, ci, 0).astype(int)
    ok &= b.segmentation[ri, ci] == b.bodies[obj_b]
    ok &= np.abs(b.depth[ri, ci] - z) <= depth_tolerance
    return rc, ok


def score_pair(a: EvalFrame, b: EvalFrame, obj_a: str, obj_b: str, rng: np.random.Generator, n: int = 100,
               scale: np.ndarray | None = None, rigid_threshold: float = RIGID_THRESHOLD) -> Scores:
    """Best-match errors of up to ``n`` query pixels of ``obj_a`` in A against ``obj_b`` in B."""
    out = Scores()
    mask_a = a.segmentation == a.bodies[obj_a]
    mask_b = b.segmentation == b.bodies[obj_b]
    if mask_a.sum() < 5 or mask_b.sum() < 5:
        return out
    cand = np.argwhere(mask_a & (a.depth > 0))
    pix = cand[rng.choice(len(cand), size=min(len(cand), 4 * n), replace=False)]
    truth, ok = true_pixels(a, pix, obj_a, b, obj_b, scale)
    pix, truth = pix[ok][:n], truth[ok][:n]
    if not len(pix):
        return out
    found, _, _ = match_points(a.desc, pix, b.desc, mask_b)
    err = np.linalg.norm(found - truth, axis=1)
    # its own generator, seeded by the queries: the scores above keep the random stream they had before
    rigid = rigid_pixels(a, pix, b, found, np.random.default_rng(pix.ravel() + 1), rigid_threshold)
    out.rigid_errors = np.linalg.norm(rigid - truth, axis=1).tolist()
    if a.shape is not None and b.shape is not None and obj_a == obj_b:  # the shape-only ceiling, same queries
        got, _, _ = match_points(a.shape, pix, b.shape, mask_b)
        out.shape_errors = np.linalg.norm(got - truth, axis=1).tolist()
    inside = np.argwhere(mask_b)
    d = np.linalg.norm(inside[None, :, :] - truth[:, None, :], axis=2)  # (n, mask pixels)
    out.errors = err.tolist()
    local = transform(np.linalg.inv(pose_matrix(a.poses[obj_a])), _points(a, pix))
    out.printed = on_print(obj_a, local).tolist()
    out.chance5 = np.mean(d <= 5, axis=1).tolist()
    out.chance10 = np.mean(d <= 10, axis=1).tolist()
    return out


def rigid_pixels(a: "EvalFrame", pixels: np.ndarray, b: "EvalFrame", found: np.ndarray, rng: np.random.Generator,
                 threshold: float = RIGID_THRESHOLD) -> np.ndarray:
    """(N, 2) float B pixels: A's ``pixels`` moved by the rigid motion their best matches ``found``
    agree on (``common.matching.rigid_consensus`` on the lifted pairs, table frame) and projected
    into B; the best matches themselves where no motion has enough support. Uses only what the
    graph has (depth, K, poses), no ground truth."""
    Pa, Pb = _points(a, pixels), _points(b, found)
    ok = (a.depth[pixels[:, 0], pixels[:, 1]] > 0) & (b.depth[found[:, 0], found[:, 1]] > 0)
    fit = rigid_consensus(Pa[ok], Pb[ok], rng, threshold) if ok.sum() >= 4 else None
    if fit is None:
        return found.astype(float)
    R, t, _ = fit
    return project(Pa @ R.T + t, b.K, b.T)[0][:, ::-1]


def instance_scale(a: str, b: str) -> np.ndarray:
    """Body-frame scale from instance ``a`` to ``b`` (octagon/square, can/tall_can); ones if the same."""
    from services.sim.api import object_geometry

    ga, gb = object_geometry(a), object_geometry(b)
    s = gb.half_width / ga.half_width
    return np.array([s, s, gb.height / ga.height])


def draw_matches(a: EvalFrame, b: EvalFrame, objs: list[str], rng: np.random.Generator, n: int = 12, scale: int = 2,
                 rigid: bool = False) -> np.ndarray:
    """A (H, 2W, 3) RGB picture: A left, B right (``scale`` x), a line from each query pixel of
    ``objs`` in A to its best match in B (``rigid``: the best matches made rigidly consistent,
    ``rigid_pixels``, what the graph's point nodes use): green within 10 px of the truth, red
    beyond (the truth is a small circle)."""
    import cv2

    left = cv2.resize(a.rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    right = cv2.resize(b.rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    canvas = np.concatenate([left, right], axis=1).copy()
    off = left.shape[1]
    for o in objs:
        mask_a, mask_b = a.segmentation == a.bodies[o], b.segmentation == b.bodies[o]
        cand = np.argwhere(mask_a & (a.depth > 0))
        if len(cand) == 0 or mask_b.sum() == 0:
            continue
        pix = cand[rng.choice(len(cand), size=min(len(cand), 4 * n), replace=False)]
        truth, ok = true_pixels(a, pix, o, b, o)
        pix, truth = pix[ok][:n], truth[ok][:n]
        found, _, _ = match_points(a.desc, pix, b.desc, mask_b)
        if rigid:  # the consensus needs more pairs than the drawn ones: it runs on 60 queries, draws the first n
            many = cand[rng.choice(len(cand), size=min(len(cand), 240), replace=False)]
            many = many[true_pixels(a, many, o, b, o)[1]][:60]
            both = np.concatenate([pix, many])
            hit, _, _ = match_points(a.desc, both, b.desc, mask_b)
            found = np.rint(rigid_pixels(a, both, b, hit, np.random.default_rng(both.ravel() + 1))[:len(pix)]).astype(int)
        for p, q, t in zip(pix, found, truth):
            good = np.linalg.norm(q - t) <= 10
            color = (40, 220, 40) if good else (230, 30, 30)
            pa = (int(p[1] * scale + scale // 2), int(p[0] * scale + scale // 2))
            pb = (int(q[1] * scale + scale // 2) + off, int(q[0] * scale + scale // 2))
            cv2.line(canvas, pa, pb, color, 1, cv2.LINE_AA)
            cv2.circle(canvas, pa, 3, color, -1)
            cv2.circle(canvas, pb, 3, color, -1)
            cv2.circle(canvas, (int(t[1] * scale) + off, int(t[0] * scale)), 5, (255, 255, 255), 1)
    return canvas


def training_fit(model, views: list, gaps: tuple[int, ...], rng: np.random.Generator, pairs: int = 8, n: int = 100) -> dict[int, Scores]:
    """How well the model matches its own **training** views ``gap`` frames apart along a collected
    trajectory (1: a few degrees): underfitting shows here, without held-out views. The truth is
    the depth-and-pose correspondence the trainer uses (agrees with simulator ground truth within
    ~1.6 px); the search runs over the true match's connected blob of B's table-plane mask (its
    object). No chance level: the blob is not the segmentation's object."""
    from scipy import ndimage

    from services.descriptors.correspondence import sample_pairs
    from services.descriptors.net import describe

    out: dict[int, Scores] = {}
    cache: dict[int, np.ndarray] = {}
    desc = lambda k: cache.setdefault(k, describe(model, views[k].rgb, K=views[k].K, T=views[k].T))  # noqa: E731
    for gap in gaps:
        s = out.setdefault(gap, Scores())
        starts = [i for i in range(len(views) - gap)]
        for i in rng.choice(starts, size=min(pairs, len(starts)), replace=False):
            j = int(i) + gap
            p = sample_pairs(views[int(i)], views[j], rng, n, 0)
            if p is None:
                continue
            lab, _ = ndimage.label(views[j].mask)
            da, db = desc(int(i)), desc(j)
            for a, b in zip(p.match_a, p.match_b):
                found, _, _ = match_points(da, a[None], db, lab == lab[b[0], b[1]])
                s.errors.append(float(np.linalg.norm(found[0] - b)))
    return out


def track_errors(frames: list["EvalFrame"], obj: str, rng: np.random.Generator, n: int = 40,
                 threshold: float = RIGID_THRESHOLD) -> tuple[np.ndarray, float]:
    """How well points on ``obj`` are followed through a sequence by what the graph does: points drawn on
    the object in the first frame that shows it are matched into every later frame (inside the object's
    mask there), lifted and made rigidly consistent (``rigid_pixels``' motion, in 3D), and compared with
    the simulator's ground truth of the same surface points (the object's pose). Returns the (frames, n)
    3D errors (m; NaN where a frame does not show the object) and the object's largest tilt (rad)."""
    first = next((k for k, f in enumerate(frames) if (f.segmentation == f.bodies[obj]).sum() >= 20), None)
    if first is None:
        return np.zeros((0, n)), 0.0
    a = frames[first]
    mask_a = (a.segmentation == a.bodies[obj]) & (a.depth > 0)
    cand = np.argwhere(mask_a)
    pix = cand[rng.choice(len(cand), size=min(n, len(cand)), replace=False)]
    Pa = _points(a, pix)
    local = transform(np.linalg.inv(pose_matrix(a.poses[obj])), Pa)
    out = np.full((len(frames), n), np.nan)
    z0 = pose_matrix(a.poses[obj])[:3, 2]
    tilt = 0.0
    for k, b in enumerate(frames):
        if k < first:
            continue
        Tb = pose_matrix(b.poses[obj])
        tilt = max(tilt, float(np.arccos(np.clip(Tb[:3, 2] @ z0, -1, 1))))
        mask_b = (b.segmentation == b.bodies[obj]) & (b.depth > 0)
        if mask_b.sum() < 5:
            continue
        found, _, _ = match_points(a.desc, pix, b.desc, mask_b)
        Pb = _points(b, found)
        fit = rigid_consensus(Pa, Pb, np.random.default_rng(k), threshold) if threshold > 0 else None
        got = Pa @ fit[0].T + fit[1] if fit is not None else Pb
        out[k, :len(pix)] = np.linalg.norm(got - transform(Tb, local), axis=1)
    return out, tilt
