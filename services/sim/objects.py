"""The scene's objects, built from primitive pybullet shapes (no asset files needed).

Every builder takes a :class:`pybullet_utils.bullet_client.BulletClient` and returns the
body id. Geometry constants are module-level so tasks and success checks share them.
Frames: the table top is z = 0 (table frame). Builders take ``pos``, the centre of the
object's bottom face; the body's base frame (what ``getBasePositionAndOrientation``
reports and what ground truth publishes) is the object's geometric centre, which is
also its centre of mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from services.sim.quiet import import_pybullet

p = import_pybullet()

Color = tuple[float, float, float, float]

YELLOW: Color = (0.95, 0.78, 0.08, 1.0)
PURPLE: Color = (0.5, 0.2, 0.65, 1.0)
ORANGE: Color = (0.98, 0.45, 0.05, 1.0)
CAN_RED: Color = (0.8, 0.1, 0.12, 1.0)
TALL_CAN_GREEN: Color = (0.15, 0.6, 0.3, 1.0)
MUG_BLUE: Color = (0.2, 0.45, 0.85, 1.0)
LIQUID: Color = (0.1, 0.75, 0.95, 1.0)


@dataclass(frozen=True)
class Geometry:
    """Size of a task object, used for placement and success checks."""

    radius: float  # radius of the footprint's circumscribed circle (m)
    height: float  # m
    half_width: float  # half of the width a gripper closes on (m)


# Yellow octagon: 5 cm across the flats, 4 cm tall.
OCTAGON = Geometry(radius=0.025 / math.cos(math.pi / 8), height=0.04, half_width=0.025)
# Orange square: smaller and flatter, 4 cm wide, 2.5 cm tall.
SQUARE = Geometry(radius=0.02 * math.sqrt(2), height=0.025, half_width=0.02)
# Purple ring: 10 cm outer diameter (across flats), 5 cm hole, 2 cm tall.
RING = Geometry(radius=0.05 / math.cos(math.pi / 8), height=0.02, half_width=0.05)
RING_HOLE = 0.025  # inner radius (across flats / 2)
# Containers: outer radius, height; wall thickness 4 mm.
CAN = Geometry(radius=0.03, height=0.10, half_width=0.03)
TALL_CAN = Geometry(radius=0.027, height=0.12, half_width=0.027)
MUG = Geometry(radius=0.045, height=0.085, half_width=0.045)
WALL = 0.004
SPHERE_RADIUS = 0.008

BLOCK_GEOMETRY = {"octagon": OCTAGON, "square": SQUARE}
CAN_GEOMETRY = {"can": CAN, "tall_can": TALL_CAN}


def _friction(bc, body: int, lateral: float, spinning: float = 0.002, rolling: float = 0.0) -> None:
    for link in range(-1, bc.getNumJoints(body)):
        bc.changeDynamics(body, link, lateralFriction=lateral, spinningFriction=spinning,
                          rollingFriction=rolling, restitution=0.0)


def prism_mesh(n: int, radius: float, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat-shaded n-gonal prism: (vertices, triangle indices, normals), bottom at z=0.

    ``radius`` is the circumradius; a flat faces +x when n is even (vertices start at
    half the angular step).
    """
    ang = (np.arange(n) + 0.5) * (2 * math.pi / n)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    verts, normals, idx = [], [], []

    def face(pts: list[np.ndarray], nrm: np.ndarray) -> None:
        base = len(verts)
        verts.extend(pts)
        normals.extend([nrm] * len(pts))
        for k in range(1, len(pts) - 1):  # fan triangulation, counter-clockwise seen from nrm
            idx.extend([base, base + k, base + k + 1])

    top = [np.array([x, y, height]) for x, y in ring]
    bot = [np.array([x, y, 0.0]) for x, y in ring]
    face(top, np.array([0.0, 0.0, 1.0]))
    face(bot[::-1], np.array([0.0, 0.0, -1.0]))
    for i in range(n):
        j = (i + 1) % n
        mid = 0.5 * (ang[i] + ang[j] + (2 * math.pi if j == 0 else 0.0))
        face([bot[i], bot[j], top[j], top[i]], np.array([math.cos(mid), math.sin(mid), 0.0]))
    return np.asarray(verts), np.asarray(idx, dtype=np.int32), np.asarray(normals)


