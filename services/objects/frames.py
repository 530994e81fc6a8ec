"""Frames for training a detector: ``live[:RIG]``, an MCAP recording, a camera folder, a colour image, or the
simulator's scenes rendered in-process (``services/sim/api.py``, the one service used as a library)."""

from __future__ import annotations

import sys
from pathlib import Path

from common.messages import RGBDFrame
from services.objects.fitting import TrainingScene

def live_frame(rig: str, camera: str, prompt: str = "", timeout: float = 30.0) -> RGBDFrame:
    """The next frame on ``veg/<rig>/camera/<camera>/rgbd`` (after Enter, when a person is at the terminal)."""
    import threading

    from common import keys
    from common.bus import Bus, BusConfig

    if prompt and sys.stdin.isatty():
        input(f"{prompt}; press Enter to take the picture ")
    got: list[RGBDFrame] = []
    done = threading.Event()
    with Bus(BusConfig.from_env()) as bus:
        bus.subscribe(keys.camera_rgbd(rig, camera), RGBDFrame, lambda f: (got.append(f), done.set()), mode="latest")
        if not done.wait(timeout):
            raise ValueError(f"no frame on {keys.camera_rgbd(rig, camera)} within {timeout:.0f} s (is `veg camera` running?)")
    return got[0]


def load_frame(spec: str, camera: str = "front", prompt: str = "") -> RGBDFrame:
    """One RGBDFrame: ``live[:RIG]`` (the bus), an MCAP file, a camera folder or a colour image with its depth beside it."""
    from common.frame_sources import FolderSource, RecordingSource, SourceError

    if spec == "live" or spec.startswith("live:"):
        return live_frame(spec.partition(":")[2] or "robot", camera, prompt)
    p = Path(spec)
    try:
        if p.suffix == ".mcap":
            src = RecordingSource(p, camera)
            src.paced = False
            from common.recording.reader import read
            from common.messages import decode

            for r in read(p):
                if src._mine(r.key, r.schema):
                    return decode(r.payload, RGBDFrame, key=r.key)
            raise SourceError(f"{p}: no frame of camera {camera!r}")
        if p.is_dir():
            return next(iter(FolderSource(p, camera).frames()))
        if p.is_file():
            return next(iter(_single(p, camera).frames()))
    except SourceError as e:
        raise ValueError(str(e)) from None
    raise ValueError(f"{spec}: no such recording, folder or image")


def _single(color: Path, camera: str):
    from common.frame_sources import FolderSource

    src = FolderSource(color.parent, camera)
    src.pairs = [pair for pair in src.pairs if pair[0] == color] or src.pairs[:0]
    if not src.pairs:
        raise ValueError(f"{color}: not a colour image of its folder's colour/depth pairs")
    return src


def sim_scenes(task: str, seed: int = 0, camera: str = "front") -> list[TrainingScene]:
    """The simulator's demonstration and robot scenes of ``task`` (seed ``seed``), rendered in-process."""
    return rig_scenes(task, [("demo", seed, None), ("robot", seed, None)], camera)


def rig_scenes(task: str, rigs: list[tuple[str, int, dict | None]], camera: str) -> list[TrainingScene]:
    """A training scene (objects, empty workspace, bare table) per (rig, seed, variation), rendered in-process."""
    from services.objects.simscenes import training_pair
    from services.sim.api import SimNode

    out = []
    with SimNode() as node:
        for rig, seed, variation in rigs:
            full, empty, bare, _truth = training_pair(node, task, seed, rig, variation, camera=camera)
            out.append(TrainingScene(full, empty, bare))
    return out
