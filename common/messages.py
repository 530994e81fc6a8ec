"""The message schemas: what travels on the bus.

Every message is a dataclass registered with :func:`~common.codec.message` under a schema
name and version; the envelope (:class:`~common.codec.Header`, :class:`~common.codec.Message`)
and the msgpack codec (:func:`encode`, :func:`decode`) live in :mod:`common.codec` and are
re-exported here, so ``from common.messages import RGBDFrame, encode, decode`` keeps working.
New services add their schemas here (or in a module of their own that uses ``@message``).

Field names follow Foxglove's where a Foxglove type exists (``RawImage``: ``width``,
``height``, ``encoding``, ``step``, ``data``; ``CameraCalibration``: ``K``, ``D``,
``R``, ``P``, ``distortion_model``; ``frame_id``), so a Foxglove view is a mechanical
step later.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.codec import (  # noqa: F401 - re-exported: the codec's public names
    ENCODING_PREFIX,
    REGISTRY,
    ArraySpec,
    DecodeError,
    Header,
    M,
    Message,
    array,
    decode,
    encode,
    message,
    schema_of_encoding,
)

# --------------------------------------------------------------------------- Foxglove-shaped parts

IMAGE_ENCODINGS = {"rgb8": ("uint8", 3), "bgr8": ("uint8", 3), "mono8": ("uint8", 1), "16UC1": ("uint16", 1), "32FC1": ("float32", 1)}


@dataclass
class RawImage:
    """An uncompressed image (Foxglove ``RawImage`` minus timestamp/frame_id, which the header holds)."""

    width: int = 0
    height: int = 0
    encoding: str = "rgb8"
    step: int = 0
    data: np.ndarray = array(("uint8", "uint16", "float32"), None, default_factory=lambda: np.zeros((0, 0, 3), np.uint8))

    def __post_init__(self) -> None:
        if self.encoding not in IMAGE_ENCODINGS:
            raise ValueError(f"encoding {self.encoding!r}, expected one of {', '.join(IMAGE_ENCODINGS)}")
        dtype, channels = IMAGE_ENCODINGS[self.encoding]
        d = self.data
        want = (self.height, self.width) if channels == 1 else (self.height, self.width, channels)
        if d.dtype.name != dtype or d.shape != want:
            raise ValueError(f"data is {d.dtype.name}{d.shape}, encoding {self.encoding} at {self.width}x{self.height} needs {dtype}{want}")
        if self.step != self.width * channels * np.dtype(dtype).itemsize:
            raise ValueError(f"step {self.step} does not match width {self.width} of {self.encoding}")

    @classmethod
    def of(cls, data: np.ndarray, encoding: str) -> "RawImage":
        """Wrap ``data`` (H, W[, C]) as an image of ``encoding``; step is that of a packed row."""
        h, w = data.shape[:2]
        channels = data.shape[2] if data.ndim == 3 else 1
        return cls(width=w, height=h, encoding=encoding, step=w * channels * data.itemsize, data=data)


@dataclass
class CameraCalibration:
    """Pinhole intrinsics (Foxglove ``CameraCalibration``) plus the camera's pose in the world frame.

    ``pose`` is the 4x4 transform from camera to world (the table frame), camera axes in
    OpenCV convention: x right, y down, z forward.
    """

    width: int = 0
    height: int = 0
    distortion_model: str = "plumb_bob"
    D: np.ndarray = array("float64", (None,))
    K: np.ndarray = array("float64", (3, 3), default_factory=lambda: np.eye(3))
    R: np.ndarray = array("float64", (3, 3), default_factory=lambda: np.eye(3))
    P: np.ndarray = array("float64", (3, 4), default_factory=lambda: np.eye(3, 4))
    pose: np.ndarray = array("float64", (4, 4), default_factory=lambda: np.eye(4))

    @classmethod
    def pinhole(cls, K: np.ndarray, width: int, height: int, pose: np.ndarray | None = None) -> "CameraCalibration":
        K = np.asarray(K, dtype=np.float64)
        P = np.hstack([K, np.zeros((3, 1))])
        return cls(width=width, height=height, D=np.zeros(5), K=K, R=np.eye(3), P=P, pose=np.eye(4) if pose is None else np.asarray(pose, np.float64))


# --------------------------------------------------------------------------- the first stage's messages


@message("veg.RGBDFrame")
class RGBDFrame(Message):
    """One aligned colour + depth frame with its calibration. Depth in metres = value * depth_scale."""

    color: RawImage = field(default_factory=RawImage)
    depth: RawImage = field(default_factory=lambda: RawImage(encoding="16UC1", data=np.zeros((0, 0), np.uint16)))
    depth_scale: float = 0.001
    calibration: CameraCalibration = field(default_factory=CameraCalibration)

    def validate(self) -> None:
        if (self.color.width, self.color.height) != (self.depth.width, self.depth.height):
            raise ValueError(f"color is {self.color.width}x{self.color.height} but depth is {self.depth.width}x{self.depth.height}")
        if self.depth.encoding not in ("16UC1", "32FC1"):
            raise ValueError(f"depth encoding {self.depth.encoding!r}, expected 16UC1 or 32FC1")
        if not self.depth_scale > 0:
            raise ValueError(f"depth_scale {self.depth_scale} must be positive")

    def depth_m(self) -> np.ndarray:
        """Depth in metres as float32."""
        return self.depth.data.astype(np.float32) * np.float32(self.depth_scale)


@message("veg.RobotState", 2)
class RobotState(Message):
    """The robot after a reset or step. ``applied``: the action the simulator actually applied
    (after every limit); ``clamps``: the limits that changed it (empty: applied as commanded)."""

    t: int = 0
    joint_positions: np.ndarray = array("float64", (None,))
    ee_position: np.ndarray = array("float64", (3,), default_factory=lambda: np.zeros(3))
    ee_quaternion: np.ndarray = array("float64", (4,), default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    ee_yaw: float = 0.0
    ee_tilt: float = 0.0
    gripper: float = 0.08  # finger opening, m
    clamped: bool = False
    applied: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))
    clamps: list[str] = field(default_factory=list)


@message("veg.Action")
class Action(Message):
    """A 4-D action: Δxyz in metres plus yaw, gripper or tilt (see ``common.tasks.ActionSpace``)."""

    u: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))


@message("veg.GroundTruth", 2)
class GroundTruth(Message):
    """Simulator ground truth: for evaluation and named oracle ablations only, never for perception.

    ``aperture``: the hand's thumb-index tip distance or the robot's finger opening (m);
    ``grasped``/``grasping``: whether, and which object, the hand or gripper holds.
    """

    object_names: list[str] = field(default_factory=list)
    object_poses: np.ndarray = array("float64", (None, 7), default_factory=lambda: np.zeros((0, 7)))
    keypoint_names: list[str] = field(default_factory=list)
    keypoints: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    aperture: float = 0.0
    grasped: bool = False
    grasping: str = ""

    def validate(self) -> None:
        if len(self.object_names) != len(self.object_poses):
            raise ValueError(f"{len(self.object_names)} object names for {len(self.object_poses)} poses")
        if len(self.keypoint_names) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(self.keypoints)} keypoints")


@message("veg.Episode", 2)
class Episode(Message):
    """An episode event from the simulator: ``reset`` or ``end`` of an episode, with its settings.

    ``step_s``: simulated seconds per step; ``fps``: camera rate of the frames (0: one per
    step). Frames stamped ``reset stamp + k * step_s`` are step-aligned (after step k).
    """

    event: str = "reset"
    task: str = ""
    seed: int = 0
    variation: dict = field(default_factory=dict)
    success: bool = False
    step_s: float = 0.4
    fps: float = 0.0


@message("veg.ResetRequest")
class ResetRequest(Message):
    task: str = ""
    seed: int = 0
    variation: dict = field(default_factory=dict)


@message("veg.StepRequest")
class StepRequest(Message):
    u: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))


@message("veg.RpcError")
class RpcError(Message):
    """The reply of a procedure that failed: the error's type and message."""

    kind: str = ""
    text: str = ""


