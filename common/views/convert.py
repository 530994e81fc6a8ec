"""veg messages as Foxglove views: the well-known schemas of the ``foxglove-sdk`` package
(``foxglove.messages``, protobuf) and small JSON channels for what is plotted.

A view's topic is ``/`` + the bus key + a part (``/veg/robot/camera/front/rgbd/color``): no Zenoh
key starts with ``/``, so a view can never be taken for a bus stream (replay skips them). Frames
are per rig: ``<rig>/table`` (the world of that workspace), ``<rig>/<camera frame_id>`` (OpenCV
axes, from the calibration's pose), ``<rig>/gripper``. Every view's timestamp is the source
message's header stamp, so an annotation lands on the image it was computed from.

| veg message | views |
|---|---|
| `RGBDFrame` | `<key>/color` (`RawImage`, or `CompressedImage` with ``images`` "jpeg"/"png"), `<key>/depth` (`RawImage`), `<key>/calibration` (`CameraCalibration`), `/tf` (`FrameTransforms`: table -> camera) |
| `RobotState` | `/tf` (table -> gripper), `<key>/plot` (JSON: gripper opening, end-effector xyz) |
| `HandKeypoints` | `<key>/annotations` (`ImageAnnotations`: keypoints, grasp state) |
| `ObjectDetections` | `<key>/annotations` (`ImageAnnotations`: boxes, names, and each mask's outline as a filled polygon) |
| `GraphState` | `<key>/scene` (`SceneUpdate`: nodes by kind, the anchor red, attended edges), `<key>/cost` (JSON: Eq. 1 and its terms) |
| `IterationReport` | `<key>/plot` (JSON: iteration, mean cost) |

Other messages get no view (their msgpack channel is all there is).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.codec import Message

TF_TOPIC = "/tf"  # every view topic starts with / (common.recording.channel.VIEW_PREFIX)
JSON_SCHEMAS: dict[str, dict[str, Any]] = {  # the JSON views' schemas (name -> JSON Schema), for the plot panel
    "veg.view.GraphCost": {
        "type": "object",
        "properties": {"episode": {"type": "integer"}, "step": {"type": "integer"}, "valid": {"type": "boolean"},
                       "cost": {"type": ["number", "null"]}, "terms": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
                       "missing": {"type": "array", "items": {"type": "string"}}},
    },
    "veg.view.RobotPlot": {
        "type": "object",
        "properties": {"t": {"type": "integer"}, "gripper": {"type": "number"}, "ee": {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}}},
    },
    "veg.view.Iteration": {
        "type": "object",
        "properties": {"iteration": {"type": "integer"}, "mean_cost": {"type": ["number", "null"]}, "task": {"type": "string"}},
    },
}
# Node colours (r, g, b) as on the overlay pictures (common.graph.drawing): the anchor red, objects green, hand blue
NODE_RGB = {"anchor": (0.9, 0.16, 0.16), "object": (0.16, 0.7, 0.16), "hand": (0.12, 0.47, 0.9)}
EDGE_RGB = (1.0, 0.86, 0.0)


@dataclass(frozen=True)
class View:
    """One message of a view channel: ``schema`` a ``foxglove.messages`` class name (protobuf) or a
    key of :data:`JSON_SCHEMAS` (JSON)."""

    topic: str
    schema: str
    data: bytes

    @property
    def json(self) -> bool:
        return self.schema in JSON_SCHEMAS


def rig_of(key: str) -> str:
    parts = key.split("/")
    return parts[1] if len(parts) > 1 else "veg"


def _fm():
    import foxglove.messages as fm  # here: the extension module loads only where views are made

    return fm


def _stamp(fm, stamp_ns: int):
    return fm.Timestamp(sec=int(stamp_ns // 1_000_000_000), nsec=int(stamp_ns % 1_000_000_000))


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _transform(fm, stamp, parent: str, child: str, T: np.ndarray):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(T, float)[:3, :3]).as_quat()
    t = np.asarray(T, float)[:3, 3]
    return fm.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                             translation=fm.Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                             rotation=fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def _image(fm, stamp, frame: str, img) -> Any:
    data = np.ascontiguousarray(img.data)
    return fm.RawImage(timestamp=stamp, frame_id=frame, width=int(img.width), height=int(img.height), encoding=img.encoding,
                       step=int(img.step), data=data.tobytes())


IMAGES = ("raw", "jpeg", "png")  # how the colour image goes into its view


def _compressed(fm, stamp, frame: str, img, fmt: str):
    import cv2  # here: only a recorder asked for compressed views loads OpenCV

    rgb = np.ascontiguousarray(img.data)
    ok, buf = cv2.imencode("." + fmt, rgb[..., ::-1] if img.encoding == "rgb8" else rgb,
                           [cv2.IMWRITE_JPEG_QUALITY, 90] if fmt == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.width}x{img.height} {img.encoding} image as {fmt}")
    return fm.CompressedImage(timestamp=stamp, frame_id=frame, data=buf.tobytes(), format=fmt)


def _rgbd(fm, key: str, msg, images: str = "raw") -> list[View]:
    rig, stamp = rig_of(key), _stamp(fm, msg.header.stamp_ns)
    cam = f"{rig}/{msg.header.frame_id or 'camera'}"
    depth = msg.depth
    if depth.encoding == "16UC1" and abs(msg.depth_scale - 0.001) > 1e-12:  # Foxglove reads 16UC1 as millimetres
        from common.messages import RawImage

        depth = RawImage.of(msg.depth_m(), "32FC1")
    c = msg.calibration
    calib = fm.CameraCalibration(timestamp=stamp, frame_id=cam, width=int(c.width), height=int(c.height), distortion_model=c.distortion_model,
                                 D=[float(v) for v in c.D], K=[float(v) for v in np.ravel(c.K)], R=[float(v) for v in np.ravel(c.R)],
                                 P=[float(v) for v in np.ravel(c.P)])
    tf = fm.FrameTransforms(transforms=[_transform(fm, stamp, f"{rig}/table", cam, c.pose)])
    color = (View(f"/{key}/color", "RawImage", _image(fm, stamp, cam, msg.color).encode()) if images == "raw" else
             View(f"/{key}/color", "CompressedImage", _compressed(fm, stamp, cam, msg.color, images).encode()))
    return [color,
            View(f"/{key}/depth", "RawImage", _image(fm, stamp, cam, depth).encode()),
            View(f"/{key}/calibration", "CameraCalibration", calib.encode()),
            View(TF_TOPIC, "FrameTransforms", tf.encode())]


def _robot(fm, key: str, msg) -> list[View]:
    from scipy.spatial.transform import Rotation

    rig, stamp = rig_of(key), _stamp(fm, msg.header.stamp_ns)
    T = np.eye(4)
    q = np.asarray(msg.ee_quaternion, float)
    if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0:
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = np.nan_to_num(np.asarray(msg.ee_position, float))
    tf = fm.FrameTransforms(transforms=[_transform(fm, stamp, f"{rig}/table", f"{rig}/gripper", T)])
    plot = {"t": int(msg.t), "gripper": _finite(msg.gripper), "ee": {a: _finite(v) for a, v in zip("xyz", msg.ee_position)}}
    return [View(TF_TOPIC, "FrameTransforms", tf.encode()), View(f"/{key}/plot", "veg.view.RobotPlot", json.dumps(plot).encode())]


def _color(fm, rgb: tuple[float, float, float], a: float = 1.0):
    return fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def _hands(fm, key: str, msg) -> list[View]:
    stamp = _stamp(fm, msg.header.stamp_ns)
    uv = np.asarray(msg.uv, float).reshape(-1, 2)
    ok = np.all(np.isfinite(uv), axis=1) & (np.asarray(msg.stale, bool) == 0) if len(uv) else np.zeros(0, bool)
    pts = [fm.Point2(x=float(u), y=float(v)) for (u, v), k in zip(uv, ok) if k]
    points = [fm.PointsAnnotation(timestamp=stamp, type=fm.PointsAnnotationType.Points, points=pts, outline_color=_color(fm, NODE_RGB["hand"]),
                                  thickness=6.0)] if pts else []
    label = "hand: not detected" if not msg.detected else f"hand {msg.grasp or '?'}" + (f", aperture {msg.aperture * 100:.1f} cm" if math.isfinite(msg.aperture) else "")
    texts = [fm.TextAnnotation(timestamp=stamp, position=fm.Point2(x=4.0, y=14.0), text=label + (f" ({msg.event})" if msg.event else ""), font_size=12.0,
                               text_color=_color(fm, (1.0, 1.0, 1.0)), background_color=_color(fm, (0.1, 0.1, 0.1), 0.7))]
    return [View(f"/{key}/annotations", "ImageAnnotations", fm.ImageAnnotations(points=points, texts=texts).encode())]


def mask_outlines(mask: np.ndarray | None, min_area: float = 4.0, tolerance_px: float = 1.0) -> list[np.ndarray]:
    """The outer outlines of a (H, W) mask's parts as (N, 2) pixel polygons (x, y), simplified within
    ``tolerance_px`` (OpenCV's findContours and approxPolyDP); parts under ``min_area`` px are left out."""
    if mask is None or not np.any(mask):
        return []
    import cv2  # here: only a message with a mask loads OpenCV

    contours, _ = cv2.findContours(np.ascontiguousarray(mask > 0, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [cv2.approxPolyDP(c, tolerance_px, True).reshape(-1, 2) for c in contours if cv2.contourArea(c) >= min_area]


def _objects(fm, key: str, msg) -> list[View]:
    stamp = _stamp(fm, msg.header.stamp_ns)
    points, texts = [], []
    for o in msg.objects:
        x0, y0, x1, y1 = (float(v) for v in o.box)
        rgb = (0.6, 0.6, 0.6) if o.stale else NODE_RGB["object"]
        for outline in mask_outlines(o.mask):  # the visible part, filled see-through
            points.append(fm.PointsAnnotation(timestamp=stamp, type=fm.PointsAnnotationType.LineLoop, thickness=1.0,
                                              outline_color=_color(fm, rgb), fill_color=_color(fm, rgb, 0.3),
                                              points=[fm.Point2(x=float(x), y=float(y)) for x, y in outline]))
        points.append(fm.PointsAnnotation(timestamp=stamp, type=fm.PointsAnnotationType.LineLoop, thickness=2.0, outline_color=_color(fm, rgb),
                                          points=[fm.Point2(x=x0, y=y0), fm.Point2(x=x1, y=y0), fm.Point2(x=x1, y=y1), fm.Point2(x=x0, y=y1)]))
        texts.append(fm.TextAnnotation(timestamp=stamp, position=fm.Point2(x=x0, y=max(y0 - 4.0, 10.0)), font_size=11.0,
                                       text=f"{o.name} {o.score:.2f}" + (" (stale)" if o.stale else ""), text_color=_color(fm, rgb),
                                       background_color=_color(fm, (0.1, 0.1, 0.1), 0.6)))
    return [View(f"/{key}/annotations", "ImageAnnotations", fm.ImageAnnotations(points=points, texts=texts).encode())]


def _graph(fm, key: str, msg) -> list[View]:
    rig, stamp = rig_of(key), _stamp(fm, msg.header.stamp_ns)
    nodes = np.asarray(msg.nodes, float).reshape(-1, 3)
    here = [i for i in range(len(nodes)) if np.all(np.isfinite(nodes[i]))]
    ident = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def pose(p):
        return fm.Pose(position=fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=ident)

    spheres, texts = [], []
    for i in here:
        kind = msg.node_kinds[i] if i < len(msg.node_kinds) else "object"
        size = 0.012 if kind == "hand" else 0.025
        spheres.append(fm.SpherePrimitive(pose=pose(nodes[i]), size=fm.Vector3(x=size, y=size, z=size), color=_color(fm, NODE_RGB.get(kind, NODE_RGB["object"]))))
        if kind != "hand":
            texts.append(fm.TextPrimitive(pose=pose(nodes[i] + [0, 0, 0.03]), billboard=True, font_size=12.0, scale_invariant=True,
                                          color=_color(fm, (1.0, 1.0, 1.0)), text=msg.node_names[i]))
    seg = [fm.Point3(x=float(c[0]), y=float(c[1]), z=float(c[2])) for a, b in np.asarray(msg.edges, int).reshape(-1, 2)
           if a in here and b in here for c in (nodes[a], nodes[b])]
    lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, pose=pose((0, 0, 0)), thickness=3.0, scale_invariant=True, points=seg,
                              color=_color(fm, EDGE_RGB))] if seg else []
    entity = fm.SceneEntity(timestamp=stamp, frame_id=f"{rig}/table", id="graph", spheres=spheres, lines=lines, texts=texts,
                            lifetime=fm.Duration(sec=0, nsec=0))
    terms = np.asarray(msg.cost_terms, float)
    names = list(msg.term_names) if len(msg.term_names) == len(terms) else [f"term{i}" for i in range(len(terms))]
    cost = {"episode": int(msg.episode), "step": int(msg.step), "valid": bool(msg.valid), "cost": _finite(msg.cost),
            "terms": {n: _finite(v) for n, v in zip(names, terms)}, "missing": list(msg.missing)}
    return [View(f"/{key}/scene", "SceneUpdate", fm.SceneUpdate(entities=[entity]).encode()),
            View(f"/{key}/cost", "veg.view.GraphCost", json.dumps(cost).encode())]


def _iteration(fm, key: str, msg) -> list[View]:
    out = {"iteration": int(msg.iteration), "mean_cost": _finite(msg.mean_cost), "task": msg.task}
    return [View(f"/{key}/plot", "veg.view.Iteration", json.dumps(out).encode())]


CONVERTERS = {"veg.RGBDFrame": _rgbd, "veg.RobotState": _robot, "veg.HandKeypoints": _hands, "veg.ObjectDetections": _objects,
              "veg.GraphState": _graph, "veg.IterationReport": _iteration}


def has_views(schema: str) -> bool:
    """Whether messages of ``schema`` (``veg.RGBDFrame``) get Foxglove views."""
    return schema in CONVERTERS


def views_of(key: str, msg: Message, images: str = "raw") -> list[View]:
    """The Foxglove views of ``msg`` received on ``key`` (empty for a message without views);
    ``images``: the colour image as it is, or compressed ("jpeg", "png": smaller files)."""
    if images not in IMAGES:
        raise ValueError(f"images {images!r}: expected one of {', '.join(IMAGES)}")
    conv = CONVERTERS.get(type(msg).SCHEMA)
    if conv is None:
        return []
    return conv(_fm(), key, msg, images) if conv is _rgbd else conv(_fm(), key, msg)


def schema_record(schema: str) -> tuple[str, str, bytes]:
    """(name, encoding, data) of a view schema as MCAP registers it: the SDK's protobuf
    FileDescriptorSet for a Foxglove type, the JSON Schema for a JSON view."""
    if schema in JSON_SCHEMAS:
        return schema, "jsonschema", json.dumps(JSON_SCHEMAS[schema]).encode()
    s = getattr(_fm(), schema).get_schema()
    return s.name, s.encoding, bytes(s.data)
