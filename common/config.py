"""Dataclass settings <-> command-line flags.

Every service keeps its settings in a dataclass (``config.py``). :func:`add_dataclass_arguments`
turns its fields into ``--flags`` (help from ``field(metadata={"help": ...})``) and
:func:`dataclass_from_args` builds the dataclass back, so validation in ``__post_init__``
runs before any work starts, and a bad value fails with a message naming the flag.
:func:`parse` is the one parse step of every command: flags -> configs, or exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from collections.abc import Callable
from typing import Any, TypeVar

from common import keys

from common.fields import Kind, fields_of

T = TypeVar("T")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type, *, skip: tuple[str, ...] = ()) -> None:
    """One flag per field of ``cls`` (bool fields get ``--x/--no-x``; tuples take several values;
    dict fields take JSON). A field of a type no flag can carry raises TypeError naming it."""
    group = parser.add_argument_group(cls.__name__)
    for f in fields_of(cls):
        if f.name in skip or f.name.startswith("_"):
            continue
        ft = f.type
        default = f.default()
        default = None if default is dataclasses.MISSING else default
        helptext = f.metadata.get("help", "") + (f" (default: {default})" if default not in (None, "", ()) else "")
        helptext = helptext.replace("%", "%%")  # argparse formats help with %: "seq % replicas" must stay text
        kw: dict[str, Any] = {"dest": f.name, "default": None, "help": helptext}
        if ft.kind is Kind.BOOL:
            group.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **kw)
            continue
        if f.metadata.get("choices"):
            kw["choices"] = f.metadata["choices"]
        if ft.kind in _FLAG_TYPES:
            kw["type"] = _FLAG_TYPES[ft.kind]
        elif ft.kind is Kind.TUPLE and ft.items and len({i.kind for i in ft.items}) == 1 and ft.items[0].kind in _FLAG_TYPES and not ft.items[0].optional:
            kw["type"] = _FLAG_TYPES[ft.items[0].kind]
            kw["nargs"] = "+" if ft.variadic else len(ft.items)
        elif ft.kind is Kind.DICT:
            kw["type"] = _json_object
            kw["metavar"] = "JSON"
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: no command-line flag for a field of type {ft}")
        group.add_argument(_flag(f.name), **kw)


_FLAG_TYPES = {Kind.INT: int, Kind.FLOAT: float, Kind.STR: str}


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
    values = {}
    for f in fields_of(cls):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = tuple(v) if f.type.kind is Kind.TUPLE and isinstance(v, list) else v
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


def parse(parser: argparse.ArgumentParser, argv: list[str] | None, build: Callable[[argparse.Namespace], T] | None = None) -> tuple[argparse.Namespace, T]:
    """Parse ``argv``, check the common flags, then ``build(args)`` (the configs, and whatever must be
    checked before work: a source folder, a task name); returns ``(args, build(args))``.

    Any ValueError or OSError on the way (a ``__post_init__`` naming the field, a missing file) is
    ``parser.error``: one line naming the problem, exit status 2, before the runtime starts.
    Sets ``args.rig`` (``--rig``, else ``VEG_RIG``, else ``robot``), ``args.rig_given`` (whether
    ``--rig`` was on the command line) and ``args.bus_config`` where the parser has those flags.
    """
    args = parser.parse_args(argv)
    try:
        if hasattr(args, "rig"):
            args.rig_given = args.rig is not None
            if args.rig is None:
                args.rig = os.environ.get("VEG_RIG", "robot")
            keys.check_rig(args.rig)
        if getattr(args, "instance", None) is not None:
            keys.alive(args.rig, "x", args.instance)
        if hasattr(args, "bus_port"):
            from common.bus_config import BusConfig

            args.bus_config = BusConfig.from_args(args)
        built = build(args) if build is not None else None
    except (ValueError, OSError) as e:
        parser.error(str(e))
    return args, built  # type: ignore[return-value]