@message("veg.Empty")
class Empty(Message):
    """A request or reply with no fields."""


@message("veg.HandState")
class HandState(Message):
    """The simulated demonstrator's hand after a step: simulator ground truth, for evaluation only."""

    t: int = 0
    keypoint_names: list[str] = field(default_factory=list)
    keypoints: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    aperture: float = 0.0
    grasping: str = ""

    def validate(self) -> None:
        if len(self.keypoint_names) != len(self.keypoints):
            raise ValueError(f"{len(self.keypoint_names)} keypoint names for {len(self.keypoints)} keypoints")


@message("veg.RenderRequest")
class RenderRequest(Message):
    camera: str = "front"


@message("veg.EpisodeStatus", 2)
class EpisodeStatus(Message):
    """Where the simulator's episode stands. ``failed``: the success check's clauses that fail
    now, in words (v2)."""

    task: str = ""
    rig: str = ""
    t: int = 0
    episode_length: int = 0
    done: bool = False
    success: bool = False
    cameras: list[str] = field(default_factory=list)
    published: dict = field(default_factory=dict)  # key -> messages the simulator process has published on it
    failed: list[str] = field(default_factory=list)


@message("veg.IterationReport")
class IterationReport(Message):
    """One policy update of the controller: what it cost and how it stepped."""

    task: str = ""
    algorithm: str = ""
    cost_name: str = ""
    iteration: int = 0
    mean_cost: float = 0.0
    step_mult: float = 0.0


