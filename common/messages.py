"""Typed messages and their msgpack codec.

Every message is a dataclass registered under a schema name and version, with a
:class:`Header` (``stamp_ns``, ``frame_id``, ``seq``). On the wire a message is one
msgpack map::

    {"schema": "veg.RGBDFrame", "version": 1, "header": {...}, "fields": {...}}

numpy arrays travel as ``{"dtype": "<u2", "shape": [480, 640], "data": <bin>}``: never as
nested lists. Decoding makes one copy (msgpack's ``bin`` to ``bytes``) and wraps the
bytes with :func:`numpy.frombuffer`, so decoded arrays are read-only views.

Decoding is strict: a malformed payload, another schema, an unknown version or a field
of the wrong type, dtype or shape raises :class:`DecodeError`, whose message names the
key, the schema and the field.

Field names follow Foxglove's where a Foxglove type exists (``RawImage``: ``width``,
``height``, ``encoding``, ``step``, ``data``; ``CameraCalibration``: ``K``, ``D``,
``R``, ``P``, ``distortion_model``; ``frame_id``), so a Foxglove view is a mechanical
step later.
"""

from __future__ import annotations

import dataclasses
import time
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

ENCODING_PREFIX = "application/msgpack"


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected schema."""

    def __init__(self, problem: str, *, key: str | None = None, schema: str | None = None, field: str | None = None):
        self.problem, self.key, self.schema, self.field = problem, key, schema, field
        where = ", ".join(
            f"{name} {value!r}" for name, value in (("key", key), ("schema", schema), ("field", field)) if value
        )
        super().__init__(f"{problem} ({where})" if where else problem)


# --------------------------------------------------------------------------- arrays


@dataclass(frozen=True)
class ArraySpec:
    """What an array field accepts: dtypes (``None`` = any numeric) and shape (``None`` = any size)."""

    dtypes: tuple[str, ...] | None
    shape: tuple[int | None, ...] | None

    def check(self, a: np.ndarray) -> str | None:
        if self.dtypes is not None and a.dtype.name not in self.dtypes:
            return f"dtype {a.dtype.name}, expected {' or '.join(self.dtypes)}"
        if self.dtypes is None and a.dtype.kind not in "biuf":
            return f"dtype {a.dtype.name}, expected a numeric dtype"
        if self.shape is not None:
            if a.ndim != len(self.shape) or any(s is not None and s != n for s, n in zip(self.shape, a.shape)):
                want = "(" + ", ".join("*" if s is None else str(s) for s in self.shape) + ")"
                return f"shape {a.shape}, expected {want}"
        return None


def array(dtype: str | tuple[str, ...] | None = None, shape: tuple[int | None, ...] | None = None, **kw: Any) -> Any:
    """A dataclass field holding an ndarray of the given dtype(s) and shape (``None`` = any)."""
    dtypes = (dtype,) if isinstance(dtype, str) else dtype
    kw.setdefault("default_factory", lambda: np.zeros([0 if s is None else s for s in (shape or (0,))], dtype=(dtypes or ("float64",))[0]))
    return field(metadata={"array": ArraySpec(dtypes, shape)}, **kw)


def _pack_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": memoryview(a).cast("B") if a.size else b""}


def _unpack_array(obj: Any) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"dtype", "shape", "data"}:
        raise ValueError("expected an array map {dtype, shape, data}")
    dtype = np.dtype(obj["dtype"])
    if dtype.kind not in "biuf":
        raise ValueError(f"array dtype {dtype} is not numeric")
    shape = obj["shape"]
    if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ValueError(f"bad array shape {shape!r}")
    data = obj["data"]
    if not isinstance(data, bytes):
        raise ValueError("array data is not binary")
    count = int(np.prod(shape)) if shape else 1
    if len(data) != count * dtype.itemsize:
        raise ValueError(f"array data has {len(data)} bytes, shape {tuple(shape)} of {dtype} needs {count * dtype.itemsize}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


# --------------------------------------------------------------------------- messages


@dataclass
class Header:
    stamp_ns: int = 0
    frame_id: str = ""
    seq: int = 0

    @classmethod
    def now(cls, frame_id: str = "", seq: int = 0) -> "Header":
        return cls(time.time_ns(), frame_id, seq)


@dataclass
class Message:
    """Base of every message: a header plus the subclass's fields."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    header: Header = field(default_factory=Header)

    def validate(self) -> None:
        """Cross-field checks; raise ValueError naming the field. Called after decoding."""

    @classmethod
    def encoding(cls) -> str:
        """The Zenoh encoding string: ``application/msgpack;<schema>/<version>``."""
        return f"{ENCODING_PREFIX};{cls.SCHEMA}/{cls.VERSION}"


