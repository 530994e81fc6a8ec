"""Modules whose heavy parts (torch) are made at first use: importing a ``common`` module loads no C
library (``tests/common/test_imports.py``)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any


def lazy_getattr(module: dict[str, Any], names: Iterable[str], build: Callable[[], None]) -> Callable[[str], Any]:
    """A module ``__getattr__`` that runs ``build()`` (which puts ``names`` into ``module``, the module's
    ``globals()``) the first time one of ``names`` is asked for."""
    wanted = frozenset(names)

    def __getattr__(name: str) -> Any:
        if name in wanted:
            build()
            return module[name]
        raise AttributeError(f"module {module['__name__']!r} has no attribute {name!r}")

    return __getattr__
