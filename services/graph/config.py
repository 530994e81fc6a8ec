"""Settings of the graph service (``veg graph``); the graph's own settings are ``common.graph.config.GraphConfig``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.matching import RIGID_THRESHOLD

PERCEPTIONS = ("learned", "groundtruth")


@dataclass(frozen=True)
class GraphServiceConfig:
    """The graph service (``veg graph``): where its inputs come from and how long a step waits for them."""

    demo: str = field(default="", metadata={
        "help": "demonstration graph file (.npz; veg imitate --perception groundtruth writes <out>/imitation_demo.npz)"})
    perception: str = field(default="learned", metadata={
        "help": "where the object nodes come from: 'learned' (veg/<rig>/objects/<camera>/detections, the objects service) or "
                "'groundtruth' (a NAMED ORACLE: veg/<rig>/sim/groundtruth/objects/<camera>/detections, veg sim --perception groundtruth)",
        "choices": PERCEPTIONS})
    camera: str = field(default="front", metadata={"help": "camera whose frames' perception results are joined"})
    n_points: int = field(default=20, metadata={
        "help": "point nodes sampled per demonstration frame on each anchor's mask (tasks whose point edges weigh > 0)"})
    match_max_distance: float = field(default=math.inf, metadata={
        "help": "a point match whose descriptor distance exceeds this is dropped (inf: keep all)"})
    point_rigid_threshold: float = field(default=RIGID_THRESHOLD, metadata={
        "help": "m: point matches vote on their object's rigid motion, pairs within this agreeing (a wrong match is "
                "outvoted); 0: the best matches as they are (another instance of the object on the robot side)"})
    embedding: int = field(default=0, metadata={
        "help": "the TCN baseline (veg imitate --cost tcn): also join the tcn service's embedding of each frame "
                "(veg/<rig>/tcn/<camera>/embedding) and append its this many values to the state; 0: none"})
    carry: bool = field(default=True, metadata={
        "help": "a stale object node the closed gripper holds moves with the gripper (from the robot's own state: "
                "common/graph/carry.py); off: it stays where the detector last saw it (an ablation)"})
    timeout_s: float = field(default=2.0, metadata={
        "help": "how long a step's robot state waits for its perception results; then the step is published invalid, "
                "naming the missing stream"})

    def __post_init__(self) -> None:
        if not self.demo:
            raise ValueError("demo: name the demonstration graph file (--demo F.npz)")
        if self.perception not in PERCEPTIONS:
            raise ValueError(f"perception {self.perception!r}: expected one of {', '.join(PERCEPTIONS)}")
        if not (math.isfinite(self.timeout_s) and 0 < self.timeout_s <= 600):
            raise ValueError(f"timeout_s {self.timeout_s}: must be in (0, 600] s")
        if not 0 <= self.embedding <= 1024:
            raise ValueError(f"embedding {self.embedding}: 0 (none) to 1024 values")
        self.points()  # checks the point settings
        if not self.camera or not self.camera.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"camera {self.camera!r}: expected a camera name such as front or wrist")

    def points(self):
        from common.graph.points import PointSettings

        return PointSettings(self.n_points, self.match_max_distance, self.point_rigid_threshold)
