"""The graph service's streams, free of Zenoh: a robot rig's state and perception streams in, one
``GraphState`` per step out (``veg/<rig>/graph/state``).

Per step (``join.StepJoiner``): the robot state (``veg/<rig>/sim/robot/state``) and the object
nodes of the step's camera frame, joined by the frame's header; then

* gripper nodes by forward kinematics of the robot state (``state.robot_frame``);
* the controller's state (``state.full_state``): robot features + the graph's anchor-relative
  offsets in the demonstration's layout; point features read 0 where the task's point edges
  weigh 0 (no edge), as in the oracle harness;
* Eq. 1's terms at this step against the demonstration (``node.step_cost``, smoothed by the
  demonstration's ``GraphConfig.alpha``), for logs and pictures; the controller computes its
  cost from the state itself (``GraphCost``);
* published with the SOURCE frame's header, ``episode``/``step`` for the controller's match,
  ``valid`` False and ``missing`` naming the stream or node when something never came.

A step whose perception never arrives is published invalid after ``timeout_s`` and logged in
one line naming the missing stream's key (rate-limited per stream).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from common import keys
from common.messages import DescriptorImage, Embedding, GraphState, Header, Message, ObjectDetections, RGBDFrame, RobotState
from common.robot_features import robot_features
from common.finite import nonfinite_fields
from common.workers import LogThrottle
from common.graph.attention import active_blocks, demo_frame
from common.graph.carry import HeldObjects
from common.graph.drawing import drawn_graph
from services.graph.config import GraphServiceConfig
from common.graph.demo import ImitationDemo
from services.graph.join import Step, StepJoiner
from common.graph.nodes import ObjectNode, object_nodes, step_cost
from common.graph.points import live_point_feature, sample_demo_points
from common.graph.state import full_state, robot_frame

ROBOT = "robot"
STREAM_TYPES = {"objects": ObjectDetections, "descriptors": DescriptorImage, "frame": RGBDFrame, "embedding": Embedding}  # what each joined stream carries


def stream_keys(rig: str, config: GraphServiceConfig, points: bool = False) -> dict[str, str]:
    """The perception streams the graph joins, by name: the key each is read from; ``points``: the
    descriptor images and the camera frames (their depth lifts matched points) too."""
    objects = keys.groundtruth_objects if config.perception == "groundtruth" else keys.objects_detections
    out = {"objects": objects(rig, config.camera)}
    if points:
        out.update(descriptors=keys.descriptors_image(rig, config.camera), frame=keys.camera_rgbd(rig, config.camera))
    if config.embedding:  # the TCN baseline's
        out["embedding"] = keys.tcn_embedding(rig, config.camera)
    return out


def check_point_demo(demo: ImitationDemo) -> None:
    """A task whose point edges weigh > 0 needs a demonstration with its frames' descriptor views."""
    if demo.weights.point <= 0:
        return
    views = demo.frames.views if demo.frames is not None else {}
    if "descriptors" not in views:
        raise ValueError(f"task {demo.task}: point edges weigh {demo.weights.point}; point nodes need the demonstration's "
                         "descriptor images (parse it with learned perception and --descriptors-model M.pt)")


