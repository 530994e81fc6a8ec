"""The logic of demonstration parsing, no bus: a ``veg demo record`` recording read, and the demonstration
graph (``common.graph.demo_graph.DemoGraph``) built from its ground truth (a NAMED ORACLE) or from the
perception services' results per frame (``assemble``; ``parse.py`` collects them over the bus)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import keys
from common.graph.config import GraphConfig
from common.graph.demo_graph import DemoGraph, build
from common.graph.nodes import DEMO_HAND
from common.gripper import CLOSE_BELOW, CLOSED, DWELL, OPEN_ABOVE, demo_states, grasp_events
from common.messages import DecodeError, Episode, GroundTruth, RGBDFrame, decode
from common.recording.reader import channels, read

log = logging.getLogger("veg.demo.parse")
STEP_TOL_S = 1e-3  # a frame within this of reset + k * step_s is step-aligned
SERVICES = ("objects", "hands", "descriptors")  # the perception services a learned parse can run


def services_for(models: dict[str, str]) -> tuple[str, ...]:
    """The services a learned parse runs: objects and hands always, descriptors only with a model
    (a task whose point edges weigh 0 needs no descriptor images)."""
    return tuple(s for s in SERVICES if s != "descriptors" or models.get("descriptors"))


@dataclass(frozen=True)
class Recording:
    """What of a demonstration recording parsing needs: the first episode's settings and keys."""

    path: Path
    rig: str
    task: str
    seed: int
    step_s: float
    reset_ns: int
    end_ns: int | None
    ground_truth_key: str | None
    camera_keys: dict[str, str]  # camera -> key


def open_recording(path: str | Path) -> Recording:
    """Check a recording and find its first episode; ValueError naming what is missing."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording")
    try:
        chans = dict(channels(path))
    except Exception as e:  # noqa: BLE001 - any reader error is "not a recording"
        raise ValueError(f"{path}: not a readable MCAP recording: {e}") from None
    ep_keys = [k for k in chans if k.endswith("/sim/episode")]
    if not ep_keys:
        raise ValueError(f"{path}: no episode events (veg/<rig>/sim/episode): not a recording of `veg demo record`")
    ep_key = ep_keys[0]
    rig = ep_key.split("/")[1]
    reset = end = None
    for rec in read(path, topics=[ep_key]):
        ep = decode(rec.payload, Episode, key=rec.key)
        if ep.event == "reset" and reset is None:
            reset = ep
        elif ep.event == "end" and reset is not None:
            end = ep
            break
    if reset is None:
        raise ValueError(f"{path}: no reset event on {ep_key}")
    gt_key = keys.sim_ground_truth(rig)
    cams = {k.split("/")[3]: k for k in chans if k.startswith(f"veg/{rig}/camera/") and k.endswith("/rgbd")}
    return Recording(path, rig, reset.task, reset.seed, reset.step_s, reset.header.stamp_ns,
                     None if end is None else end.header.stamp_ns, gt_key if gt_key in chans else None, cams)


def _in_episode(rec: Recording, stamp_ns: int) -> bool:
    return stamp_ns >= rec.reset_ns and (rec.end_ns is None or stamp_ns <= rec.end_ns)


def _step_aligned(rec: Recording, stamp_ns: int) -> bool:
    t = (stamp_ns - rec.reset_ns) / 1e9
    return abs(t - round(t / rec.step_s) * rec.step_s) < STEP_TOL_S


def _meta(rec: Recording, perception: str, camera: str | None, **more: Any) -> dict[str, Any]:
    return {"perception": perception, "source": str(rec.path), "task": rec.task, "seed": rec.seed, "rig": rec.rig,
            "camera": camera, "step_s": rec.step_s, **more}


def _gripper(apertures: np.ndarray, close_below: float, open_above: float):
    states, events = grasp_events(apertures, close_below, open_above)
    return np.array([s == CLOSED for s in states]), events


# --------------------------------------------------------------------------- ground truth (named oracle)


def parse_groundtruth(rec: Recording, config: GraphConfig = GraphConfig()) -> DemoGraph:
    """The demonstration graph from the recording's simulator ground truth (a NAMED ORACLE)."""
    if rec.ground_truth_key is None:
        raise ValueError(f"{rec.path}: no ground truth ({keys.sim_ground_truth(rec.rig)}): recorded with --no-ground-truth? "
                         "use --perception learned")
    msgs = [decode(r.payload, GroundTruth, key=r.key) for r in read(rec.path, topics=[rec.ground_truth_key])]
    msgs = [m for m in msgs if _in_episode(rec, m.header.stamp_ns)]
    if len(msgs) < 2:
        raise ValueError(f"{rec.path}: {len(msgs)} ground-truth message(s) in the first episode, need at least 2")
    names = tuple(msgs[0].object_names)
    objects = np.full((len(msgs), len(names), 3), np.nan)
    hand = np.full((len(msgs), len(DEMO_HAND), 3), np.nan)
    for t, m in enumerate(msgs):
        pos = {n: p[:3] for n, p in zip(m.object_names, m.object_poses)}
        objects[t] = [pos.get(n, (np.nan,) * 3) for n in names]
        kp = dict(zip(m.keypoint_names, m.keypoints))
        hand[t] = [kp.get(n, (np.nan,) * 3) for n in DEMO_HAND]
    stamps = np.array([(m.header.stamp_ns - rec.reset_ns) / 1e9 for m in msgs])
    ap = np.array([m.aperture for m in msgs])
    gripper, events = _gripper(ap, CLOSE_BELOW, OPEN_ABOVE)
    meta = _meta(rec, "groundtruth", None, oracle="simulator ground truth: a named oracle, for evaluation and ablations",
                 grasp_thresholds=[CLOSE_BELOW, OPEN_ABOVE])
    return build(names, stamps, objects, np.zeros(objects.shape[:2], bool), hand, ap, gripper, events, meta, config)


