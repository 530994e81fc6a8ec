"""The message envelope and its msgpack codec (the schemas are in :mod:`common.messages`).

Every message is a dataclass registered with :func:`message` under a schema name and
version, with a :class:`Header` (``stamp_ns``, ``frame_id``, ``seq``). On the wire a
message is one msgpack map::

    {"schema": "veg.RGBDFrame", "version": 1, "header": {...}, "fields": {...}}

numpy arrays travel as ``{"dtype": "<u2", "shape": [480, 640], "data": <bin>}``: never as
nested lists. msgspec writes and reads the msgpack: arrays are copied once, straight into
the payload, and decoded arrays are read-only views on the received bytes (no copy).

Decoding is strict: a malformed payload, another schema, an unknown version or a field
of the wrong type, dtype or shape raises :class:`DecodeError`, whose message names the
key, the schema and the field. Which field types a message may have is decided by
:mod:`common.fields`, the one walk over dataclass field types.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated, Any, Callable, ClassVar, TypeVar

import msgspec
import numpy as np

from common.fields import FieldType, Kind, fields_of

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
# msgspec does the msgpack work: encoding dataclasses natively (arrays through a hook), and
# decoding into typed wire structs generated once per class from common.fields, which check
# types, missing and unknown fields in C and hand every array's data over as a memoryview on
# the payload (no copy). A per-class builder then checks each array's dtype and shape and
# constructs the dataclasses, so their ``__post_init__`` checks run.


def _array_map(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": memoryview(a).cast("B") if a.size else b""}


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return _array_map(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode a {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


class _ArrayWire(msgspec.Struct, forbid_unknown_fields=True):
    dtype: str
    shape: list[Annotated[int, msgspec.Meta(ge=0)]]
    data: memoryview  # a view on the payload: numpy wraps it without a copy


class _Envelope(msgspec.Struct):
    schema: str
    version: int
    header: msgspec.Raw
    fields: msgspec.Raw


_ENVELOPE = msgspec.msgpack.Decoder(_Envelope)


class _FieldError(ValueError):
    def __init__(self, path: str, problem: str):
        self.path, self.problem = path, problem
        super().__init__(problem)


@dataclass
class _Plan:
    cls: type
    wire: Any  # the msgspec struct type of the class's wire map
    build: Callable[[Any, str, dict | None], Any]  # wire struct, path prefix, preset fields -> instance
    floats: tuple[str, ...]  # float fields: encoded as floats even when given ints
    names: tuple[str, ...]
    decoder: Any = None


_PLANS: dict[tuple[type, str], _Plan] = {}


def _wire_type(ft: FieldType, name: str) -> Any:
    k = ft.kind
    tp: Any
    if k is Kind.ARRAY:
        tp = _ArrayWire
    elif k is Kind.NESTED:
        tp = _plan(ft.cls).wire  # type: ignore[arg-type]
    elif k is Kind.LIST:
        tp = list[_wire_type(ft.items[0], name)]  # type: ignore[misc]
    elif k is Kind.DICT:
        tp = dict
    elif k is Kind.ANY:
        tp = Any
    elif k is Kind.TUPLE:  # msgpack has no tuples, a decoded one would come back as a list
        raise TypeError(f"message field {name} has an unsupported type {ft} (use list[...] or an array)")
    else:
        tp = ft.python_type
    return (tp | None) if ft.optional else tp


def _to_array(w: Any, spec: ArraySpec | None, path: str) -> np.ndarray:
    try:
        dtype = _dtype(w.dtype)
    except ValueError as err:
        raise _FieldError(path, str(err)) from None
    need = math.prod(w.shape) * dtype.itemsize
    if len(w.data) != need:
        raise _FieldError(path, f"array data has {len(w.data)} bytes, shape {tuple(w.shape)} of {dtype} needs {need}")
    a = np.frombuffer(w.data.toreadonly(), dtype=dtype).reshape(w.shape)  # read-only, also from a bytearray
    problem = spec.check(a) if spec is not None else None
    if problem:
        raise _FieldError(path, problem)
    return a


def _converter(ft: FieldType) -> Callable[[Any, str], Any] | None:
    """How a decoded wire value becomes the field's value (None: as it is)."""
    k = ft.kind
    if k is Kind.ARRAY:
        spec = ft.array
        return lambda w, path: _to_array(w, spec, path)
    if k is Kind.NESTED:
        build = _plan(ft.cls).build  # type: ignore[arg-type]
        return lambda w, path: build(w, path + ".", None)
    if k is Kind.LIST:
        item = _converter(ft.items[0])
        if item is None:
            return None
        return lambda v, path: [x if x is None else item(x, f"{path}[{i}]") for i, x in enumerate(v)]
    return None


def _plan(cls: type, skip: str = "") -> _Plan:
    plan = _PLANS.get((cls, skip))
    if plan is not None:
        return plan
    fields = [f for f in fields_of(cls) if f.name != skip]
    wire = msgspec.defstruct(f"{cls.__name__}Wire", [(f.name, _wire_type(f.type, f.name)) for f in fields], forbid_unknown_fields=True)
    parts = [(f.name, _converter(f.type)) for f in fields]

    def build(w: Any, path: str, preset: dict | None) -> Any:
        kwargs = dict(preset) if preset else {}
        for name, conv in parts:
            v = getattr(w, name)
            kwargs[name] = v if conv is None or v is None else conv(v, path + name)
        try:
            return cls(**kwargs)
        except (ValueError, TypeError) as err:  # __post_init__ checks
            raise _FieldError(path.rstrip(".") or "fields", str(err)) from None

    floats = tuple(f.name for f in fields if f.type.kind is Kind.FLOAT)
    plan = _PLANS[(cls, skip)] = _Plan(cls, wire, build, floats, tuple(f.name for f in fields))
    plan.decoder = msgspec.msgpack.Decoder(wire)
    return plan