M = TypeVar("M", bound=Message)
REGISTRY: dict[str, type[Message]] = {}


def message(schema: str, version: int = 1):
    """Class decorator: make ``cls`` a dataclass message registered under ``schema``."""

    def wrap(cls: type[M]) -> type[M]:
        cls = dataclass(cls)
        if schema in REGISTRY and REGISTRY[schema] is not cls:
            raise ValueError(f"schema {schema!r} registered twice")
        cls.SCHEMA, cls.VERSION = schema, version
        REGISTRY[schema] = cls
        return cls

    return wrap


def schema_of_encoding(encoding: str) -> tuple[str, int] | None:
    """``("veg.RGBDFrame", 1)`` from ``application/msgpack;veg.RGBDFrame/1``; None for other encodings."""
    prefix, _, schema = str(encoding).partition(";")
    if prefix != ENCODING_PREFIX or "/" not in schema:
        return None
    name, _, version = schema.rpartition("/")
    return (name, int(version)) if version.isdigit() else None


# --------------------------------------------------------------------------- codec


def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return _pack_array(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_wire(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    return value


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``."""
    body = {f.name: _to_wire(getattr(msg, f.name)) for f in dataclasses.fields(msg) if f.name != "header"}
    return msgpack.packb(
        {"schema": msg.SCHEMA, "version": msg.VERSION, "header": _to_wire(msg.header), "fields": body},
        use_bin_type=True,
    )


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _from_wire(tp: Any, f: dataclasses.Field | None, value: Any, path: str) -> Any:
    spec: ArraySpec | None = f.metadata.get("array") if f is not None else None
    if spec is not None or tp is np.ndarray:
        a = _unpack_array(value)
        problem = spec.check(a) if spec else None
        if problem:
            raise ValueError(problem)
        return a
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _from_wire(inner[0], f, value, path)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path + ".")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"expected a number, got {type(value).__name__}")
        return float(value)
    if tp is int or tp is bool or tp is str:
        if type(value) is not tp:
            raise ValueError(f"expected {tp.__name__}, got {type(value).__name__}")
        return value
    if origin is list:
        (item,) = typing.get_args(tp) or (Any,)
        if not isinstance(value, list):
            raise ValueError(f"expected a list, got {type(value).__name__}")
        return [_from_wire(item, None, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ValueError(f"expected a map, got {type(value).__name__}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"message field {path} has an unsupported type {tp!r}")


class _FieldError(ValueError):
    def __init__(self, path: str, problem: str):
        self.path, self.problem = path, problem
        super().__init__(problem)


def _build(cls: type, obj: Any, path: str, preset: dict[str, Any] | None = None) -> Any:
    if not isinstance(obj, dict):
        raise _FieldError(path or "fields", f"expected a map, got {type(obj).__name__}")
    hints = _hints(cls)
    kwargs = dict(preset or {})
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name not in kwargs}
    unknown = set(obj) - set(fields)
    if unknown:
        raise _FieldError(f"{path}{sorted(unknown)[0]}", "unknown field")
    for name, f in fields.items():
        sub = f"{path}{name}"
        if name not in obj:
            raise _FieldError(sub, "missing field")
        try:
            kwargs[name] = _from_wire(hints[name], f, obj[name], sub)
        except _FieldError:
            raise
        except (ValueError, TypeError) as e:
            raise _FieldError(sub, str(e)) from None
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as e:  # __post_init__ checks of nested parts
        raise _FieldError(path.rstrip(".") or "fields", str(e)) from None


def peek_schema(payload: bytes | memoryview) -> str:
    """The schema name a payload claims, without decoding its fields (DecodeError if unreadable)."""
    try:
        obj = msgpack.unpackb(payload, raw=False)
        return str(obj["schema"])
    except Exception as e:  # noqa: BLE001 - anything unreadable is a decode error
        raise DecodeError(f"unreadable payload: {e}") from None


def decode(payload: bytes | memoryview, cls: type[M] | None = None, *, key: str | None = None) -> M:
    """Decode ``payload`` into ``cls`` (or into whatever registered schema it names)."""
    want = cls.SCHEMA if cls else None
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as e:  # noqa: BLE001 - msgpack raises several types
        raise DecodeError(f"payload is not msgpack: {e}", key=key, schema=want) from None
    if not isinstance(obj, dict) or not {"schema", "version", "header", "fields"} <= set(obj):
        raise DecodeError("payload is not a veg message map {schema, version, header, fields}", key=key, schema=want)
    schema = obj["schema"]
    if cls is None:
        cls = REGISTRY.get(schema)  # type: ignore[assignment]
        if cls is None:
            raise DecodeError("unknown schema", key=key, schema=str(schema))
    elif schema != cls.SCHEMA:
        raise DecodeError(f"schema is {schema!r}, expected {cls.SCHEMA!r}", key=key, schema=cls.SCHEMA)
    if obj["version"] != cls.VERSION:
        raise DecodeError(f"version {obj['version']!r}, expected {cls.VERSION}", key=key, schema=cls.SCHEMA)
    try:
        header = _build(Header, obj["header"], "header.")
        msg = _build(cls, obj["fields"], "", preset={"header": header})
        msg.validate()
    except _FieldError as e:
        raise DecodeError(e.problem, key=key, schema=cls.SCHEMA, field=e.path) from None
    except ValueError as e:
        raise DecodeError(str(e), key=key, schema=cls.SCHEMA) from None
    return msg


# --------------------------------------------------------------------------- Foxglove-shaped parts

IMAGE_ENCODINGS = {"rgb8": ("uint8", 3), "bgr8": ("uint8", 3), "mono8": ("uint8", 1), "16UC1": ("uint16", 1), "32FC1": ("float32", 1)}


@dataclass
class RawImage:
    """An uncompressed image (Foxglove ``RawImage`` minus timestamp/frame_id, which the header holds)."""

    width: int = 0
    height: int = 0
    encoding: str = "rgb8"
    step: int = 0
    data: np.ndarray = array(("uint8", "uint16", "float32"), None, default_factory=lambda: np.zeros((0, 0, 3), np.uint8))

    def __post_init__(self) -> None:
        if self.encoding not in IMAGE_ENCODINGS:
            raise ValueError(f"encoding {self.encoding!r}, expected one of {', '.join(IMAGE_ENCODINGS)}")
        dtype, channels = IMAGE_ENCODINGS[self.encoding]
        d = self.data
        want = (self.height, self.width) if channels == 1 else (self.height, self.width, channels)
        if d.dtype.name != dtype or d.shape != want:
            raise ValueError(f"data is {d.dtype.name}{d.shape}, encoding {self.encoding} at {self.width}x{self.height} needs {dtype}{want}")
        if self.step != self.width * channels * np.dtype(dtype).itemsize:
            raise ValueError(f"step {self.step} does not match width {self.width} of {self.encoding}")

    @classmethod
    def of(cls, data: np.ndarray, encoding: str) -> "RawImage":
        """Wrap ``data`` (H, W[, C]) as an image of ``encoding``; step is that of a packed row."""
        h, w = data.shape[:2]
        channels = data.shape[2] if data.ndim == 3 else 1
        return cls(width=w, height=h, encoding=encoding, step=w * channels * data.itemsize, data=data)


@dataclass
class CameraCalibration:
    """Pinhole intrinsics (Foxglove ``CameraCalibration``) plus the camera's pose in the world frame.

    ``pose`` is the 4x4 transform from camera to world (the table frame), camera axes in
    OpenCV convention: x right, y down, z forward.
    """

    width: int = 0
    height: int = 0
    distortion_model: str = "plumb_bob"
    D: np.ndarray = array("float64", (None,))
    K: np.ndarray = array("float64", (3, 3), default_factory=lambda: np.eye(3))
    R: np.ndarray = array("float64", (3, 3), default_factory=lambda: np.eye(3))
    P: np.ndarray = array("float64", (3, 4), default_factory=lambda: np.eye(3, 4))
    pose: np.ndarray = array("float64", (4, 4), default_factory=lambda: np.eye(4))

    @classmethod
    def pinhole(cls, K: np.ndarray, width: int, height: int, pose: np.ndarray | None = None) -> "CameraCalibration":
        K = np.asarray(K, dtype=np.float64)
        P = np.hstack([K, np.zeros((3, 1))])
        return cls(width=width, height=height, D=np.zeros(5), K=K, R=np.eye(3), P=P, pose=np.eye(4) if pose is None else np.asarray(pose, np.float64))


# --------------------------------------------------------------------------- the first stage's messages


@message("veg.RGBDFrame")
class RGBDFrame(Message):
    """One aligned colour + depth frame with its calibration. Depth in metres = value * depth_scale."""

    color: RawImage = field(default_factory=RawImage)
    depth: RawImage = field(default_factory=lambda: RawImage(encoding="16UC1", data=np.zeros((0, 0), np.uint16)))
    depth_scale: float = 0.001
    calibration: CameraCalibration = field(default_factory=CameraCalibration)

    def validate(self) -> None:
        if (self.color.width, self.color.height) != (self.depth.width, self.depth.height):
            raise ValueError(f"color is {self.color.width}x{self.color.height} but depth is {self.depth.width}x{self.depth.height}")
        if self.depth.encoding not in ("16UC1", "32FC1"):
            raise ValueError(f"depth encoding {self.depth.encoding!r}, expected 16UC1 or 32FC1")
        if not self.depth_scale > 0:
            raise ValueError(f"depth_scale {self.depth_scale} must be positive")

    def depth_m(self) -> np.ndarray:
        """Depth in metres as float32."""
        return self.depth.data.astype(np.float32) * np.float32(self.depth_scale)


@message("veg.RobotState")
class RobotState(Message):
    t: int = 0
    joint_positions: np.ndarray = array("float64", (None,))
    ee_position: np.ndarray = array("float64", (3,), default_factory=lambda: np.zeros(3))
    ee_quaternion: np.ndarray = array("float64", (4,), default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    ee_yaw: float = 0.0
    gripper: float = 1.0
    clamped: bool = False


@message("veg.Action")
class Action(Message):
    """A 4-D action: Δxyz in metres plus yaw, gripper or tilt (see ``common.tasks.ActionSpace``)."""

    u: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))


@message("veg.GroundTruth")
class GroundTruth(Message):
    """Simulator ground truth: for evaluation and named oracle ablations only, never for perception."""

    object_names: list[str] = field(default_factory=list)
    object_poses: np.ndarray = array("float64", (None, 7), default_factory=lambda: np.zeros((0, 7)))
    keypoint_names: list[str] = field(default_factory=list)
    keypoints: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))

    def validate(self) -> None:
        if len(self.object_names) != len(self.object_poses):
            raise ValueError(f"{len(self.object_names)} object names for {len(self.object_poses)} poses")
        if len(self.keypoint_names) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(self.keypoints)} keypoints")


@message("veg.Episode")
class Episode(Message):
    """An episode event from the simulator: ``reset`` or ``end`` of an episode, with its settings."""

    event: str = "reset"
    task: str = ""
    seed: int = 0
    variation: dict = field(default_factory=dict)
    success: bool = False


@message("veg.ResetRequest")
class ResetRequest(Message):
    task: str = ""
    seed: int = 0
    variation: dict = field(default_factory=dict)


@message("veg.StepRequest")
class StepRequest(Message):
    u: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))


@message("veg.RpcError")
class RpcError(Message):
    """The reply of a procedure that failed: the error's type and message."""

    kind: str = ""
    text: str = ""


@message("veg.Empty")
class Empty(Message):
    """A request or reply with no fields."""
