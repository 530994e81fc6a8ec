"""The one walk over dataclass field types.

Messages, settings and scene variations are dataclasses; four places need to know what
type each field has: the codec's per-class plans (:mod:`common.codec`), the JSON Schema of
a recording's channels (:func:`common.recording.schema.json_schema`), the command-line flags
(:mod:`common.config`) and the nested ``key=value`` overrides of the simulator's scene
(:mod:`services.sim.config`). Each asks :func:`fields_of` and gets a :class:`FieldType`
per field; a type this module does not know raises :class:`TypeError` naming the class and
the field, so no consumer can skip a field silently.

Known types: ``bool``, ``int``, ``float``, ``str``, a numpy array (``np.ndarray``, with an
:class:`~common.codec.ArraySpec` in ``field(metadata={"array": ...})``), a nested dataclass,
``list[X]``, ``tuple[X, ...]`` / ``tuple[X, Y, Z]``, ``dict`` / ``dict[K, V]``, ``Any``,
and any of these ``| None``. Other unions, sets, bytes, enums and plain classes raise.

Importing this module imports neither numpy nor anything else heavy.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from dataclasses import dataclass
from typing import Any


class Kind(enum.Enum):
    BOOL = "bool"
    INT = "int"
    FLOAT = "float"
    STR = "str"
    ARRAY = "array"
    NESTED = "nested"
    LIST = "list"
    TUPLE = "tuple"
    DICT = "dict"
    ANY = "any"


SCALARS = {bool: Kind.BOOL, int: Kind.INT, float: Kind.FLOAT, str: Kind.STR}
PYTHON_TYPE = {kind: tp for tp, kind in SCALARS.items()}


@dataclass(frozen=True)
class FieldType:
    """What one field (or one item of a list or tuple) holds."""

    kind: Kind
    optional: bool = False  # ``X | None``
    array: Any = None  # ARRAY: the field's ArraySpec, or None for any dtype and shape
    cls: type | None = None  # NESTED: the dataclass
    items: tuple["FieldType", ...] = ()  # LIST: (item,); TUPLE: one per position, or (item,) if variadic
    variadic: bool = False  # TUPLE: ``tuple[X, ...]``
    text: str = ""  # the annotation as written, for messages

    @property
    def python_type(self) -> type | None:
        """``bool``/``int``/``float``/``str`` for the scalar kinds, else None."""
        return PYTHON_TYPE.get(self.kind)

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class Field:
    """One ``init`` field of a dataclass and its walked type."""

    name: str
    type: FieldType
    field: dataclasses.Field

    @property
    def metadata(self) -> typing.Mapping[str, Any]:
        return self.field.metadata

    def default(self) -> Any:
        """The default value (a fresh one for ``default_factory``); ``dataclasses.MISSING`` if none."""
        f = self.field
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            return f.default_factory()  # type: ignore[misc]
        return dataclasses.MISSING


def _is_ndarray(tp: Any) -> bool:
    # Without importing numpy: this module is imported by light modules (settings, the CLI).
    return isinstance(tp, type) and tp.__name__ == "ndarray" and tp.__module__ == "numpy"


def _text(tp: Any) -> str:
    return tp.__name__ if isinstance(tp, type) and not typing.get_args(tp) else str(tp).replace("typing.", "")


def field_type(tp: Any, f: dataclasses.Field | None = None, *, where: str = "") -> FieldType:
    """The :class:`FieldType` of annotation ``tp`` (``f``: the dataclass field, for array metadata).

    Raises TypeError naming ``where`` for a type outside the known set.
    """
    text = _text(tp)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(inner) != 1 or len(typing.get_args(tp)) != 2:
            raise TypeError(f"{where or 'field'} has an unsupported type {text} (only X | None unions are supported)")
        return dataclasses.replace(field_type(inner[0], f, where=where), optional=True, text=text)
    spec = f.metadata.get("array") if f is not None else None
    if spec is not None or _is_ndarray(tp):
        return FieldType(Kind.ARRAY, array=spec, text=text)
    if tp in SCALARS:
        return FieldType(SCALARS[tp], text=text)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return FieldType(Kind.NESTED, cls=tp, text=text)
    if tp is list or origin is list:
        args = typing.get_args(tp) or (Any,)
        return FieldType(Kind.LIST, items=(field_type(args[0], where=f"{where}[]"),), text=text)
    if tp is tuple or origin is tuple:
        args = typing.get_args(tp) or (Any, Ellipsis)
        if args == ((),):  # tuple[()]
            return FieldType(Kind.TUPLE, text=text)
        variadic = len(args) == 2 and args[1] is Ellipsis
        if Ellipsis in args and not variadic:
            raise TypeError(f"{where or 'field'} has an unsupported type {text}")
        items = tuple(field_type(a, where=f"{where}[{i}]") for i, a in enumerate(args[:1] if variadic else args))
        return FieldType(Kind.TUPLE, items=items, variadic=variadic, text=text)
    if tp is dict or origin is dict:
        return FieldType(Kind.DICT, text=text)
    if tp is Any:
        return FieldType(Kind.ANY, text=text)
    raise TypeError(f"{where or 'field'} has an unsupported type {text}")


_CACHE: dict[type, tuple[Field, ...]] = {}


def fields_of(cls: type) -> tuple[Field, ...]:
    """The ``init`` fields of dataclass ``cls`` with their types, in definition order (cached)."""
    out = _CACHE.get(cls)
    if out is None:
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            raise TypeError(f"{cls!r} is not a dataclass")
        hints = typing.get_type_hints(cls)
        out = tuple(
            Field(f.name, field_type(hints[f.name], f, where=f"{cls.__name__}.{f.name}"), f)
            for f in dataclasses.fields(cls)
            if f.init
        )
        _CACHE[cls] = out
    return out
