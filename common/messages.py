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
import math
import os
import struct
import threading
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

    def __post_init__(self) -> None:
        # np.dtype equality is much cheaper than dtype.name, which builds a string each time.
        object.__setattr__(self, "_allowed", None if self.dtypes is None else frozenset(np.dtype(d) for d in self.dtypes))

    def check(self, a: np.ndarray) -> str | None:
        if self._allowed is not None and a.dtype not in self._allowed:  # type: ignore[attr-defined]
            return f"dtype {a.dtype.name}, expected {' or '.join(self.dtypes or ())}"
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


# Array data of at least this many bytes is not copied into msgpack's buffer: it is packed as a
# placeholder and spliced in afterwards, in a bin32 header, exactly as msgpack would write it.
_SPLICE_MIN = 1 << 16
_PLACEHOLDER = b"\x00veg-splice:" + os.urandom(8)
_splice = threading.local()


def _pack_array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    data: Any = memoryview(a).cast("B") if a.size else b""
    if a.nbytes >= _SPLICE_MIN and getattr(_splice, "parts", None) is not None:
        _splice.parts.append(data)
        data = _PLACEHOLDER + len(_splice.parts).to_bytes(4, "big")
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": data}


_DTYPES: dict[str, np.dtype] = {}


def _dtype(name: Any) -> np.dtype:
    dt = _DTYPES.get(name) if isinstance(name, str) else None
    if dt is None:
        try:
            dt = np.dtype(name)
        except (TypeError, ValueError):
            raise ValueError(f"bad array dtype {name!r}") from None
        if dt.kind not in "biuf":
            raise ValueError(f"array dtype {dt} is not numeric")
        if len(_DTYPES) < 64:
            _DTYPES[name] = dt
    return dt


