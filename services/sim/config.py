"""Configuration of the simulator: the engine settings and the scene variation.

Two dataclasses:

* :class:`SimConfig` - how the simulator runs (renderer, resolution, physics sub-steps).
  Fixed for the life of a :class:`~services.sim.node.SimNode`.
* :class:`SceneConfig` - what the scene looks like; passed at every ``reset`` so each
  episode can vary (seeded start perturbation, clutter, object substitution, camera
  poses, lighting, colours).

Both parse from plain dicts (``from_dict``) and from ``key=value`` strings
(``parse_overrides``), raising ``ValueError`` that names the offending field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence, TypeVar

from common import keys
from common.fields import FieldType, Kind, fields_of

RENDERERS = ("tiny", "egl")
RIGS = keys.RIGS  # the scenes a rig may be built as (common.keys.rig_kind)
BLOCKS = ("octagon", "square")  # "square" is the paper's smaller, flatter orange block
CANS = ("can", "tall_can")  # "tall_can": the novel container for pouring
ROBOT_GRIPPERS = ("task", "open", "closed")
RESOLUTIONS = ((320, 240), (640, 480))


def _check_vec(name: str, v: Sequence[float], n: int, lo: float = -math.inf, hi: float = math.inf) -> None:
    if len(v) != n or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
        raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
    if any(not lo <= x <= hi for x in v):
        raise ValueError(f"{name} entries must be in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class CameraPose:
    """A fixed camera looking from ``eye`` at ``target`` (table frame, metres)."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float = 50.0  # vertical field of view
    near: float = 0.05
    far: float = 3.0

    def __post_init__(self) -> None:
        _check_vec("eye", self.eye, 3)
        _check_vec("target", self.target, 3)
        if not 5.0 <= self.fov_deg <= 150.0:
            raise ValueError(f"fov_deg must be in [5, 150], got {self.fov_deg}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")
        d = [a - b for a, b in zip(self.target, self.eye)]
        if math.hypot(*d) < 1e-6:
            raise ValueError("camera eye and target coincide")


