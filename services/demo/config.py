"""Settings of ``veg demo parse`` (``ParseConfig``); ``veg demo record``'s flags are in ``record.py``
(its ``--set KEY=VALUE`` scene overrides repeat, which no dataclass field carries)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from common import keys

PERCEPTIONS = ("learned", "groundtruth")


@dataclass(frozen=True)
class ParseConfig:
    """A recorded demonstration -> its demonstration file."""

    out: str = field(default="", metadata={"help": "demonstration file to write (.npz)"})
    perception: str = field(default="learned", metadata={
        "help": "learned: the objects/hands/descriptors services over the bus; groundtruth: the recording's simulator "
                "ground truth (a named oracle)", "choices": PERCEPTIONS})
    camera: str = field(default="front", metadata={"help": "learned: the camera whose frames are parsed"})
    objects_model: str = field(default="", metadata={"help": "learned: model file of the objects service (veg train objects)"})
    hands_model: str = field(default="", metadata={
        "help": "learned: model file of the hands service (default: the hands service's own, shipped with the package)"})
    descriptors_model: str = field(default="", metadata={
        "help": "learned: model file of the descriptors service (veg train descriptors); needed only by a task whose point "
                "edges weigh more than 0 (pour): without it no descriptors service runs"})
    rig: str = field(default="demo", metadata={"help": "learned: rig the perception services run on"})
    timeout: float = field(default=30.0, metadata={"help": "learned: seconds to wait for a frame's results"})
    start_timeout: float = field(default=120.0, metadata={"help": "learned: seconds to wait for the services to come up"})

    def __post_init__(self) -> None:
        if Path(self.out).suffix != ".npz":
            raise ValueError(f"out {self.out!r}: the demonstration file's name must end in .npz (--out F.npz)")
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"perception {self.perception!r}: expected one of {', '.join(PERCEPTIONS)}")
        for name in ("timeout", "start_timeout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} {v}: must be positive seconds")
        keys.check_rig(self.rig)
        if self.perception == "learned":
            if not self.objects_model:
                raise ValueError("objects_model: learned perception needs the objects service's model file (--objects-model, "
                                 "veg train objects)")
            for s, m in self.models().items():
                if m and not Path(m).is_file():
                    raise ValueError(f"{s}_model {m}: no such model file (veg train {s} makes it)")

    def models(self) -> dict[str, str]:
        return {"objects": self.objects_model, "hands": self.hands_model, "descriptors": self.descriptors_model}
