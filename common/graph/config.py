"""Settings of the graph: attention, cost smoothing, point nodes and the hand/gripper edges.

The tied edge weights per type (hand, object, point) are task settings and live in
``common.tasks.EdgeWeights``; everything here is independent of the task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

TIP_PAIRINGS = ("nearest", "thumb-left", "thumb-right")
ANCHORS = ("saliency", "fixed")
CENTRE_MATCHES = ("wrist", "pinch")


@dataclass(frozen=True)
class GraphConfig:
    savgol_window_s: float = field(default=0.9, metadata={
        "help": "Savitzky-Golay window (s) smoothing the object tracks before their speed is "
                "thresholded; in frames the nearest odd number above savgol_order, at most the track"})
    savgol_order: int = field(default=2, metadata={"help": "Savitzky-Golay polynomial order"})
    motion_threshold: float = field(default=0.01, metadata={
        "help": "speed of a smoothed object track (m/s) above which the object is in motion (an anchor); "
                "half the simulated demonstrator's 2 cm/s push"})
    min_motion_frames: int = field(default=2, metadata={
        "help": "a run of moving frames shorter than this is detector jitter, not motion"})
    min_motion_distance: float = field(default=0.01, metadata={
        "help": "a run of moving frames over which the smoothed track travels less than this (m, end "
                "to end) is detector jitter, not motion (so the speed threshold can sit low)"})
    alpha: float = field(default=1e-4, metadata={
        "help": "smoothing of the cost norm sqrt(alpha + |d|^2) (m^2); 1e-4 rounds the kink within ~1 cm"})
    wrist_edge: bool = field(default=True, metadata={
        "help": "include the demonstrator's wrist <-> gripper centre edge (the human wrist sits ~9 cm "
                "above the pinch, the gripper centre between the pads)"})
    centre_match: str = field(default="wrist", metadata={
        "help": "the demonstration node the gripper centre (the point between the pads) is compared with: "
                "'wrist' (the issue's correspondence) or 'pinch', the midpoint of the thumb and index tips "
                "(like for like; with a closed gripper, whose tips coincide, it is what pins the gripper "
                "across the pinch: the two tip edges alone are flat along the thumb-index segment)",
        "choices": CENTRE_MATCHES})
    tip_pairing: str = field(default="nearest", metadata={
        "help": "thumb/index tips <-> gripper fingertips: 'thumb-left', 'thumb-right', or 'nearest' "
                "(per step, the pairing with the smaller cost: the parallel gripper is symmetric)",
        "choices": TIP_PAIRINGS})

    anchor: str = field(default="saliency", metadata={
        "help": "how the anchors are chosen: 'saliency', per frame the objects in motion (the paper's motion saliency); "
                "'fixed', an ablation: the object that travels farthest in the demonstration, the anchor of every frame",
        "choices": ANCHORS})

    def __post_init__(self) -> None:
        if self.anchor not in ANCHORS:
            raise ValueError(f"anchor {self.anchor!r}: expected one of {', '.join(ANCHORS)}")
        if not (math.isfinite(self.savgol_window_s) and self.savgol_window_s > 0):
            raise ValueError(f"savgol_window_s {self.savgol_window_s}: must be a positive duration (s)")
        if not 0 <= self.savgol_order <= 5:
            raise ValueError(f"savgol_order {self.savgol_order}: must be in [0, 5]")
        if not (math.isfinite(self.motion_threshold) and self.motion_threshold > 0):
            raise ValueError(f"motion_threshold {self.motion_threshold}: must be a positive speed (m/s)")
        if not (math.isfinite(self.min_motion_distance) and self.min_motion_distance >= 0):
            raise ValueError(f"min_motion_distance {self.min_motion_distance}: must be a distance >= 0 (m)")
        if self.min_motion_frames < 1:
            raise ValueError(f"min_motion_frames {self.min_motion_frames}: must be at least 1")
        if not (math.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha {self.alpha}: must be positive (it keeps the cost differentiable)")
        if self.centre_match not in CENTRE_MATCHES:
            raise ValueError(f"centre_match {self.centre_match!r}: expected one of {', '.join(CENTRE_MATCHES)}")
        if self.tip_pairing not in TIP_PAIRINGS:
            raise ValueError(f"tip_pairing {self.tip_pairing!r}: expected one of {', '.join(TIP_PAIRINGS)}")

    @classmethod
    def from_dict(cls, d: dict) -> GraphConfig:
        """A GraphConfig as a file saved it; the point-node settings files of version 1 carried (n_points,
        match_max_distance, point_rigid_threshold: they acted in no run) are dropped."""
        return cls(**{k: v for k, v in d.items() if k not in LEGACY})


LEGACY = ("n_points", "match_max_distance", "point_rigid_threshold")  # GraphConfig fields until point nodes were out of it
