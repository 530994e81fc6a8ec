"""Settings of the graph: attention, cost smoothing, point nodes and the hand/gripper edges.

The tied edge weights per type (hand, object, point) are task settings and live in
``common.tasks.EdgeWeights``; everything here is independent of the task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.matching import RIGID_THRESHOLD

TIP_PAIRINGS = ("nearest", "thumb-left", "thumb-right")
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
    n_points: int = field(default=20, metadata={
        "help": "point nodes sampled per step on the demonstration's anchor-object mask"})
    match_max_distance: float = field(default=math.inf, metadata={
        "help": "a point match whose descriptor distance exceeds this is dropped (inf: keep all)"})
    point_rigid_threshold: float = field(default=RIGID_THRESHOLD, metadata={
        "help": "point matches vote on their object's rigid motion, pairs within this (m) agreeing, and the "
                "robot points follow it (a wrong match is outvoted); 0: the best matches as they are (e.g. "
                "another instance of the object on the robot side, which is no rigid motion)"})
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

    def __post_init__(self) -> None:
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
        if self.n_points < 1:
            raise ValueError(f"n_points {self.n_points}: must be at least 1")
        if not self.match_max_distance > 0:
            raise ValueError(f"match_max_distance {self.match_max_distance}: must be positive (inf: no limit)")
        if not (math.isfinite(self.point_rigid_threshold) and self.point_rigid_threshold >= 0):
            raise ValueError(f"point_rigid_threshold {self.point_rigid_threshold}: must be a distance >= 0 (m; 0: off)")
        if self.centre_match not in CENTRE_MATCHES:
            raise ValueError(f"centre_match {self.centre_match!r}: expected one of {', '.join(CENTRE_MATCHES)}")
        if self.tip_pairing not in TIP_PAIRINGS:
            raise ValueError(f"tip_pairing {self.tip_pairing!r}: expected one of {', '.join(TIP_PAIRINGS)}")