def _unpack_array(obj: Any) -> np.ndarray:
    if not isinstance(obj, dict) or len(obj) != 3 or "data" not in obj or "shape" not in obj or "dtype" not in obj:
        raise ValueError("expected an array map {dtype, shape, data}")
    dtype = _dtype(obj["dtype"])
    shape = obj["shape"]
    if type(shape) is not list or not all(type(n) is int and n >= 0 for n in shape):
        raise ValueError(f"bad array shape {shape!r}")
    data = obj["data"]
    if type(data) is not bytes and type(data) is not memoryview:
        raise ValueError("array data is not binary")
    if len(data) != math.prod(shape) * dtype.itemsize:
        raise ValueError(f"array data has {len(data)} bytes, shape {tuple(shape)} of {dtype} needs {math.prod(shape) * dtype.itemsize}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


# --------------------------------------------------------------------------- zero-copy reading
#
# msgpack-python copies every ``bin`` into a new bytes object. For large payloads (camera
# frames) a small reader below walks the msgpack map itself and returns each large ``bin``
# as a memoryview into the payload, so that numpy wraps the received bytes without a copy.
# Small payloads go through msgpack's C unpacker, which is faster for them.

ZERO_COPY_MIN = 256 * 1024  # payloads from this size are read without copying their bins
_BIG_BIN = 4096
_U8, _U16, _U32, _U64 = (struct.Struct(f">{c}").unpack_from for c in "BHIQ")
_I8, _I16, _I32, _I64 = (struct.Struct(f">{c}").unpack_from for c in "bhiq")
_F32, _F64 = struct.Struct(">f").unpack_from, struct.Struct(">d").unpack_from


def _read(buf: memoryview, i: int) -> tuple[Any, int]:
    b = buf[i]
    i += 1
    if b <= 0x7F:
        return b, i
    if b >= 0xE0:
        return b - 0x100, i
    if 0x80 <= b <= 0x8F:
        return _read_map(buf, i, b & 0x0F)
    if 0x90 <= b <= 0x9F:
        return _read_list(buf, i, b & 0x0F)
    if 0xA0 <= b <= 0xBF:
        n = b & 0x1F
        return str(buf[i:i + n], "utf-8"), i + n
    if b == 0xC0:
        return None, i
    if b == 0xC2:
        return False, i
    if b == 0xC3:
        return True, i
    if b in (0xC4, 0xC5, 0xC6, 0xD9, 0xDA, 0xDB):
        width = {0xC4: 1, 0xC5: 2, 0xC6: 4, 0xD9: 1, 0xDA: 2, 0xDB: 4}[b]
        n = (_U8, _U16, _U32)[width >> 1](buf, i)[0]
        i += width
        if i + n > len(buf):
            raise ValueError("truncated payload")
        chunk = buf[i:i + n]
        if b >= 0xD9:
            return str(chunk, "utf-8"), i + n
        return (chunk if n >= _BIG_BIN else bytes(chunk)), i + n
    if b == 0xCA:
        return _F32(buf, i)[0], i + 4
    if b == 0xCB:
        return _F64(buf, i)[0], i + 8
    if 0xCC <= b <= 0xCF:
        w = 1 << (b - 0xCC)
        return (_U8, _U16, _U32, _U64)[b - 0xCC](buf, i)[0], i + w
    if 0xD0 <= b <= 0xD3:
        w = 1 << (b - 0xD0)
        return (_I8, _I16, _I32, _I64)[b - 0xD0](buf, i)[0], i + w
    if b in (0xDC, 0xDD):
        n, i = (_U16(buf, i)[0], i + 2) if b == 0xDC else (_U32(buf, i)[0], i + 4)
        return _read_list(buf, i, n)
    if b in (0xDE, 0xDF):
        n, i = (_U16(buf, i)[0], i + 2) if b == 0xDE else (_U32(buf, i)[0], i + 4)
        return _read_map(buf, i, n)
    raise ValueError(f"unsupported msgpack type byte 0x{b:02x}")


def _read_map(buf: memoryview, i: int, n: int) -> tuple[dict, int]:
    out = {}
    for _ in range(n):
        k, i = _read(buf, i)
        if not isinstance(k, str):
            raise ValueError("map key is not a string")
        out[k], i = _read(buf, i)
    return out, i


def _read_list(buf: memoryview, i: int, n: int) -> tuple[list, int]:
    out = []
    for _ in range(n):
        v, i = _read(buf, i)
        out.append(v)
    return out, i


def unpack(payload: bytes | memoryview) -> Any:
    """msgpack-decode ``payload``; large bins come back as read-only memoryviews into it."""
    if len(payload) < ZERO_COPY_MIN:
        return msgpack.unpackb(payload, raw=False, strict_map_key=True)
    buf = memoryview(payload).toreadonly()
    try:
        obj, end = _read(buf, 0)
    except (IndexError, struct.error, UnicodeDecodeError) as e:
        raise ValueError(f"truncated or invalid payload: {e}") from None
    if end != len(buf):
        raise ValueError(f"{len(buf) - end} bytes of extra data after the message")
    return obj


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
#
# Each dataclass gets a plan, built once from its type hints: a list of
# (name, kind, detail). Encoding and decoding walk the plan, not typing's objects.

_ARRAY, _NESTED, _FLOAT, _EXACT, _LIST, _MAP, _ANY = range(7)


@dataclass
class _Entry:
    name: str
    kind: int
    detail: Any = None  # ArraySpec | _Plan | exact type | item _Entry
    optional: bool = False


@dataclass
class _Plan:
    cls: type
    entries: list[_Entry]


_PLANS: dict[type, _Plan] = {}


def _entry(name: str, tp: Any, f: dataclasses.Field | None) -> _Entry:
    spec = f.metadata.get("array") if f is not None else None
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        e = _entry(name, inner[0], f)
        e.optional = True
        return e
    if spec is not None or tp is np.ndarray:
        return _Entry(name, _ARRAY, spec)
    if dataclasses.is_dataclass(tp):
        return _Entry(name, _NESTED, _plan(tp))
    if tp is float:
        return _Entry(name, _FLOAT)
    if tp in (int, bool, str):
        return _Entry(name, _EXACT, tp)
    if origin is list:
        (item,) = typing.get_args(tp) or (Any,)
        return _Entry(name, _LIST, _entry(name, item, None))
    if tp is dict or origin is dict:
        return _Entry(name, _MAP)
    if tp is Any:
        return _Entry(name, _ANY)
    raise TypeError(f"message field {name} has an unsupported type {tp!r}")


def _plan(cls: type) -> _Plan:
    plan = _PLANS.get(cls)
    if plan is None:
        hints = typing.get_type_hints(cls)
        plan = _Plan(cls, [_entry(f.name, hints[f.name], f) for f in dataclasses.fields(cls) if f.init])
        _PLANS[cls] = plan
    return plan


def _wire(value: Any) -> Any:
    """A plain value for msgpack: numpy scalars and containers made plain."""
    if isinstance(value, np.ndarray):
        return _pack_array(value)
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _encode_plan(_plan(type(value)), value)
    if isinstance(value, (list, tuple)):
        return [_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _wire(v) for k, v in value.items()}
    return value


def _encode_plan(plan: _Plan, obj: Any, skip: str = "") -> dict:
    out = {}
    for e in plan.entries:
        if e.name == skip:
            continue
        v = getattr(obj, e.name)
        if v is None:
            out[e.name] = None
        elif e.kind == _ARRAY:
            out[e.name] = _pack_array(np.asarray(v))
        elif e.kind == _NESTED:
            out[e.name] = _encode_plan(e.detail, v)
        elif e.kind == _FLOAT:
            out[e.name] = float(v)
        elif e.kind == _EXACT:
            out[e.name] = v.item() if isinstance(v, np.generic) else v
        else:
            out[e.name] = _wire(v)
    return out


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``.

    Large arrays are copied once, straight into the result (msgpack's own buffer would copy
    them twice); the bytes are the same as ``msgpack.packb`` of the message map.
    """
    plan = _plan(type(msg))
    _splice.parts = parts = []
    try:
        wire = {"schema": msg.SCHEMA, "version": msg.VERSION, "header": _encode_plan(_plan(Header), msg.header), "fields": _encode_plan(plan, msg, skip="header")}
    finally:
        _splice.parts = None
    packed = msgpack.packb(wire, use_bin_type=True)
    if not parts:
        return packed
    marker = b"\xc4" + bytes([len(_PLACEHOLDER) + 4]) + _PLACEHOLDER  # the placeholder as packed: bin8
    chunks: list[Any] = []
    start = 0
    for i, data in enumerate(parts, 1):
        at = packed.index(marker + i.to_bytes(4, "big"), start)
        chunks += [packed[start:at], b"\xc6" + data.nbytes.to_bytes(4, "big"), data]
        start = at + len(marker) + 4
    chunks.append(packed[start:])
    return b"".join(chunks)


class _FieldError(ValueError):
    def __init__(self, path: str, problem: str):
        self.path, self.problem = path, problem
        super().__init__(problem)


def _value(e: _Entry, value: Any, path: str) -> Any:
    if value is None:
        if e.optional:
            return None
        raise _FieldError(path, "is nil")
    k = e.kind
    if k == _ARRAY:
        try:
            a = _unpack_array(value)
        except ValueError as err:
            raise _FieldError(path, str(err)) from None
        problem = e.detail.check(a) if e.detail is not None else None
        if problem:
            raise _FieldError(path, problem)
        return a
    if k == _NESTED:
        return _decode_plan(e.detail, value, path + ".")
    if k == _FLOAT:
        if type(value) is float or (type(value) is int):
            return float(value)
        raise _FieldError(path, f"expected a number, got {type(value).__name__}")
    if k == _EXACT:
        if type(value) is not e.detail:
            raise _FieldError(path, f"expected {e.detail.__name__}, got {type(value).__name__}")
        return value
    if k == _LIST:
        if not isinstance(value, list):
            raise _FieldError(path, f"expected a list, got {type(value).__name__}")
        return [_value(e.detail, v, f"{path}[{i}]") for i, v in enumerate(value)]
    if k == _MAP:
        if not isinstance(value, dict):
            raise _FieldError(path, f"expected a map, got {type(value).__name__}")
        return value
    return value


def _decode_plan(plan: _Plan, obj: Any, path: str, preset: dict[str, Any] | None = None) -> Any:
    if not isinstance(obj, dict):
        raise _FieldError(path.rstrip(".") or "fields", f"expected a map, got {type(obj).__name__}")
    kwargs = dict(preset) if preset else {}
    n = len(kwargs)
    for e in plan.entries:
        if e.name in kwargs:
            continue
        try:
            v = obj[e.name]
        except KeyError:
            raise _FieldError(path + e.name, "missing field") from None
        kwargs[e.name] = _value(e, v, path + e.name)
    if len(kwargs) - n != len(obj):
        extra = sorted(set(obj) - set(kwargs))
        raise _FieldError(path + str(extra[0]), "unknown field")
    try:
        return plan.cls(**kwargs)
    except (ValueError, TypeError) as err:  # __post_init__ checks of nested parts
        raise _FieldError(path.rstrip(".") or "fields", str(err)) from None


def decode(payload: bytes | memoryview, cls: type[M] | None = None, *, key: str | None = None) -> M:
    """Decode ``payload`` into ``cls`` (or into whatever registered schema it names)."""
    want = cls.SCHEMA if cls else None
    try:
        obj = unpack(payload)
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
        header = _decode_plan(_plan(Header), obj["header"], "header.")
        msg = _decode_plan(_plan(cls), obj["fields"], "", preset={"header": header})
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


@message("veg.RobotState", 2)
class RobotState(Message):
    """The robot after a reset or step. ``applied``: the action the simulator actually applied
    (after every limit); ``clamps``: the limits that changed it (empty: applied as commanded)."""

    t: int = 0
    joint_positions: np.ndarray = array("float64", (None,))
    ee_position: np.ndarray = array("float64", (3,), default_factory=lambda: np.zeros(3))
    ee_quaternion: np.ndarray = array("float64", (4,), default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    ee_yaw: float = 0.0
    ee_tilt: float = 0.0
    gripper: float = 0.08  # finger opening, m
    clamped: bool = False
    applied: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))
    clamps: list[str] = field(default_factory=list)


@message("veg.Action")
class Action(Message):
    """A 4-D action: Δxyz in metres plus yaw, gripper or tilt (see ``common.tasks.ActionSpace``)."""

    u: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))


@message("veg.GroundTruth", 2)
class GroundTruth(Message):
    """Simulator ground truth: for evaluation and named oracle ablations only, never for perception.

    ``aperture``: the hand's thumb-index tip distance or the robot's finger opening (m);
    ``grasped``/``grasping``: whether, and which object, the hand or gripper holds.
    """

    object_names: list[str] = field(default_factory=list)
    object_poses: np.ndarray = array("float64", (None, 7), default_factory=lambda: np.zeros((0, 7)))
    keypoint_names: list[str] = field(default_factory=list)
    keypoints: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    aperture: float = 0.0
    grasped: bool = False
    grasping: str = ""

    def validate(self) -> None:
        if len(self.object_names) != len(self.object_poses):
            raise ValueError(f"{len(self.object_names)} object names for {len(self.object_poses)} poses")
        if len(self.keypoint_names) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(self.keypoints)} keypoints")


@message("veg.Episode", 2)
class Episode(Message):
    """An episode event from the simulator: ``reset`` or ``end`` of an episode, with its settings.

    ``step_s``: simulated seconds per step; ``fps``: camera rate of the frames (0: one per
    step). Frames stamped ``reset stamp + k * step_s`` are step-aligned (after step k).
    """

    event: str = "reset"
    task: str = ""
    seed: int = 0
    variation: dict = field(default_factory=dict)
    success: bool = False
    step_s: float = 0.4
    fps: float = 0.0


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


@message("veg.HandState")
class HandState(Message):
    """The simulated demonstrator's hand after a step: simulator ground truth, for evaluation only."""

    t: int = 0
    keypoint_names: list[str] = field(default_factory=list)
    keypoints: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    aperture: float = 0.0
    grasping: str = ""

    def validate(self) -> None:
        if len(self.keypoint_names) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(self.keypoints)} keypoints")