@dataclass
class ObjectDetection:
    """One object in one frame: an object node of the graph (``common.graph.nodes.ObjectNode``)."""

    name: str = ""
    score: float = 0.0
    centroid: np.ndarray = array("float64", (3,), default_factory=lambda: np.zeros(3))  # table frame, m
    box: np.ndarray = array("float64", (4,), default_factory=lambda: np.zeros(4))  # x0, y0, x1, y1 px (amodal)
    stale: bool = False  # not seen in this frame: the last known location (mask None)
    mask: np.ndarray | None = array("uint8", (None, None), default_factory=lambda: None)  # (H, W) 1 on the visible part


@message("veg.ObjectDetections")
class ObjectDetections(Message):
    """The objects found in one camera frame; the header is the source frame's (stamp, seq, frame_id)."""

    camera: str = ""
    model: str = ""  # model file the detections came from
    objects: list[ObjectDetection] = field(default_factory=list)
    infer_ms: float = 0.0

    def validate(self) -> None:
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ValueError(f"objects named twice: {names}")
        for o in self.objects:
            if not np.all(np.isfinite(o.centroid)):
                raise ValueError(f"object {o.name!r}: centroid {o.centroid.tolist()} is not finite")


@message("veg.HandKeypoints")
class HandKeypoints(Message):
    """The demonstrator's hand in one camera frame (services/hands); the header is the frame's.

    Per keypoint (``keypoint_names``: wrist, thumb_tip, index_tip, ...): pixels ``uv`` in the
    source frame, ``confidence`` in [0, 1], the table-frame point ``xyz`` (metres; NaN if never
    seen) and ``stale`` (True: not measured in this frame, ``xyz`` is the last known location).
    ``aperture``: thumb-index tip distance (m, NaN unknown); ``grasp``: "open" / "closed" (""
    until first known); ``event``: "grasp" / "release" when the state changed in this frame.
    """

    camera: str = ""
    backend: str = ""
    detected: bool = False
    keypoint_names: list[str] = field(default_factory=list)
    uv: np.ndarray = array("float64", (None, 2), default_factory=lambda: np.zeros((0, 2)))
    confidence: np.ndarray = array("float64", (None,))
    xyz: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    stale: np.ndarray = array("uint8", (None,), default_factory=lambda: np.zeros(0, np.uint8))
    aperture: float = float("nan")
    grasp: str = ""
    event: str = ""
    infer_ms: float = 0.0

    def validate(self) -> None:
        n = len(self.keypoint_names)
        for name in ("uv", "confidence", "xyz", "stale"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows for {n} keypoint names")
        if self.grasp not in ("", "open", "closed"):
            raise ValueError(f"grasp {self.grasp!r}: expected '', 'open' or 'closed'")
        if self.event not in ("", "grasp", "release"):
            raise ValueError(f"event {self.event!r}: expected '', 'grasp' or 'release'")

    def point(self, name: str) -> np.ndarray | None:
        """The table-frame point of keypoint ``name`` (None when unknown)."""
        if name not in self.keypoint_names:
            return None
        p = self.xyz[self.keypoint_names.index(name)]
        return p if np.all(np.isfinite(p)) else None


# --------------------------------------------------------------------------- perception


@message("veg.DescriptorImage")
class DescriptorImage(Message):
    """Dense per-pixel descriptors of one camera frame (services/descriptors).

    The header is the source frame's (stamp, frame_id, seq), so a consumer pairs it with that
    frame's depth; ``calibration`` is the frame's (K, pose) for lifting matched pixels.
    ``data`` is (h, W, D) at the frame's resolution, of the whole frame or of the box of it the
    service described (what stands on the table): ``origin`` (row, col) is where ``data[0, 0]`` sits
    in the frame; :meth:`at` reads pixels of the frame (NaN off the box), :meth:`full` gives the
    whole (H, W, D) image. ``model`` names the model file (the first 12 hex digits of its sha256).
    """

    data: np.ndarray = array(("float16", "float32"), (None, None, None), default_factory=lambda: np.zeros((0, 0, 3), np.float16))
    calibration: CameraCalibration = field(default_factory=CameraCalibration)
    model: str = ""
    origin: np.ndarray = array("int64", (2,), default_factory=lambda: np.zeros(2, np.int64))

    def validate(self) -> None:
        h, w = self.data.shape[:2]
        r0, c0 = (int(v) for v in self.origin)
        if r0 < 0 or c0 < 0:
            raise ValueError(f"origin {self.origin.tolist()}: must not be negative")
        if self.calibration.width and (r0 + h > self.calibration.height or c0 + w > self.calibration.width):
            raise ValueError(f"data is {w}x{h} at origin {self.origin.tolist()} but the calibration says "
                             f"{self.calibration.width}x{self.calibration.height}")

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of the frame (the calibration's; the data's own where it has none)."""
        if self.calibration.width:
            return int(self.calibration.height), int(self.calibration.width)
        return self.data.shape[0] + int(self.origin[0]), self.data.shape[1] + int(self.origin[1])

    def at(self, pixels: np.ndarray) -> np.ndarray:
        """(N, D) float32 descriptors at (N, 2) (row, col) frame pixels; NaN off the described box."""
        px = np.asarray(pixels, int).reshape(-1, 2) - self.origin
        h, w = self.data.shape[:2]
        inside = (px[:, 0] >= 0) & (px[:, 0] < h) & (px[:, 1] >= 0) & (px[:, 1] < w)
        out = np.full((len(px), self.data.shape[2]), np.nan, np.float32)
        out[inside] = self.data[px[inside, 0], px[inside, 1]]
        return out

    def full(self) -> np.ndarray:
        """(H, W, D) of the frame, NaN off the described box (float16 as sent)."""
        H, W = self.size
        r0, c0 = (int(v) for v in self.origin)
        if (r0, c0) == (0, 0) and self.data.shape[:2] == (H, W):
            return self.data
        out = np.full((H, W, self.data.shape[2]), np.nan, self.data.dtype)
        out[r0:r0 + self.data.shape[0], c0:c0 + self.data.shape[1]] = self.data
        return out


@message("veg.Embedding")
class Embedding(Message):
    """The TCN baseline's embedding of one camera frame (services/tcn; Sermanet et al.'s
    time-contrastive network): ``z`` (D,), unit length. The header is the source frame's, so the
    graph service joins it with the step's robot state. ``model`` names the model file (the first
    12 hex digits of its sha256); ``infer_ms`` the service's own time on the frame."""

    camera: str = ""
    z: np.ndarray = array("float32", (None,))
    model: str = ""
    infer_ms: float = 0.0

    def validate(self) -> None:
        if not np.all(np.isfinite(self.z)):
            raise ValueError("z: need finite values")


