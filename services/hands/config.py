"""Settings of the hands service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import gripper, keys
from common.shipped import HANDS_MODEL

BACKENDS = ("sim", "mediapipe")
# The simulated hand's network is trained once for the hand, not per scene: it ships with the package
# (weights/README.md: its settings, training seeds and sha256); veg train hands rebuilds it.
SHIPPED_MODEL = HANDS_MODEL


@dataclass(frozen=True)
class HandsConfig:
    backend: str = field(default="sim", metadata={"help": "sim: the trained network of the simulated hand; mediapipe: real hands", "choices": BACKENDS})
    camera: str = field(default="front", metadata={"help": "camera to read: veg/<rig>/camera/<camera>/rgbd"})
    model: str = field(default=str(SHIPPED_MODEL), metadata={"help": "sim backend: model file (default: the one shipped with the package; veg train hands makes another)"})
    min_confidence: float = field(default=0.1, metadata={"help": "a keypoint below this confidence is not measured (stale); the sim network peaks at ~1 seen, ~0.5 hidden"})
    close_below: float = field(default=gripper.CLOSE_BELOW, metadata={"help": "grasp: thumb-index distance (m) below which the hand closes"})
    open_above: float = field(default=gripper.OPEN_ABOVE, metadata={"help": "release: thumb-index distance (m) above which it opens"})
    grasp_dwell: int = field(default=gripper.DWELL, metadata={"help": "grasp/release: measurements in a row past a threshold that change the state (live: the event comes dwell-1 frames after its onset)"})
    depth_window: int = field(default=5, metadata={"help": "depth read-out window (pixels, odd)"})
    depth_band: float = field(default=0.015, metadata={"help": "depth read-out: nearest-cluster band (m)"})
    smooth_alpha: float = field(default=0.6, metadata={"help": "live causal smoothing factor (1: none)"})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: torch's default)"})

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend {self.backend!r}: expected one of {', '.join(BACKENDS)}")
        keys.stream("robot", "camera", self.camera, "rgbd")  # checks the camera name
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"min_confidence {self.min_confidence}: must be in [0, 1]")
        if not 0 < self.close_below < self.open_above:
            raise ValueError(f"need 0 < close_below ({self.close_below}) < open_above ({self.open_above})")
        if self.grasp_dwell < 1:
            raise ValueError(f"grasp_dwell {self.grasp_dwell}: must be at least 1")
        if self.depth_window < 1 or self.depth_window % 2 == 0:
            raise ValueError(f"depth_window {self.depth_window}: must be a positive odd number")
        if not self.depth_band > 0:
            raise ValueError(f"depth_band {self.depth_band}: must be positive")
        if not 0.0 < self.smooth_alpha <= 1.0:
            raise ValueError(f"smooth_alpha {self.smooth_alpha}: must be in (0, 1]")
        if self.threads < 0:
            raise ValueError(f"threads {self.threads}: must not be negative")