def _wire_map(msg: Message) -> dict:
    plan = _plan(type(msg), "header")
    fields = {n: getattr(msg, n) for n in plan.names}
    for n in plan.floats:
        v = fields[n]
        if v is not None and type(v) is not float:
            fields[n] = float(v)
    return {"schema": msg.SCHEMA, "version": msg.VERSION, "header": msg.header, "fields": fields}


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``: the same bytes as ``msgpack.packb`` of the message map.

    Arrays are copied once, straight into the result.
    """
    wire = _wire_map(msg)
    try:
        return _ENCODER.encode(wire)
    except TypeError as e:
        raise TypeError(f"{type(msg).__name__}: {e}") from None


# msgspec's encode() starts from a small buffer and grows it while it writes (each growth may
# copy what was written so far: for a 1.5 MB frame that is a second copy of most of its pixels,
# on fresh memory), then shrinks it. A buffer kept per thread is written in place instead.
_LOCAL = threading.local()
KEEP_BUFFER_BYTES = 64 << 20  # a thread's buffer that grew past this (one huge message) is not kept


def encode_reused(msg: Message) -> bytearray:
    """The same bytes as :func:`encode`, written into this thread's reused buffer.

    The result is only valid until this thread's next call: hand it to something that copies it
    at once (a Zenoh ``put`` copies its payload before it returns), never keep it.
    """
    wire = _wire_map(msg)
    buf = getattr(_LOCAL, "buf", None)
    if buf is None or buf.__alloc__() > KEEP_BUFFER_BYTES:
        buf = _LOCAL.buf = bytearray()
    try:
        _ENCODER.encode_into(wire, buf)
    except TypeError as e:
        raise TypeError(f"{type(msg).__name__}: {e}") from None
    return buf


_AT = re.compile(r"^(.*?)(?: - at `\$(.*)`)?$", re.S)
_OBJECT_FIELD = re.compile(r"^Object (missing required|contains unknown) field `(.*)`$")


def _validation_error(e: msgspec.ValidationError, prefix: str) -> _FieldError:
    """msgspec's ``Expected `int`, got `str` - at `$.header.seq``` as a field path and a problem."""
    m = _AT.match(str(e))
    problem, where = (m.group(1), m.group(2) or "") if m else (str(e), "")
    path = where.lstrip(".")
    obj = _OBJECT_FIELD.match(problem)
    if obj:
        path = f"{path}.{obj.group(2)}" if path else obj.group(2)
        problem = "missing field" if obj.group(1).startswith("missing") else "unknown field"
    else:
        problem = problem.replace("Expected `float`", "expected a number").replace("Expected", "expected").replace("`", "")
    return _FieldError((prefix + path) if path else (prefix.rstrip(".") or "fields"), problem)


def decode(payload: bytes | memoryview, cls: type[M] | None = None, *, key: str | None = None) -> M:
    """Decode ``payload`` into ``cls`` (or into whatever registered schema it names)."""
    want = cls.SCHEMA if cls else None
    try:
        env = _ENVELOPE.decode(payload)
    except msgspec.ValidationError:
        raise DecodeError("payload is not a veg message map {schema, version, header, fields}", key=key, schema=want) from None
    except msgspec.DecodeError as e:
        raise DecodeError(f"payload is not msgpack: {e}", key=key, schema=want) from None
    if cls is None:
        cls = REGISTRY.get(env.schema)  # type: ignore[assignment]
        if cls is None:
            raise DecodeError("unknown schema", key=key, schema=str(env.schema))
    elif env.schema != cls.SCHEMA:
        raise DecodeError(f"schema is {env.schema!r}, expected {cls.SCHEMA!r}", key=key, schema=cls.SCHEMA)
    if env.version != cls.VERSION:
        raise DecodeError(f"version {env.version!r}, expected {cls.VERSION}", key=key, schema=cls.SCHEMA)
    hplan, plan = _plan(Header), _plan(cls, "header")
    try:
        try:
            hwire = hplan.decoder.decode(env.header)
        except msgspec.ValidationError as e:
            raise _validation_error(e, "header.") from None
        try:
            fwire = plan.decoder.decode(env.fields)
        except msgspec.ValidationError as e:
            raise _validation_error(e, "") from None
        header = hplan.build(hwire, "header.", None)
        msg = plan.build(fwire, "", {"header": header})
        msg.validate()
    except _FieldError as e:
        raise DecodeError(e.problem, key=key, schema=cls.SCHEMA, field=e.path) from None
    except msgspec.DecodeError as e:
        raise DecodeError(f"payload is not msgpack: {e}", key=key, schema=cls.SCHEMA) from None
    except ValueError as e:
        raise DecodeError(str(e), key=key, schema=cls.SCHEMA) from None
    return msg
