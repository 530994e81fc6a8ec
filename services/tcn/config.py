"""Settings of the TCN baseline's embedding service (``veg tcn``); its trainer's are ``train.TcnTrainConfig``."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class TcnConfig:
    model: str = field(default="", metadata={"help": "the TCN model file (veg train tcn --task T --out M.pt)"})
    camera: str = field(default="front", metadata={"help": "the camera whose frames are embedded"})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: torch's default)"})

    def __post_init__(self) -> None:
        if not self.model:
            raise ValueError("model: name the TCN model file (--model M.pt, from veg train tcn)")
        if not self.camera or not self.camera.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"camera {self.camera!r}: expected a camera name such as front")
        if self.threads < 0:
            raise ValueError(f"threads {self.threads}: 0 or more")
