"""Frame sources that read RGB-D frames from files, free of Zenoh: shared by the camera service
(``veg camera --source folder|recording``) and the objects trainer (``veg train objects --scene``).

* :class:`FolderSource`: real recorded RGB-D data, a folder of colour and depth images with
  an ``intrinsics.json`` (fx, fy, cx, cy, width, height, depth_scale_units_per_metre, and
  optionally distortion and a 4x4 ``pose`` camera-to-world). Pairs are either
  ``color/NAME`` + ``depth/NAME`` or ``*color*`` + the same name with ``depth``.
* :class:`RecordingSource`: the RGBDFrame messages of one camera in an MCAP recording.

:class:`FrameSource` is the interface (the camera service adds its simulator source); a source
that cannot be read raises :class:`SourceError` naming the file and the problem.
"""

from __future__ import annotations

import json
import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.frames import frame_from_arrays
from common.messages import DecodeError, RGBDFrame, decode
from common.recording.reader import channels, read

log = logging.getLogger("veg.frame_sources")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


class SourceError(ValueError):
    """A frame source that cannot be read: the message names the file and the problem."""


class FrameSource(ABC):
    paced = True  # whether the service paces frames at rate_hz

    @abstractmethod
    def frames(self) -> Iterator[RGBDFrame]:
        """Frames in order; may be endless."""


@dataclass
class Intrinsics:
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    depth_scale: float  # metres per depth unit
    pose: np.ndarray

    @classmethod
    def load(cls, path: Path) -> "Intrinsics":
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise SourceError(f"{path}: missing (a folder source needs intrinsics.json)") from None
        except json.JSONDecodeError as e:
            raise SourceError(f"{path}: not JSON ({e})") from None
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise SourceError(f"{path}: missing {', '.join(missing)}")
        if "depth_scale_units_per_metre" in data:
            units = float(data["depth_scale_units_per_metre"])
            if units <= 0:
                raise SourceError(f"{path}: depth_scale_units_per_metre must be positive")
            scale = 1.0 / units
        else:
            scale = float(data.get("depth_scale_m", 0.001))
        K = np.array([[data["fx"], 0.0, data["cx"]], [0.0, data["fy"], data["cy"]], [0.0, 0.0, 1.0]], np.float64)
        pose = np.asarray(data.get("pose", np.eye(4)), np.float64)
        if pose.shape != (4, 4):
            raise SourceError(f"{path}: pose must be a 4x4 matrix")
        return cls(int(data["width"]), int(data["height"]), K, np.asarray(data.get("distortion", [0.0] * 5), np.float64), scale, pose)


class FolderSource(FrameSource):
    def __init__(self, folder: str | Path, camera: str, loop: bool = False):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SourceError(f"{self.folder}: not a folder")
        self.camera, self.loop = camera, loop
        self.intrinsics = Intrinsics.load(self.folder / "intrinsics.json")
        self.pairs = self._pairs()
        if not self.pairs:
            raise SourceError(f"{self.folder}: no colour/depth image pairs (color/NAME + depth/NAME, or *color* + *depth*)")
        self._check(*self.pairs[0])  # a bad first pair fails before any frame is published

    def _pairs(self) -> list[tuple[Path, Path]]:
        if (self.folder / "color").is_dir() and (self.folder / "depth").is_dir():
            colors = sorted(p for p in (self.folder / "color").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            pairs = []
            for c in colors:
                d = next((self.folder / "depth" / (c.stem + s) for s in (".png", ".tif", ".tiff") if (self.folder / "depth" / (c.stem + s)).exists()), None)
                if d is None:
                    raise SourceError(f"{c}: no depth image of the same name in {self.folder / 'depth'}")
                pairs.append((c, d))
            return pairs
        pairs = []
        for c in sorted(self.folder.iterdir()):
            if c.suffix.lower() in IMAGE_SUFFIXES and "color" in c.name.lower():
                d = c.with_name(c.name.replace("color", "depth").replace("Color", "Depth"))
                d = d if d.exists() else d.with_suffix(".png")
                if not d.exists():
                    raise SourceError(f"{c}: no depth image {d.name} beside it")
                pairs.append((c, d))
        return pairs

    def _check(self, color_path: Path, depth_path: Path) -> tuple[np.ndarray, np.ndarray]:
        import cv2  # only when a folder is read: importing common/ pulls in nothing heavy

        bgr = cv2.imread(str(color_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError(f"{color_path}: not a readable image")
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise SourceError(f"{depth_path}: not a readable image")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise SourceError(f"{depth_path}: depth must be single-channel 16-bit, got {depth.dtype} with shape {depth.shape}")
        i = self.intrinsics
        for path, img in ((color_path, bgr), (depth_path, depth)):
            if img.shape[:2] != (i.height, i.width):
                raise SourceError(f"{path}: {img.shape[1]}x{img.shape[0]}, but intrinsics.json says {i.width}x{i.height}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth

    def frames(self) -> Iterator[RGBDFrame]:
        while True:
            for c, d in self.pairs:
                color, depth = self._check(c, d)
                i = self.intrinsics
                yield frame_from_arrays(color, depth, i.K, depth_scale=i.depth_scale, camera=self.camera, pose=i.pose, D=i.D)
            if not self.loop:
                return


class RecordingSource(FrameSource):
    paced = False  # keeps the recording's own timing

    def __init__(self, path: str | Path, camera: str, loop: bool = False):
        self.path, self.camera, self.loop = Path(path), camera, loop
        self.skipped = 0  # records of the camera that could not be decoded
        if not self.path.is_file():
            raise SourceError(f"{self.path}: no such recording")
        if not any(self._mine(key, schema) for key, schema in channels(self.path)):
            raise SourceError(f"{self.path}: no RGBDFrame messages of camera {camera!r} (keys veg/<rig>/camera/{camera}/rgbd)")

    def _mine(self, key: str, schema: str) -> bool:
        return schema == RGBDFrame.SCHEMA and key.endswith(f"/camera/{self.camera}/rgbd")

    def frames(self) -> Iterator[RGBDFrame]:
        while True:
            t0_log, t0_wall = None, time.monotonic()
            for r in read(self.path):
                if not self._mine(r.key, r.schema):
                    continue
                try:
                    f = decode(r.payload, RGBDFrame, key=r.key)
                except DecodeError as e:
                    self.skipped += 1
                    if self.skipped == 1 or self.skipped % 100 == 0:
                        log.warning("skipped a malformed frame in %s (%d so far): %s", self.path, self.skipped, e)
                    continue
                t0_log = r.log_time_ns if t0_log is None else t0_log
                delay = t0_wall + (r.log_time_ns - t0_log) / 1e9 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                f.header.stamp_ns = time.time_ns()
                yield f
            if not self.loop:
                return
