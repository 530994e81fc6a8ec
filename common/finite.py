"""Which numeric fields of a message are not finite: a consumer refuses such a message where it
enters (and counts it) instead of letting one ``inf`` kill a thread further in."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


def nonfinite_fields(msg: object) -> list[str]:
    """Names of ``msg``'s float and array fields (nested dataclasses by ``a.b``) holding NaN or inf."""
    bad: list[str] = []
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        v = getattr(msg, f.name)
        if isinstance(v, np.ndarray):
            if v.dtype.kind in "fc" and not np.all(np.isfinite(v)):
                bad.append(f.name)
        elif isinstance(v, float):
            if not math.isfinite(v):
                bad.append(f.name)
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            bad += [f"{f.name}.{n}" for n in nonfinite_fields(v)]
    return bad