def step_frames(rec: Recording, camera: str) -> list[RGBDFrame]:
    """The first episode's step-aligned frames of ``camera`` (undecodable ones logged and skipped)."""
    out, bad = [], 0
    for r in read(rec.path, topics=[rec.camera_keys[camera]]):
        try:
            f = decode(r.payload, RGBDFrame, key=r.key)
        except DecodeError as e:
            bad += 1
            log.warning("%s", e)
            continue
        if _in_episode(rec, f.header.stamp_ns) and _step_aligned(rec, f.header.stamp_ns):
            out.append(f)
    if bad:
        log.warning("%s: %d undecodable frame(s) skipped", rec.path, bad)
    return out


def assemble(rec: Recording, camera: str, models: dict[str, str], frames: list[RGBDFrame], results: list[dict[str, Any]],
             config: GraphConfig = GraphConfig()) -> DemoGraph:
    """The demonstration graph of the services' results, one dict (service -> message) per frame."""
    names = tuple(sorted({o.name for r in results if "objects" in r for o in r["objects"].objects}))
    T, n = len(frames), len(names)
    if not n:
        raise ValueError(f"{rec.path}: the objects service found no object in {T} frames")
    objects, stale = np.full((T, n, 3), np.nan), np.zeros((T, n), bool)
    hand, ap = np.full((T, len(DEMO_HAND), 3), np.nan), np.full(T, np.nan)
    h, w = frames[0].color.height, frames[0].color.width
    masks = np.zeros((T, n, h, w), bool)
    desc = None
    for t, r in enumerate(results):
        if "objects" in r:
            for o in r["objects"].objects:
                j = names.index(o.name)
                objects[t, j], stale[t, j] = o.centroid, o.stale
                if o.mask is not None and o.mask.shape == (h, w):
                    masks[t, j] = o.mask > 0
        if "hands" in r and r["hands"].detected:
            k = r["hands"]
            kp = dict(zip(k.keypoint_names, k.xyz))
            hand[t] = [kp.get(x, (np.nan,) * 3) for x in DEMO_HAND]
            ap[t] = k.aperture
        if "descriptors" in r:
            d = r["descriptors"].full()  # the frame's whole image (NaN off a cropped box)
            if desc is None:
                desc = np.zeros((T, *d.shape), np.float16)
            if d.shape == desc.shape[1:]:
                desc[t] = d
    # the grasp state per frame from the hands service's apertures (NaN: not measured), offline as
    # hands.node.parse_demonstration does: events dated at their onset, not grasp_dwell - 1 frames
    # later as the live service publishes them (a gripper that late closes after the hand lifts)
    states, events = demo_states(ap, CLOSE_BELOW, OPEN_ABOVE, DWELL)
    gripper = np.array([s == "closed" for s in states])
    views = {"depth": np.stack([f.depth_m() for f in frames]), "masks": masks,
             "K": np.stack([f.calibration.K for f in frames]), "pose": np.stack([f.calibration.pose for f in frames])}
    if desc is not None:
        views["descriptors"] = desc
    stamps = np.array([(f.header.stamp_ns - rec.reset_ns) / 1e9 for f in frames])
    ran = services_for(models)
    meta = _meta(rec, "learned", camera, models={s: models.get(s) or "(service default)" for s in ran},
                 missing_frames=[t for t, r in enumerate(results) if any(s not in r for s in ran)],
                 grasp_thresholds=[CLOSE_BELOW, OPEN_ABOVE])
    return build(names, stamps, objects, stale, hand, ap, gripper, events, meta, config, views)


