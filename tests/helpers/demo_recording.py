"""A small demonstration recording for the graph's tests, made in one process: the sim service's
own procedures (``SimService``: frames, ground truth, episode events, as ``veg demo record``
publishes them) written by the recorder's ``McapSink`` (no bus, so ~3 s instead of ~30)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.codec import encode
from common.messages import Empty, ResetRequest
from common.recording.sink import McapSink


def record_demo(path: Path, task: str = "stack", seed: int = 1, frames: bool = True, ground_truth: bool = True) -> Path:
    from services.sim.config import SimServiceConfig
    from services.sim.node import SimNode
    from services.sim.service import SimService

    meta = {"veg.run": {"task": task, "seed": str(seed), "rig": "demo", "ground_truth_keys": json.dumps(["veg/demo/sim/groundtruth/scene"] if ground_truth else [])}}
    with SimNode() as node, McapSink(path, metadata=meta) as sink:
        seq: dict[str, int] = {}

        def publish(key, msg) -> None:  # numbered per key, as a bus publisher does
            msg.header.seq = seq[key] = seq.get(key, -1) + 1
            sink.write(key, encode(msg), type(msg).encoding(), msg.header.stamp_ns)

        svc = SimService(node, SimServiceConfig(rig="demo", cameras=("front",), publish_frames=frames, ground_truth=ground_truth), publish)
        svc.reset(ResetRequest(task=task, seed=seed))
        while not node.done:
            svc.demo_step(Empty())
    return path


@pytest.fixture(scope="session")
def stack_recording(tmp_path_factory) -> Path:
    """One stacking demonstration by the simulated hand (seed 1: grasps at frame 6, releases at 25),
    recorded once per test session: the modules that import this fixture share the file."""
    path = tmp_path_factory.getbasetemp() / "graph-demo" / "stack.mcap"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        record_demo(path.with_suffix(".part.mcap"), "stack", 1).rename(path)
    return path