def _textured_prism(bc, kind: str, n: int, geo: Geometry, color: Color) -> int:
    """A visual prism mesh whose faces carry ``kind``'s printed atlas (see ``textures``)."""
    from services.sim import textures

    v, i, nrm, uv = textures.prism_mesh_uv(n, geo.radius, geo.height)
    v[:, 2] -= geo.height / 2
    return bc.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=i.tolist(), normals=nrm.tolist(),
                                uvs=uv.tolist(), rgbaColor=(1.0, 1.0, 1.0, 1.0))


def _texture(bc, body: int, kind: str, color: Color) -> None:
    from services.sim import textures

    bc.changeVisualShape(body, -1, textureUniqueId=textures.texture_id(bc, kind, color), rgbaColor=(1.0, 1.0, 1.0, 1.0))


def make_octagon(bc, pos, yaw: float = 0.0, color: Color = YELLOW, mass: float = 0.12, textured: bool = False) -> int:
    """The yellow octagon block (convex-mesh collision, flat-shaded mesh visual; ``textured``:
    grain and a different printed glyph on every face)."""
    v, i, nrm = prism_mesh(8, OCTAGON.radius, OCTAGON.height)
    v[:, 2] -= OCTAGON.height / 2
    col = bc.createCollisionShape(p.GEOM_MESH, vertices=v.tolist())
    if textured:
        vis = _textured_prism(bc, "octagon", 8, OCTAGON, color)
    else:
        vis = bc.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=i.tolist(),
                                   normals=nrm.tolist(), rgbaColor=color)
    body = bc.createMultiBody(mass, col, vis, basePosition=_lift(pos, OCTAGON.height),
                              baseOrientation=_yaw_q(yaw))
    if textured:
        _texture(bc, body, "octagon", color)
    _friction(bc, body, 0.5)
    return body


def make_square(bc, pos, yaw: float = 0.0, color: Color = ORANGE, mass: float = 0.07, textured: bool = False) -> int:
    """The smaller, flatter orange square block (``textured``: as the octagon)."""
    he = [SQUARE.half_width, SQUARE.half_width, SQUARE.height / 2]
    col = bc.createCollisionShape(p.GEOM_BOX, halfExtents=he)
    if textured:  # a 4-gonal prism of circumradius SQUARE.radius is this box, flats facing +-x, +-y
        vis = _textured_prism(bc, "square", 4, SQUARE, color)
    else:
        vis = bc.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=color)
    body = bc.createMultiBody(mass, col, vis, basePosition=_lift(pos, SQUARE.height),
                              baseOrientation=_yaw_q(yaw))
    if textured:
        _texture(bc, body, "square", color)
    _friction(bc, body, 0.5)
    return body


def _polygon_walls(n: int, r_in: float, wall: float, height: float, z0: float):
    """Boxes forming an n-gonal tube of inner radius (across flats / 2) r_in."""
    ang = np.arange(n) * (2 * math.pi / n)
    r_mid = r_in + wall / 2
    half_len = (r_in + wall) * math.tan(math.pi / n) + 1e-4
    pos = [[r_mid * math.cos(a), r_mid * math.sin(a), z0 + height / 2] for a in ang]
    orn = [_yaw_q(a) for a in ang]
    he = [[wall / 2, half_len, height / 2]] * n
    return he, pos, orn


def _compound(bc, he, pos, orn, color: Color, mass: float, base_pos, yaw: float, height: float,
              visual: int | None = None) -> int:
    """Boxes (frames relative to the bottom centre) as one body centred at mid-height;
    ``visual``: a visual shape (centred at mid-height) drawn instead of the boxes."""
    n = len(he)
    pos = [[x, y, z - height / 2] for x, y, z in pos]
    col = bc.createCollisionShapeArray([p.GEOM_BOX] * n, halfExtents=he,
                                       collisionFramePositions=pos, collisionFrameOrientations=orn)
    # No rgbaColors here: pybullet 3.2.7 crashes when it is given for more than 16 shapes.
    vis = visual if visual is not None else bc.createVisualShapeArray(
        [p.GEOM_BOX] * n, halfExtents=he, visualFramePositions=pos, visualFrameOrientations=orn)
    body = bc.createMultiBody(mass, col, vis, basePosition=_lift(base_pos, height),
                              baseOrientation=_yaw_q(yaw))
    if visual is None:
        bc.changeVisualShape(body, -1, rgbaColor=color)
    return body


