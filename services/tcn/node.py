"""The TCN baseline's logic, free of Zenoh: a frame -> its :class:`Embedding`, and a demonstration
recording -> the embedding per episode step the robot imitates (the cost's targets ``w_t``).

The TCN cost (paper section 4): ``alpha * |z - w|^2 + beta * sqrt(gamma + |z - w|^2)`` with
alpha 1, beta 0.001, gamma 1e-5 (:data:`COST`); the controller applies it on the embedding part of
the state the graph service publishes (``veg graph --embedding``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from common.messages import Embedding, RGBDFrame
from common.perception import Perception
from services.tcn.net import TcnModel

COST = {"alpha": 1.0, "beta": 0.001, "gamma": 1e-5}


class TcnNode:
    def __init__(self, model: TcnModel, camera: str = "front") -> None:
        self.model, self.camera = model, camera

    def process(self, frame: RGBDFrame) -> Embedding:
        t0 = time.perf_counter()
        z = self.model.embed(frame.color.data)[0]
        return Embedding(header=frame.header, camera=self.camera, z=z, model=self.model.sha[:12],
                         infer_ms=1000.0 * (time.perf_counter() - t0))


class TcnService(Perception):
    output = Embedding


def demo_embeddings(model: TcnModel, recording: str | Path, T: int, step_s: float, camera: str = "front") -> np.ndarray:
    """(T, D): per episode step t (0 .. T-1, the state after t steps) the embedding of the demonstration
    frame nearest to the demonstration's start + t * ``step_s`` (its own timing: TCN has no registration
    or retiming), from the RGB-D frames of ``camera`` in ``recording``."""
    from common import keys
    from common.messages import decode
    from common.recording.reader import read

    key = keys.camera_rgbd("demo", camera)
    frames = sorted(((decode(r.payload, RGBDFrame, key=r.key)) for r in read(recording, [key])), key=lambda f: f.header.stamp_ns)
    if not frames:
        raise ValueError(f"{recording}: no frames on {key}: not a demonstration recording (veg demo record)")
    stamps = np.array([f.header.stamp_ns for f in frames], np.int64)
    want = stamps[0] + np.round(np.arange(T) * step_s * 1e9).astype(np.int64)
    idx = np.abs(stamps[None, :] - want[:, None]).argmin(1)
    picked = np.stack([frames[i].color.data for i in idx])
    return np.concatenate([model.embed(picked[i:i + 16]) for i in range(0, T, 16)])
