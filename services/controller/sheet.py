"""``final_rollout.png``: the first final rollout of one worker with its graph drawn on it, under the
demonstration's frames with theirs, at the same plan steps.

Robot row, per step: the camera frame, the objects service's detections of that frame (centroids,
matched by the frame's header stamp), the gripper's nodes from the arm's state at that step
(forward kinematics, ``common.graph.kinematics``) and the attended edges of the demonstration's
plan at that step; the label gives the graph service's cost at the step. Demonstration row: the
recording's frame nearest the plan step's demonstration time (the retimed axis when the plan was
retimed), the parsed demonstration's object tracks and hand keypoints there, the same edges. A
recording of the run without frames gives no sheet (None).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import keys
from common.graph.demo import ImitationDemo
from common.graph.drawing import attended_edges, draw_graph
from common.graph.kinematics import gripper_nodes
from common.graph.nodes import DEMO_HAND, ROBOT_HAND
from common.preview import write_image

SHOWN = 4  # steps on the sheet, spread over the episode


@dataclass
class Step:
    """One step's frame and its graph nodes (table frame)."""

    rgb: np.ndarray
    K: np.ndarray
    pose: np.ndarray
    stamp_ns: int
    nodes: dict[str, np.ndarray] = field(default_factory=dict)
    cost: float = float("nan")


AFTER_END = 20  # records read past the episode's end for its last frame's late outputs


def _first_episode(recording: Path, topics: list[str], episode_key: str, late: tuple[str, ...] = ()):
    """The records on ``topics`` between the first and the second record on ``episode_key``, then up to
    AFTER_END more on the ``late`` topics (the perception of the episode's last frame comes after it)."""
    from common.recording.reader import read

    seen, after = 0, 0
    for rec in read(recording, topics=topics + [episode_key]):
        if rec.key == episode_key:
            seen += 1
            continue
        if seen == 1:
            yield rec
        elif seen > 1:
            after += 1
            if after > AFTER_END:
                return
            if rec.key in late:
                yield rec


def robot_steps(recording: Path, rig: str, camera: str) -> list[Step]:
    """The first episode of ``rig`` in a run's recording, one :class:`Step` per camera frame; a record
    that does not decode is skipped."""
    from common.messages import DecodeError, GraphState, ObjectDetections, RGBDFrame, RobotState, decode

    fk, dk, sk, gk = keys.camera_rgbd(rig, camera), keys.objects_detections(rig, camera), keys.sim_robot_state(rig), keys.graph_state(rig)
    steps: list[Step] = []
    by_stamp: dict[int, Step] = {}
    state, costs = None, {}
    for rec in _first_episode(recording, [fk, dk, sk, gk], keys.sim_episode(rig), late=(dk,)):
        try:
            if rec.key == sk:
                state = decode(rec.payload, RobotState, key=rec.key)
            elif rec.key == fk:
                f = decode(rec.payload, RGBDFrame, key=rec.key)
                s = Step(f.color.data, f.calibration.K, f.calibration.pose, f.header.stamp_ns)
                if state is not None:
                    s.nodes.update(gripper_nodes(state.ee_position, state.ee_quaternion, state.gripper))
                steps.append(s)
                by_stamp[s.stamp_ns] = s
            elif rec.key == dk:
                d = decode(rec.payload, ObjectDetections, key=rec.key)
                s = by_stamp.get(d.header.stamp_ns)
                if s is not None:
                    s.nodes.update({o.name: np.asarray(o.centroid, float) for o in d.objects if not o.stale})
            else:
                g = decode(rec.payload, GraphState, key=rec.key)
                costs[int(g.step)] = float(g.cost)
        except (DecodeError, ValueError):
            continue
    for t, s in enumerate(steps):
        s.cost = costs.get(t, float("nan"))
    return steps