def make_ring(bc, pos, yaw: float = 0.0, color: Color = PURPLE, mass: float = 0.25, textured: bool = False) -> int:
    """The purple ring: an octagonal annulus of 8 boxes (``textured``: drawn as an annulus mesh
    with a printed top, a digit per sector, and marked walls; the collision shape stays the boxes)."""
    wall = RING.half_width - RING_HOLE
    he, ps, orn = _polygon_walls(8, RING_HOLE, wall, RING.height, 0.0)
    visual = None
    if textured:
        from services.sim import textures

        c = math.cos(math.pi / 8)  # across flats -> circumradius
        v, i, nrm, uv = textures.ring_mesh_uv(8, RING.half_width / c, RING_HOLE / c, RING.height)
        v[:, 2] -= RING.height / 2
        visual = bc.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=i.tolist(), normals=nrm.tolist(),
                                      uvs=uv.tolist(), rgbaColor=(1.0, 1.0, 1.0, 1.0))
    body = _compound(bc, he, ps, orn, color, mass, pos, yaw, RING.height, visual)
    if textured:
        _texture(bc, body, "ring", color)
    _friction(bc, body, 0.6)
    return body


def make_container(bc, pos, geometry: Geometry, color: Color, mass: float, sides: int = 12,
                   handle: bool = False, yaw: float = 0.0, label: str | None = None) -> int:
    """An open-top cup: a bottom plate and ``sides`` wall boxes (optionally a handle).

    ``label`` (a can kind, or "mug"): drawn as a smooth cylinder mesh wearing that kind's
    print (``textures``: a can's label with its seam, the mug's decal), the handle as its boxes;
    the collision shape stays the boxes.
    """
    r_in = geometry.radius - WALL
    bottom = 0.006
    he, ps, orn = _polygon_walls(sides, r_in, WALL, geometry.height - bottom, bottom)
    # Octagonal bottom plate: two squares, the second turned by 45 degrees.
    b = geometry.radius * 0.7
    he = [[b, b, bottom / 2]] * 2 + he
    ps = [[0, 0, bottom / 2]] * 2 + ps
    orn = [[0, 0, 0, 1], _yaw_q(math.pi / 4)] + orn
    handle_boxes = []
    if handle:  # a C-shaped handle on the +x side: two arms and a grip bar
        hx = geometry.radius + 0.012
        handle_boxes = [([0.012, 0.006, 0.005], [hx - 0.006, 0, 0.065]), ([0.012, 0.006, 0.005], [hx - 0.006, 0, 0.025]),
                        ([0.005, 0.006, 0.025], [hx + 0.006, 0, 0.045])]
        he += [b[0] for b in handle_boxes]
        ps += [b[1] for b in handle_boxes]
        orn += [[0, 0, 0, 1]] * 3
    visual = None
    if label is not None:
        from services.sim import textures

        mesh = textures.can_mesh_uv(geometry.radius, geometry.height, WALL, bottom)
        v, i, nrm, uv = textures.add_boxes(mesh, handle_boxes, (0.5, 0.1)) if handle_boxes else mesh
        v[:, 2] -= geometry.height / 2
        visual = bc.createVisualShape(p.GEOM_MESH, vertices=v.tolist(), indices=i.tolist(), normals=nrm.tolist(),
                                      uvs=uv.tolist(), rgbaColor=(1.0, 1.0, 1.0, 1.0))
    body = _compound(bc, he, ps, orn, color, mass, pos, yaw, geometry.height, visual)
    if label is not None:
        _texture(bc, body, label, color)
    _friction(bc, body, 0.6)
    return body


def make_can(bc, pos, kind: str = "can", textured: bool = False) -> int:
    """The red can or the green tall can (``textured``: a printed label with a seam)."""
    if kind == "can":
        return make_container(bc, pos, CAN, CAN_RED, 0.08, sides=12, label="can" if textured else None)
    if kind == "tall_can":
        return make_container(bc, pos, TALL_CAN, TALL_CAN_GREEN, 0.08, sides=8, label="tall_can" if textured else None)
    raise ValueError(f"unknown can {kind!r}; known: can, tall_can")


def make_mug(bc, pos, yaw: float = 0.0, textured: bool = False) -> int:
    """The blue mug with its handle on +x (``textured``: a printed decal round the wall)."""
    return make_container(bc, pos, MUG, MUG_BLUE, 0.3, sides=14, handle=True, yaw=yaw, label="mug" if textured else None)