class GraphService:
    """Joins a rig's streams per step and publishes each step's ``GraphState`` through ``publish(msg)``."""

    def __init__(self, demo: ImitationDemo, config: GraphServiceConfig, rig: str, publish: Callable[[Message], None],
                 log: logging.Logger | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        if keys.rig_kind(rig) != "robot":
            raise ValueError(f"rig {rig!r}: the graph service runs on robot rigs (the demonstration's graph is the --demo file)")
        check_point_demo(demo)
        self.demo, self.config, self.rig, self.publish = demo, config, rig, publish
        self.points = demo.weights.point > 0
        self.keys = stream_keys(rig, config, self.points)
        self.point_settings = config.points()
        if self.points:  # sampled once per demonstration frame, kept with their descriptors
            self._demo_points = sample_demo_points(demo.frames.views, demo.frames.names, self.point_settings.n_points)
            self._frame_of = demo.frame_indices()
            self._turn = math.radians(float((demo.registration or {}).get("turn_deg", 0.0)))
            self._rng = np.random.default_rng(0)
            self.point_pairs: list[int] = []
        self.joiner = StepJoiner(tuple(self.keys), config.timeout_s)
        self.log = log or logging.getLogger("veg.graph")
        self._throttle = LogThrottle(self.log)
        self._lock = threading.Lock()
        self.clock = clock
        self.published = self.invalid = self.rejected = 0
        self._seen_episode: int | None = None
        self._seen: set[str] = set()  # objects detected fresh (not stale) in that episode
        self._held = HeldObjects()
        self._term_names = [f"{b.kind}:{b.node}-{b.anchor}" for b in demo.layout.blocks]
        self._active = np.stack([active_blocks(demo.layout, row) for row in demo.plan.anchors])

    # ------------------------------------------------------------- inputs (any thread)

    def on_robot(self, msg: RobotState) -> None:
        bad = nonfinite_fields(msg)
        if bad:  # refused where it enters, counted; the step it belongs to times out as invalid
            with self._lock:
                self.rejected += 1
            self._throttle("rejected", logging.WARNING, "robot state t=%d refused: non-finite %s (%d so far)", msg.t, ", ".join(bad), self.rejected)
            return
        with self._lock:
            self.joiner.add_robot(msg, self.clock())
        self.tick()

    def on_stream(self, name: str) -> Callable[[Message], None]:
        def handler(msg: Message) -> None:
            with self._lock:
                self.joiner.add(name, msg, self.clock())
            self.tick()
        return handler

    def tick(self) -> None:
        """Hand out the steps that are ready (complete, or timed out); call now and then too."""
        with self._lock:
            ready = self.joiner.pop(self.clock())
            for s in ready:  # published under the lock: steps go out in order
                self.publish(self.state(s))

    def stats(self) -> dict:
        out = {"published": self.published, "invalid": self.invalid, "rejected": self.rejected, "carried": self._held.carried,
               **self.joiner.stats.as_dict()}
        if self.points and self.point_pairs:
            out["point_pairs_median"] = float(np.median(self.point_pairs[-200:]))
        return out

    # ------------------------------------------------------------- one step

    def _this_episodes(self, objs: dict[str, ObjectNode], episode: int | None) -> dict[str, ObjectNode]:
        """The object nodes, less stale ones never seen fresh in this episode: a detector keeps an object's
        last known location through a miss (the paper's stale node), but it does not know where episodes
        begin, so at a reset it would hand over where the object was in the previous episode."""
        if episode != self._seen_episode:
            self._seen_episode, self._seen = episode, set()
        self._seen |= {n for n, o in objs.items() if not o.stale}
        return {n: o for n, o in objs.items() if not o.stale or n in self._seen}

    def _phi(self, s: Step, objs: dict[str, ObjectNode], t: int) -> dict[str, float]:
        """phi per point-block anchor at robot step ``t``: 0 where the block is not attended at this step
        (no edge), NaN where its nodes are missing (the step goes invalid, naming them)."""
        lay = self.demo.layout
        phi = {b.anchor: 0.0 for b in lay.point_blocks()}
        if not 0 <= t < self.demo.T or "descriptors" not in s.streams or "frame" not in s.streams:
            return phi
        i = int(self._frame_of[t])
        desc, frame = s.streams["descriptors"], s.streams["frame"]
        depth = frame.depth_m()
        K, T = desc.calibration.K, desc.calibration.pose
        d_row = self._demo_points[i]
        k_of = {n: k for k, n in enumerate(self.demo.frames.names)}
        for b_i, b in enumerate(lay.blocks):
            if b.kind != "point" or not self._active[t][b_i]:
                continue
            node, demo_pts = objs.get(b.anchor), d_row.get(b.anchor)
            track = self.demo.frames.tracks[i, k_of[b.anchor]] if b.anchor in k_of else np.full(3, np.nan)
            if node is None or node.mask is None or demo_pts is None or not np.all(np.isfinite(track)):
                phi[b.anchor] = float("nan")
                continue
            phi[b.anchor], pairs = live_point_feature(demo_pts, track, self._turn, desc.data, node.mask > 0, depth, K, T,
                                                      node.centroid, self.point_settings, self._rng, desc.origin)
            self.point_pairs.append(pairs)
        return phi

    def state(self, s: Step) -> GraphState:
        t0 = time.perf_counter()
        d, lay = self.demo, self.demo.layout
        robot: RobotState = s.robot
        missing = list(s.missing)
        for name in missing:
            self._throttle(f"missing {name}", logging.WARNING,
                           "step %d of episode %s: no %s message on %s within %.1f s of the robot state: step marked invalid",
                           robot.t, s.episode, name, self.keys[name], self.config.timeout_s)
        objs = self._this_episodes(object_nodes(s.streams["objects"], masks=self.points), s.episode) if "objects" in s.streams else {}
        if self.config.carry:  # a stale object in the closed gripper moves with it (common/graph/carry.py)
            objs = self._held.update(objs, robot.ee_position, robot.gripper, s.episode)
        frame = robot_frame(objs, robot)
        phi = {b.anchor: 0.0 for b in lay.point_blocks()}  # where point edges weigh 0: no point nodes
        if self.points and "objects" in s.streams:
            phi = self._phi(s, objs, robot.t)
        x = full_state(robot_features(robot), frame, lay, phi)
        if self.config.embedding:  # the TCN baseline's state: the embedding after the graph's (NaN while it is missing)
            e = s.streams.get("embedding")
            z = np.asarray(e.z, np.float64) if e is not None else np.full(self.config.embedding, np.nan)
            if z.shape != (self.config.embedding,):
                missing.append(f"embedding of {self.config.embedding} values (got {z.size})")
                z = np.full(self.config.embedding, np.nan)
            x = np.concatenate([x, z])
        if "objects" in s.streams:
            gone = [o for o in lay.objects if o not in objs]
            if gone:
                missing += [f"object {o}" for o in gone]
                self._throttle("missing nodes", logging.WARNING, "step %d of episode %s: object node(s) %s not detected: step marked invalid",
                               robot.t, s.episode, ", ".join(gone))
        valid = not missing and bool(np.all(np.isfinite(x)))
        terms, cost = np.zeros(0), float("nan")
        if "objects" in s.streams and 0 <= robot.t < d.T:
            sc = step_cost(demo_frame(d.plan, robot.t), frame, lay, self._active[robot.t], d.weights, d.config,
                           alpha=d.config.alpha, phi=phi)
            terms, cost = sc.terms, sc.value
        src = next(iter(s.streams.values())).header if s.streams else robot.header
        names, kinds, pos, edges = drawn_graph(frame, d.plan.names, d.plan.anchors[robot.t] if 0 <= robot.t < d.T else None, lay)
        out = GraphState(header=Header(src.stamp_ns, src.frame_id, src.seq), episode=int(s.episode or 0), step=int(robot.t),
                         perception=self.config.perception, state=x, cost_terms=np.asarray(terms, np.float64), cost=float(cost),
                         valid=valid, missing=missing, wait_ms=s.wait_ms, graph_ms=1000.0 * (time.perf_counter() - t0),
                         infer_ms=float(sum(getattr(m, "infer_ms", 0.0) for m in s.streams.values())),
                         node_names=names, node_kinds=kinds, nodes=pos, edges=edges,
                         term_names=self._term_names if len(terms) == len(self._term_names) else [])
        self.published += 1
        self.invalid += not valid
        return out