def demo_steps(demo: ImitationDemo, camera: str) -> tuple[list[Step], np.ndarray] | None:
    """The demonstration recording's frames with the parsed demonstration's nodes at each, and each
    plan step's frame index; None when the parse names no readable recording."""
    from common.messages import DecodeError, RGBDFrame, decode

    g = demo.frames
    source = Path(str(g.meta.get("source") or "")) if g is not None else Path("")
    if g is None or source.suffix != ".mcap" or not source.is_file():
        return None
    rig = str(g.meta.get("rig") or "demo")
    cam = str(g.meta.get("camera") or camera)
    steps = []
    for rec in _first_episode(source, [keys.camera_rgbd(rig, cam)], keys.sim_episode(rig)):
        try:
            f = decode(rec.payload, RGBDFrame, key=rec.key)
        except DecodeError:
            continue
        steps.append(Step(f.color.data, f.calibration.K, f.calibration.pose, f.header.stamp_ns))
    if not steps:
        return None
    stamps = (np.array([s.stamp_ns for s in steps], float) - steps[0].stamp_ns) / 1e9
    rows = np.clip(np.searchsorted(g.stamps - g.stamps[0], stamps - 1e-6), 0, len(g.stamps) - 1)  # a frame's row in the parse
    for s, j in zip(steps, rows):
        s.nodes = {n: g.tracks[j, m] for m, n in enumerate(g.names)} | {n: g.hand[j, m] for m, n in enumerate(DEMO_HAND)}
    T = demo.T
    times = np.asarray(demo.timing["times"], float) if demo.timing else np.arange(T, dtype=float)
    q = times / max(T - 1, 1) * (g.stamps[-1] - g.stamps[0])  # each plan step's time in the demonstration
    return steps, np.array([int(np.argmin(np.abs(stamps - x))) for x in q])


def rollout_sheet(recording: Path, rig: str, png: Path, demo: ImitationDemo | None = None, camera: str = "front") -> Path | None:
    """Write the sheet (module docstring) and return its path; None when the recording has no frames."""
    import cv2

    robot = robot_steps(recording, rig, camera)
    if not robot:
        return None
    last = len(robot) - 1
    shown = sorted({round(i * last / (SHOWN - 1)) for i in range(SHOWN)})
    side = demo_steps(demo, camera) if demo is not None else None
    rows = []
    if side is not None:
        frames, at = side
        tiles = []
        for n, k in enumerate(shown):
            p = min(k, demo.T - 1)
            s = frames[at[p]]
            row = demo.plan.anchors[p]
            kinds = {o: ("anchor" if a else "object") for o, a in zip(demo.plan.names, row)} | {h: "hand" for h in DEMO_HAND}
            t = (s.stamp_ns - frames[0].stamp_ns) / 1e9
            tiles.append(draw_graph(s.rgb, s.K, s.pose, s.nodes, kinds, attended_edges(demo.layout, row, DEMO_HAND),
                                    f"demonstration, plan step {k}, t={t:.1f}s", legend=n == 0))
        rows.append(tiles)
    tiles = []
    for k in shown:
        s = robot[k]
        kinds = {h: "hand" for h in ROBOT_HAND}
        edges = []
        if demo is not None:
            row = demo.plan.anchors[min(k, demo.T - 1)]
            kinds |= {o: ("anchor" if a else "object") for o, a in zip(demo.plan.names, row)}
            edges = attended_edges(demo.layout, row, ROBOT_HAND)
        cost = "" if not np.isfinite(s.cost) else f", cost {s.cost:.3f}"
        tiles.append(draw_graph(s.rgb, s.K, s.pose, s.nodes, kinds, edges, f"robot {rig}, final rollout 1, step {k}{cost}",
                                legend=side is None and k == shown[0]))
    rows.append(tiles)
    h, w = rows[-1][0].shape[:2]
    out = [np.concatenate([t if t.shape[:2] == (h, w) else cv2.resize(t, (w, h)) for t in r], axis=1) for r in rows]
    return write_image(png, np.concatenate(out, axis=0))
