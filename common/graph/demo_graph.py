"""The demonstration as perception saw it, frame by frame (``veg demo parse``): :class:`DemoGraph`.

It travels inside the one demonstration file (``common.graph.demo``, ``frames_*`` entries) beside the
demonstration resampled to the episode. A :class:`DemoGraph` holds, per demonstration frame t (one per simulator step of the recording,
stamps in seconds from the episode's reset):

* ``objects`` (T, n, 3): object centroids in the table frame as perception gave them (NaN:
  never seen yet), ``stale`` (T, n): the objects service's last-known-location flag;
* ``tracks`` (T, n, 3): the same tracks Savitzky-Golay smoothed (the graph's window and order),
  gaps bridged inside the seen span only; what the cost compares and attention reads;
* ``hand`` (T, 3, 3): the demonstrator's hand nodes in ``node.DEMO_HAND`` order (thumb tip,
  index tip, wrist), smoothed the same way, NaN where missing;
* ``speeds``, ``moving``, ``anchors`` (T, n): motion saliency (``attention``) on ``objects``, which it
  smooths itself (the same window: the tracks are smoothed once for the cost, once for motion);
* ``aperture`` (T,) and ``gripper`` (T,) bool, True = closed, with ``events`` [(t, "grasp" |
  "release")]: the hands service's grasp state, for the behavioural cloning of the gripper;
* ``views`` (learned perception only): per frame the descriptor image (T, H, W, D) float16, the
  depth (T, H, W) metres, the objects' masks (T, n, H, W), intrinsics K (T, 3, 3) and camera
  pose (T, 4, 4), for the point nodes sampled on the anchor's mask at robot time;
* ``meta``: ``perception`` ("groundtruth", a named oracle, or "learned"), ``source`` (the recording), ``task``, ``seed``, ``rig``, ``camera``,
  ``step_s``, ``graph_config`` (the GraphConfig the smoothing and attention used), and for
  learned perception the services' ``models``.

``plan(T)`` is the demonstration resampled to an episode of T steps (``attention.plan``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.config import to_dict
from common.graph.attention import DemoPlan, anchors, moving, plan, speeds
from common.graph.config import GraphConfig
from common.graph.nodes import DEMO_HAND, GraphLayout
from common.gripper import demo_gripper_schedule
from common.smoothing import savgol_track

LEGACY_FORMAT = "veg.demo_graph"  # version 1 was a file of its own; now part of common.graph.demo's
PERCEPTIONS = ("groundtruth", "learned")
VIEW = "view_"  # prefix of the optional per-frame images (learned perception): descriptors, depth, masks, K, pose
ARRAYS = ("stamps", "objects", "stale", "tracks", "hand", "speeds", "moving", "anchors", "aperture", "gripper")


def smooth(track: np.ndarray, stamps: np.ndarray, config: GraphConfig = GraphConfig()) -> np.ndarray:
    """(T, ..., 3) positions smoothed over time per node (``common.smoothing``, the graph's window and
    order). Gaps inside a node's seen span are bridged and stay bridged; before its first and after its
    last sighting it stays NaN."""
    return savgol_track(track, stamps, config.savgol_window_s, config.savgol_order, "nan")[0]


@dataclass(frozen=True)
class DemoGraph:
    names: tuple[str, ...]
    stamps: np.ndarray
    objects: np.ndarray
    stale: np.ndarray
    tracks: np.ndarray
    hand: np.ndarray
    speeds: np.ndarray
    moving: np.ndarray
    anchors: np.ndarray
    aperture: np.ndarray
    gripper: np.ndarray
    events: tuple[tuple[int, str], ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    views: dict[str, np.ndarray] = field(default_factory=dict)  # learned perception: per-frame images for point nodes

    def __post_init__(self) -> None:
        T, n = len(self.stamps), len(self.names)
        want = {"objects": (T, n, 3), "stale": (T, n), "tracks": (T, n, 3), "hand": (T, len(DEMO_HAND), 3),
                "speeds": (T, n), "moving": (T, n), "anchors": (T, n), "aperture": (T,), "gripper": (T,)}
        for name, shape in want.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"demo graph: {name} has shape {got}, expected {shape} ({T} frames, {n} objects)")
        if T < 2 or not np.all(np.diff(self.stamps) > 0):
            raise ValueError(f"demo graph: stamps must be at least 2 strictly increasing seconds, got {T}")
        if self.meta.get("perception") not in PERCEPTIONS:
            raise ValueError(f"demo graph: perception {self.meta.get('perception')!r}: expected one of {', '.join(PERCEPTIONS)}")

    @property
    def config(self) -> GraphConfig:
        """The GraphConfig the smoothing and attention of this file used."""
        return GraphConfig.from_dict(self.meta.get("graph_config", {}))

    def anchor_names(self) -> list[list[str]]:
        """Per frame the names of its anchors."""
        return [[n for n, a in zip(self.names, row) if a] for row in self.anchors]

    def gripper_states(self) -> list[str]:
        return ["closed" if g else "open" for g in self.gripper]

    def gripper_schedule(self, task: str | None = None) -> tuple[str, np.ndarray]:
        """The controller's gripper schedule text and override (``common.gripper.demo_gripper_schedule``:
        resampled to the episode on the plan's time axis)."""
        return demo_gripper_schedule(self.gripper_states(), task or self.meta["task"], self.stamps)

    def plan(self, T: int, config: GraphConfig | None = None) -> DemoPlan:
        """The smoothed demonstration resampled to an episode of ``T`` steps; its anchors those of the file
        (attention on the tracks as perception gave them, smoothed once), or of ``config``'s attention."""
        if config is None or config == self.config:
            return plan(self.names, self.tracks, self.hand, self.stamps, T, self.config, self.anchors)
        return plan(self.names, self.tracks, self.hand, self.stamps, T, config, anchors(self.objects, self.stamps, config, self.names))

    def layout(self, p: DemoPlan, start: int = 0) -> GraphLayout:
        """The state layout of this demonstration's plan ``p``: its objects, anchors in order of
        first appearance, the file's ``wrist_edge``; the graph part starting at ``start``."""
        return GraphLayout(p.names, p.anchor_order(), self.config.wrist_edge, start)

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(meta, arrays) as the demonstration file stores them (``common.graph.demo``)."""
        meta = {**self.meta, "names": list(self.names), "events": [[int(t), e] for t, e in self.events]}
        arrays = {k: np.asarray(getattr(self, k)) for k in ARRAYS}
        arrays.update({VIEW + k: np.asarray(v) for k, v in self.views.items()})
        return meta, arrays


def build(names, stamps, objects, stale, hand, aperture, gripper, events, meta: dict[str, Any],
          config: GraphConfig = GraphConfig(), views: dict[str, np.ndarray] | None = None) -> DemoGraph:
    """A :class:`DemoGraph` from raw per-frame perception: smooths the tracks and hand, runs
    attention (ValueError when no object moves: no anchor, no graph)."""
    stamps = np.asarray(stamps, float)
    objects = np.asarray(objects, float)
    tracks = smooth(objects, stamps, config)
    hand_s = smooth(hand, stamps, config)
    a = anchors(objects, stamps, config, tuple(names))  # attention smooths the tracks itself: once, not on the smoothed ones
    return DemoGraph(tuple(names), stamps, objects, np.asarray(stale, bool), tracks, hand_s,
                     speeds(objects, stamps, config), moving(objects, stamps, config), a,
                     np.asarray(aperture, float), np.asarray(gripper, bool), tuple((int(t), str(e)) for t, e in events),
                     {**meta, "graph_config": to_dict(config)}, dict(views or {}))


def from_arrays(meta: dict[str, Any], data: dict[str, np.ndarray], where: str) -> DemoGraph:
    """The :class:`DemoGraph` of :meth:`DemoGraph.to_arrays`'s output; ValueError naming ``where`` and what is wrong."""
    meta = dict(meta)
    missing = [k for k in ARRAYS if k not in data]
    if missing:
        raise ValueError(f"{where}: missing arrays {missing}")
    try:
        names = tuple(meta.pop("names"))
        events = tuple((int(t), str(e)) for t, e in meta.pop("events", []))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: malformed names or events ({e})") from None
    kw = {k: data[k] for k in ARRAYS}
    for k in ("stale", "moving", "anchors", "gripper"):
        kw[k] = kw[k].astype(bool)
    views = {k[len(VIEW):]: v for k, v in data.items() if k.startswith(VIEW)}
    return DemoGraph(names, events=events, meta=meta, views=views, **kw)


def load_legacy(path: Path, meta: dict[str, Any], data: dict[str, np.ndarray]) -> DemoGraph:
    """A ``veg.demo_graph`` file of version 1 (what ``veg demo parse`` wrote before the one demonstration file)."""
    if meta.get("version") != 1:
        raise ValueError(f"{path}: {LEGACY_FORMAT} version {meta.get('version')!r}; only version 1 was ever written")
    return from_arrays({k: v for k, v in meta.items() if k not in ("format", "version")}, data, str(path))
