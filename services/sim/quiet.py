"""pybullet prints to the C streams (its build banner at import, ``argv[0]=`` at connect): a
command's output should be its own. :func:`c_output_to_devnull` points file descriptors 1 and 2
at /dev/null for the duration (Python's streams are flushed first; a Python exception raised
inside still propagates and is printed after)."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def c_output_to_devnull() -> Iterator[None]:
    saved: list[tuple[int, int]] = []
    try:
        for stream, fd in ((sys.stdout, 1), (sys.stderr, 2)):
            if stream is not None:
                stream.flush()
            try:
                saved.append((fd, os.dup(fd)))
            except OSError:  # no such descriptor
                continue
            with open(os.devnull, "wb") as null:
                os.dup2(null.fileno(), fd)
        yield
    finally:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


def import_pybullet():
    """pybullet, imported without its banner (the first import prints "pybullet build time: ..." to
    the C stderr): every simulator module takes it from here."""
    with c_output_to_devnull():
        import pybullet
    return pybullet