@message("veg.RenderRequest")
class RenderRequest(Message):
    camera: str = "front"


@message("veg.EpisodeStatus")
class EpisodeStatus(Message):
    """Where the simulator's episode stands."""

    task: str = ""
    rig: str = ""
    t: int = 0
    episode_length: int = 0
    done: bool = False
    success: bool = False
    cameras: list[str] = field(default_factory=list)


@message("veg.IterationReport")
class IterationReport(Message):
    """One policy update of the controller: what it cost and how it stepped."""

    task: str = ""
    algorithm: str = ""
    cost_name: str = ""
    iteration: int = 0
    mean_cost: float = 0.0
    step_mult: float = 0.0


# --------------------------------------------------------------------------- perception


@message("veg.DescriptorImage")
class DescriptorImage(Message):
    """Dense per-pixel descriptors of one camera frame (services/descriptors).

    The header is the source frame's (stamp, frame_id, seq), so a consumer pairs it with that
    frame's depth; ``calibration`` is the frame's (K, pose) for lifting matched pixels.
    ``data`` is (H, W, D) at the frame's resolution; ``model`` names the model file (the first 12
    hex digits of its sha256).
    """

    data: np.ndarray = array(("float16", "float32"), (None, None, None), default_factory=lambda: np.zeros((0, 0, 3), np.float16))
    calibration: CameraCalibration = field(default_factory=CameraCalibration)
    model: str = ""

    def validate(self) -> None:
        h, w = self.data.shape[:2]
        if self.calibration.width and (self.calibration.width, self.calibration.height) != (w, h):
            raise ValueError(f"data is {w}x{h} but the calibration says {self.calibration.width}x{self.calibration.height}")