def make_spheres(bc, centres: np.ndarray, color: Color = LIQUID, mass: float = 0.004) -> list[int]:
    """Small spheres standing in for the liquid."""
    col = bc.createCollisionShape(p.GEOM_SPHERE, radius=SPHERE_RADIUS)
    vis = bc.createVisualShape(p.GEOM_SPHERE, radius=SPHERE_RADIUS, rgbaColor=color)
    ids = []
    for c in np.asarray(centres, dtype=float):
        b = bc.createMultiBody(mass, col, vis, basePosition=c.tolist())
        bc.changeDynamics(b, -1, lateralFriction=0.1, rollingFriction=0.0, spinningFriction=0.0,
                          restitution=0.0, linearDamping=0.1)
        ids.append(b)
    return ids


def sphere_stack(n: int, centre_xy: np.ndarray, r_in: float, z0: float) -> np.ndarray:
    """Start positions for ``n`` spheres packed in layers inside a container of inner radius r_in."""
    per_layer = 3 if r_in < 0.03 else 4
    ring_r = max(r_in - SPHERE_RADIUS - 0.002, 0.0)
    out = []
    for k in range(n):
        layer, i = divmod(k, per_layer)
        a = 2 * math.pi * i / per_layer + layer * 0.6
        out.append([centre_xy[0] + ring_r * 0.8 * math.cos(a), centre_xy[1] + ring_r * 0.8 * math.sin(a),
                    z0 + SPHERE_RADIUS + 0.001 + layer * (2 * SPHERE_RADIUS + 0.001)])
    return np.asarray(out)


def make_table(bc, color: Color, background: Color) -> int:
    """Table slab (top at z=0) and a floor, which serves as the background."""
    he = [0.6, 0.5, 0.02]
    centre = [-0.15, 0.0, -0.02]
    col = bc.createCollisionShape(p.GEOM_BOX, halfExtents=he)
    vis = bc.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=color)
    table = bc.createMultiBody(0, col, vis, basePosition=centre)
    bc.changeDynamics(table, -1, lateralFriction=0.4, spinningFriction=0.002, restitution=0.0)
    fhe = [2.5, 2.5, 0.01]
    fvis = bc.createVisualShape(p.GEOM_BOX, halfExtents=fhe, rgbaColor=background)
    fcol = bc.createCollisionShape(p.GEOM_BOX, halfExtents=fhe)
    bc.createMultiBody(0, fcol, fvis, basePosition=[0, 0, -0.75])
    return table


DISTRACTOR_COLORS: tuple[Color, ...] = (
    (0.2, 0.7, 0.3, 1.0), (0.1, 0.3, 0.8, 1.0), (0.85, 0.85, 0.9, 1.0),
    (0.1, 0.1, 0.12, 1.0), (0.45, 0.45, 0.5, 1.0), (0.9, 0.2, 0.5, 1.0), (0.4, 0.8, 0.8, 1.0),
)


def make_distractor(bc, rng: np.random.Generator, pos_xy: np.ndarray) -> int:
    """A random box, cylinder or sphere of a random (non-task) colour."""
    kind = int(rng.integers(3))
    color = DISTRACTOR_COLORS[int(rng.integers(len(DISTRACTOR_COLORS)))]
    s = float(rng.uniform(0.015, 0.03))
    if kind == 0:
        he = [s, float(rng.uniform(0.015, 0.03)), float(rng.uniform(0.01, 0.03))]
        col = bc.createCollisionShape(p.GEOM_BOX, halfExtents=he)
        vis = bc.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=color)
        z = he[2]
    elif kind == 1:
        h = float(rng.uniform(0.02, 0.07))
        col = bc.createCollisionShape(p.GEOM_CYLINDER, radius=s, height=h)
        vis = bc.createVisualShape(p.GEOM_CYLINDER, radius=s, length=h, rgbaColor=color)
        z = h / 2
    else:
        col = bc.createCollisionShape(p.GEOM_SPHERE, radius=s)
        vis = bc.createVisualShape(p.GEOM_SPHERE, radius=s, rgbaColor=color)
        z = s
    body = bc.createMultiBody(0.1, col, vis, basePosition=[float(pos_xy[0]), float(pos_xy[1]), z + 1e-3],
                              baseOrientation=_yaw_q(float(rng.uniform(-math.pi, math.pi))))
    _friction(bc, body, 0.5, rolling=0.001)
    return body


def _lift(pos, height: float) -> list[float]:
    return [float(pos[0]), float(pos[1]), float(pos[2]) + height / 2]


def _yaw_q(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