@message("veg.GraphState", 2)
class GraphState(Message):
    """The graph service's output for one step of a robot episode (services/graph).

    The header is the source camera frame's (stamp, seq, frame_id) when perception arrived, else
    the robot state's stamp. ``episode`` is the stamp (ns) of the episode's reset, ``step`` the
    robot state's ``t``: the controller matches a step's state by both. ``state`` is the
    controller's state vector (robot features, then the graph's anchor-relative offsets and
    point features: services/graph/README.md), NaN where a node is missing; ``cost_terms`` Eq. 1
    per layout block at this step (NaN: not counted), ``cost`` their sum (NaN when invalid or
    past the demonstration). ``valid`` False when a stream never arrived within the timeout or a
    node the state needs is missing; ``missing`` names them. ``wait_ms``: from the step's robot
    state to its last stream; ``graph_ms``: the graph's own computation; ``infer_ms``: the
    perception services' own processing of the step's frame, as they report it (the objects
    service's ``ObjectDetections.infer_ms``; 0 for the ground-truth oracle).

    The graph as drawn (v2): ``node_names`` with ``node_kinds`` ("anchor", "object", "hand") and
    their table-frame positions ``nodes`` (N, 3) (NaN where missing); ``edges`` (E, 2) the node
    indices of this step's attended edges (anchor first); ``term_names`` names each of
    ``cost_terms`` (``<kind>:<node>-<anchor>``, as the state layout's blocks).
    """

    episode: int = 0
    step: int = 0
    perception: str = ""
    state: np.ndarray = array("float64", (None,))
    cost_terms: np.ndarray = array("float64", (None,))
    cost: float = float("nan")
    valid: bool = False
    missing: list[str] = field(default_factory=list)
    wait_ms: float = 0.0
    graph_ms: float = 0.0
    infer_ms: float = 0.0
    node_names: list[str] = field(default_factory=list)
    node_kinds: list[str] = field(default_factory=list)
    nodes: np.ndarray = array("float64", (None, 3), default_factory=lambda: np.zeros((0, 3)))
    edges: np.ndarray = array("int64", (None, 2), default_factory=lambda: np.zeros((0, 2), np.int64))
    term_names: list[str] = field(default_factory=list)

    def validate(self) -> None:
        n = len(self.node_names)
        if len(self.node_kinds) != n or len(self.nodes) != n:
            raise ValueError(f"{n} node names, {len(self.node_kinds)} kinds and {len(self.nodes)} positions: one each per node")
        if len(self.edges) and (int(self.edges.min()) < 0 or int(self.edges.max()) >= n):
            raise ValueError(f"edges {self.edges.tolist()}: node indices must lie in [0, {n})")
        if self.term_names and len(self.term_names) != len(self.cost_terms):
            raise ValueError(f"{len(self.term_names)} term names for {len(self.cost_terms)} cost terms")
