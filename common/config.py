"""Dataclass settings <-> command-line flags.

Every service keeps its settings in a dataclass (``config.py``). :func:`add_dataclass_arguments`
turns its fields into ``--flags`` (help from ``field(metadata={"help": ...})``) and
:func:`dataclass_from_args` builds the dataclass back, so validation in ``__post_init__``
runs before any work starts, and a bad value fails with a message naming the flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, *, skip: tuple[str, ...] = ()) -> None:
    """One flag per field of ``cls`` (bool fields get ``--x/--no-x``; dict fields take JSON)."""
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(cls.__name__)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init or f.name.startswith("_"):
            continue
        tp = hints[f.name]
        origin = typing.get_origin(tp)
        default = f.default if f.default is not dataclasses.MISSING else (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        helptext = f.metadata.get("help", "") + (f" (default: {default})" if default not in (None, "", ()) else "")
        kw: dict[str, Any] = {"dest": f.name, "default": None, "help": helptext}
        if tp is bool:
            group.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **kw)
            continue
        if f.metadata.get("choices"):
            kw["choices"] = f.metadata["choices"]
        if tp in (int, float, str):
            kw["type"] = tp
        elif origin in (typing.Union, getattr(__import__("types"), "UnionType")):
            inner = [a for a in typing.get_args(tp) if a is not type(None)]
            kw["type"] = inner[0] if inner and inner[0] in (int, float, str) else str
        elif origin is tuple:
            args = [a for a in typing.get_args(tp) if a is not Ellipsis]
            kw["type"] = args[0] if args and args[0] in (int, float, str) else str
            kw["nargs"] = "+" if Ellipsis in typing.get_args(tp) else len(args)
        elif tp is dict or origin is dict:
            kw["type"] = _json_object
            kw["metavar"] = "JSON"
        else:
            continue
        group.add_argument(_flag(f.name), **kw)


def _json_object(s: str) -> dict:
    try:
        value = json.loads(s)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not JSON: {e}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("expected a JSON object")
    return value


def dataclass_from_args(cls: type[T], args: argparse.Namespace, base: T | None = None, **fixed: Any) -> T:
    """``cls`` from the flags that were given (others keep ``base``'s or the default values)."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    values = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
    for n, v in list(values.items()):
        if isinstance(v, list):
            values[n] = tuple(v)
    values.update(fixed)
    if base is not None:
        return dataclasses.replace(base, **values)  # type: ignore[type-var]
    return cls(**values)


def to_dict(obj: Any) -> dict[str, Any]:
    """A JSON-safe dict of a dataclass (for MCAP metadata and logs)."""
    d = dataclasses.asdict(obj)

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (str, int, float, bool)) or v is None:
            return v
        return str(v)

    return clean(d)


def to_metadata(obj: Any) -> dict[str, str]:
    """A dataclass as MCAP metadata: strings as they are, everything else as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in to_dict(obj).items()}
