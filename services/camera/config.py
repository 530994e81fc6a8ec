"""Settings of the camera service."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import keys

SOURCES = ("sim", "folder", "recording")


@dataclass(frozen=True)
class CameraConfig:
    source: str = field(default="sim", metadata={"help": "where frames come from", "choices": SOURCES})
    camera: str = field(default="front", metadata={"help": "camera name: frames go to veg/<rig>/camera/<camera>/rgbd"})
    folder: str = field(default="", metadata={"help": "source folder: colour + depth images and intrinsics.json"})
    recording: str = field(default="", metadata={"help": "source recording: an MCAP file with RGBDFrame messages"})
    rate_hz: float = field(default=10.0, metadata={"help": "frames per second (sim and folder sources)"})
    loop: bool = field(default=False, metadata={"help": "start again after the last frame (folder and recording)"})
    count: int = field(default=0, metadata={"help": "stop after this many frames (0: no limit); a count is delivered whole "
                                                    "(reliable, blocking, after a subscriber is matched), a live sim stream is best effort"})
    render_timeout_s: float = field(default=5.0, metadata={"help": "sim source: seconds to wait for a render"})

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source {self.source!r}: expected one of {', '.join(SOURCES)}")
        keys.stream("robot", "camera", self.camera, "rgbd")  # checks the camera name
        if self.source == "folder" and not self.folder:
            raise ValueError("source folder needs --folder")
        if self.source == "recording" and not self.recording:
            raise ValueError("source recording needs --recording")
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz {self.rate_hz}: must be positive")
        if self.count < 0:
            raise ValueError(f"count {self.count}: must not be negative")
