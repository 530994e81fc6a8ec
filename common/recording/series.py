"""A recording is a *series*: ``r.mcap``, then ``r.1.mcap``, ``r.2.mcap`` ... written by a
recorder that was restarted (a recording is never truncated). This module names its files;
``reader.read_series`` and ``info.info`` take all of them."""

from __future__ import annotations

import os
from pathlib import Path


def _part(path: Path) -> tuple[Path, int]:
    """(the series' first file, index) of ``r.mcap`` (0) or ``r.3.mcap`` (3)."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    base, dot, n = stem.rpartition(".")
    if dot and n.isdigit() and base:
        return path.with_name(base + ".mcap"), int(n)
    return path, 0


def series(path: str | os.PathLike) -> list[Path]:
    """The files of the series ``path`` starts (``r.mcap``, ``r.1.mcap``, ``r.2.mcap`` ...), in
    order; only those that exist. A numbered part (``r.2.mcap``) names just itself."""
    path = Path(path)
    first, index = _part(path)
    if index:
        return [path] if path.is_file() else []
    stem = first.name[: -len(".mcap")]
    parts = [(0, first)] if first.is_file() else []
    folder = first.parent if str(first.parent) else Path(".")
    if folder.is_dir():
        for p in folder.glob(f"{stem}.*.mcap"):
            base, n = _part(p)
            if n and base.name == first.name:
                parts.append((n, p))
    return [p for _, p in sorted(parts)]


def next_in_series(path: str | os.PathLike) -> tuple[Path, int]:
    """The file a new recording of series ``path`` goes to, and its index: ``path`` itself
    when nothing of the series exists, else the part after the last one."""
    path = Path(path)
    parts = series(path)
    if not parts:
        return path, 0
    last = max(_part(p)[1] for p in parts)
    return path.with_name(f"{path.name[: -len('.mcap')]}.{last + 1}.mcap"), last + 1