# Camera poses in the table frame (origin on the table top at the workspace centre,
# x pointing away from the robot, y to the robot's left, z up). The robot's base
# sits at x = -0.55.
FRONT_CAMERA = CameraPose(eye=(0.42, 0.0, 0.5), target=(-0.12, 0.0, 0.04), fov_deg=55.0)
SIDE_CAMERA = CameraPose(eye=(0.0, -0.5, 0.4), target=(-0.02, 0.0, 0.03), fov_deg=55.0)
DEMO_CAMERA = CameraPose(eye=(0.38, 0.14, 0.38), target=(-0.03, 0.0, 0.03), fov_deg=50.0)


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer/EGL lighting parameters (see ``getCameraImage``)."""

    direction: tuple[float, float, float] = (0.4, -0.3, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.45
    specular: float = 0.05
    shadows: bool = False

    def __post_init__(self) -> None:
        _check_vec("direction", self.direction, 3)
        _check_vec("color", self.color, 3, lo=0.0, hi=1.0)
        for name in ("ambient", "diffuse", "specular"):
            v = getattr(self, name)
            if not 0.0 <= v <= 2.0:
                raise ValueError(f"lighting.{name} must be in [0, 2], got {v}")


@dataclass(frozen=True)
class SimConfig:
    """Engine settings of one simulator instance."""

    renderer: str = field(default="tiny", metadata={"help": "tiny (pybullet's CPU renderer) or egl (hardware OpenGL via EGL)", "choices": RENDERERS})
    width: int = field(default=320, metadata={"help": "camera image width (320x240 or 640x480)"})
    height: int = field(default=240, metadata={"help": "camera image height"})
    substeps: int = field(default=96, metadata={"help": "physics sub-steps per 0.4 s control step (96: 240 Hz)"})
    ik_every: int = field(default=8, metadata={"help": "re-solve IK on the interpolated target every this many sub-steps"})
    solver_iterations: int = field(default=50, metadata={"help": "physics solver iterations per sub-step"})
    gui: bool = field(default=False, metadata={"help": "open pybullet's GUI window"})

    def __post_init__(self) -> None:
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {self.renderer!r}")
        if (self.width, self.height) not in RESOLUTIONS:
            raise ValueError(f"width x height must be one of {RESOLUTIONS}, got {self.width}x{self.height}")
        if not 8 <= self.substeps <= 2000:
            raise ValueError(f"substeps must be in [8, 2000], got {self.substeps}")
        if not 1 <= self.ik_every <= self.substeps:
            raise ValueError(f"ik_every must be in [1, substeps], got {self.ik_every}")
        if not 1 <= self.solver_iterations <= 1000:
            raise ValueError(f"solver_iterations must be in [1, 1000], got {self.solver_iterations}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "SimConfig":
        return _from_dict(cls, d)


@dataclass(frozen=True)
class SceneConfig:
    """Per-episode variation of the scene. All randomness derives from the reset seed."""

    # Start perturbation: every object's xy and the end effector's xyz are displaced
    # uniformly within a ball of this diameter (paper: 6 cm).
    perturbation_diameter: float = 0.06
    yaw_jitter: float = 0.0  # objects' start yaw jitter, +- radians (0: none)
    clutter: int = 0  # number of distractor objects
    block: str = "octagon"  # object substitution for pushing/stacking
    can: str = "can"  # object substitution for pouring
    n_spheres: int = 12  # the "liquid" in the can
    robot_camera: CameraPose = FRONT_CAMERA
    demo_camera: CameraPose = DEMO_CAMERA
    side_camera: CameraPose = SIDE_CAMERA
    lighting: Lighting = field(default_factory=Lighting)
    table_color: tuple[float, float, float, float] = (0.62, 0.6, 0.58, 1.0)
    background_color: tuple[float, float, float, float] = (0.3, 0.32, 0.36, 1.0)
    demo_table_color: tuple[float, float, float, float] | None = None  # None: table_color
    # Printed surface texture on the task's blocks (grain, a glyph per face) and cans (label,
    # seam); False: the plain single-coloured primitives (an ablation for point descriptors).
    textures: bool = True
    # Robot gripper at reset: "task" (the task's layout: open for pushing), "open" or "closed".
    # Push tasks have no gripper action, so this is their gripper for the whole episode: the
    # behavioural cloning of the demonstrator's pinch (fingers closed) for the graph cost.
    robot_gripper: str = "task"
    # Robot end effector's start yaw (rad) for tasks whose hand points down; None: the task's.
    robot_yaw: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.perturbation_diameter <= 0.2:
            raise ValueError(f"perturbation_diameter must be in [0, 0.2] m, got {self.perturbation_diameter}")
        if not 0.0 <= self.yaw_jitter <= math.pi:
            raise ValueError(f"yaw_jitter must be in [0, pi], got {self.yaw_jitter}")
        if not 0 <= self.clutter <= 12:
            raise ValueError(f"clutter must be in [0, 12], got {self.clutter}")
        if self.block not in BLOCKS:
            raise ValueError(f"block must be one of {BLOCKS}, got {self.block!r}")
        if self.can not in CANS:
            raise ValueError(f"can must be one of {CANS}, got {self.can!r}")
        if self.robot_yaw is not None and not (math.isfinite(self.robot_yaw) and abs(self.robot_yaw) <= math.pi):
            raise ValueError(f"robot_yaw must be None or an angle in [-pi, pi], got {self.robot_yaw}")
        if self.robot_gripper not in ROBOT_GRIPPERS:
            raise ValueError(f"robot_gripper must be one of {ROBOT_GRIPPERS}, got {self.robot_gripper!r}")
        if not 1 <= self.n_spheres <= 30:
            raise ValueError(f"n_spheres must be in [1, 30], got {self.n_spheres}")
        for name in ("table_color", "background_color"):
            _check_vec(name, getattr(self, name), 4, lo=0.0, hi=1.0)
        if self.demo_table_color is not None:
            _check_vec("demo_table_color", self.demo_table_color, 4, lo=0.0, hi=1.0)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "SceneConfig":
        """Build from a (possibly nested) dict; unknown or malformed fields raise ValueError."""
        return _from_dict(cls, d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


T = TypeVar("T")


def parse_overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``["clutter=3", "lighting.ambient=0.4", "robot_camera.eye=0.6,0,0.5"]`` -> nested dict.

    Values are parsed as numbers, comma-separated tuples of numbers, booleans, or kept
    as strings; the dataclass then validates them.
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        if "=" not in pair:
            raise ValueError(f"override {pair!r} is not of the form key=value")
        key, raw = pair.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ValueError(f"override {pair!r} has an empty key")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {pair!r} conflicts with an earlier one")
        node[parts[-1]] = _parse_scalar(raw.strip())
    return out


def _parse_scalar(raw: str) -> Any:
    low = raw.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    if "," in raw:
        return tuple(_parse_scalar(x.strip()) for x in raw.split(","))
    for conv in (int, float):
        try:
            return conv(raw)
        except ValueError:
            pass
    return raw


def _from_dict(cls: type[T], d: Mapping[str, Any] | None, prefix: str = "") -> T:
    if d is None:
        return cls()
    if isinstance(d, cls):
        return d
    if not isinstance(d, Mapping):
        raise ValueError(f"{prefix.rstrip('.') or cls.__name__} must be a mapping, got {type(d).__name__}")
    walked = {f.name: f for f in fields_of(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        path = f"{prefix}{key}"
        f = walked.get(key)
        if f is None:
            raise ValueError(f"unknown field {path!r}; known fields: {', '.join(sorted(walked))}")
        if f.type.kind is Kind.NESTED and isinstance(value, Mapping):
            base = f.default()
            if base is dataclasses.MISSING:
                raise ValueError(f"field {key!r} of {cls.__name__} has no default to override")
            value = {**dataclasses.asdict(base), **value}  # partial nested override
        kwargs[key] = _coerce(f.type, value, path)
    try:
        return cls(**kwargs)
    except ValueError as e:
        raise ValueError(f"{prefix}{e}" if prefix else str(e)) from None
    except TypeError as e:
        raise ValueError(f"{prefix or cls.__name__}: {e}") from None


def _coerce(ft: FieldType, value: Any, path: str) -> Any:
    """Convert ``value`` to the field type ``ft`` (walked by common.fields); ValueError names ``path``."""
    if value is None:
        if ft.optional:
            return None
        raise ValueError(f"field {path!r} must not be None")
    k = ft.kind
    if k is Kind.NESTED:
        return _from_dict(ft.cls, value, prefix=f"{path}.")  # type: ignore[arg-type]
    try:
        if k is Kind.TUPLE:
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise TypeError
            if not ft.variadic and len(value) != len(ft.items):
                raise TypeError
            items = ft.items * len(value) if ft.variadic else ft.items
            return tuple(_coerce(i, v, f"{path}[{n}]") for n, (i, v) in enumerate(zip(items, value)))
        if k is Kind.BOOL:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if k is Kind.INT:
            if isinstance(value, bool) or float(value) != int(value):
                raise TypeError
            return int(value)
        if k is Kind.FLOAT:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if k is Kind.STR:
            if not isinstance(value, str):
                raise TypeError
            return value
    except (TypeError, ValueError):
        raise ValueError(f"field {path!r} has a malformed value {value!r} (expected {ft})") from None
    raise ValueError(f"field {path!r} of type {ft} cannot be set by an override")


@dataclass(frozen=True)
class SimServiceConfig:
    """What the sim service publishes (``veg/<rig>/...``) around its :class:`SimConfig` world."""

    rig: str = field(default="robot", metadata={"help": "workspace served: demo, robot or robot-N"})
    cameras: tuple[str, ...] = field(default=("front",), metadata={"help": "cameras rendered and published after each reset and step"})
    publish_frames: bool = field(default=True, metadata={"help": "publish camera frames after each reset and step"})
    ground_truth: bool = field(default=True, metadata={"help": "publish simulator ground truth on veg/<rig>/sim/groundtruth/scene"})
    fps: float = field(default=0.0, metadata={"help": "demo rig: camera rate; also render and publish frames within each 0.4 s step "
                                                      "(the paper's camera: 25). 0: one frame per step"})
    perception: str = field(default="none", metadata={
        "help": "'groundtruth' (a NAMED ORACLE, for evaluation and ablations only): also publish the graph's node messages "
                "(ObjectDetections; HandKeypoints on the demo rig) from simulator ground truth on veg/<rig>/sim/groundtruth/"
                "{objects,hands}/<camera>/..., each with its camera frame's header. 'none': no such streams",
        "choices": ("none", "groundtruth")})
    wait_subscribers_s: float = field(default=0.0, metadata={"help": "before the first message on each key, wait up to this long for a "
                                                                      "subscriber to match (veg demo record: its recorder). 0: publish at once"})
    block_streams: bool = field(default=False, metadata={"help": "publish every stream with Zenoh's blocking congestion control: a put "
                                                                 "waits for a congested link instead of dropping the sample (veg demo "
                                                                 "record: the recording is the product, not a control loop; a subscriber "
                                                                 "stopped for Zenoh's wait_before_close, 5 s, has its link closed). "
                                                                 "Default: drop, so a frozen subscriber never holds up a step"})
    frame_history_mb: float = field(default=48.0, metadata={"help": "MB of camera frames kept per camera (zenoh.ext history) for a "
                                                                  "subscriber that missed them (a recorder paused or restarted fetches them "
                                                                  "again): 48 MB holds 125 frames at 320x240, about 20 s of a robot rig; "
                                                                  "at least 8 frames"})
    action_max_age_s: float = field(default=1.0, metadata={"help": "an action on the action stream stamped longer ago than this (or "
                                                                    "unstamped) is not applied: the robot holds still, and it is counted. "
                                                                    "Assumes the senders' clocks agree within it (NTP across hosts); 0: no check"})

    def __post_init__(self) -> None:
        kind = keys.rig_kind(self.rig)
        if not 0 <= self.action_max_age_s <= 3600:
            raise ValueError(f"action_max_age_s {self.action_max_age_s}: 0 (no check) to 3600 s")
        if not (math.isfinite(self.frame_history_mb) and 0 <= self.frame_history_mb <= 4096):
            raise ValueError(f"frame_history_mb {self.frame_history_mb}: 0 (8 frames) to 4096 MB")
        if not 0 <= self.wait_subscribers_s <= 600:
            raise ValueError(f"wait_subscribers_s {self.wait_subscribers_s}: 0 to 600 s")
        if not (self.fps >= 0 and self.fps < 1000):
            raise ValueError(f"fps {self.fps}: expected 0 (one frame per step) or a camera rate below 1000")
        if self.fps > 0 and kind != "demo":
            raise ValueError(f"fps {self.fps}: frames within steps are for the demo rig; robot rigs publish one per step")
        for c in self.cameras:
            keys.camera_rgbd(self.rig, c)
        if self.perception not in ("none", "groundtruth"):
            raise ValueError(f"perception {self.perception!r}: expected 'none' or 'groundtruth' (the named oracle)")
        if self.perception == "groundtruth" and not self.publish_frames:
            raise ValueError("perception groundtruth: its node messages carry the camera frames' headers, so publish_frames must be on")

    @property
    def scene_rig(self) -> str:
        """``demo`` for demonstration rigs, ``robot`` for every robot worker (robot, robot-1, ...)."""
        return keys.rig_kind(self.rig)
