"""Settings of the objects service, its trainer and its parts (dataclasses; flags via common.config)."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import keys

DETECTORS = ("unet", "maskrcnn")


@dataclass(frozen=True)
class ProposalConfig:
    """Background subtraction (``proposals.py``)."""

    color_threshold: float = 18.0  # Lab distance counted as a change
    depth_threshold_m: float = 0.006  # nearer than the empty frame by this much
    min_area: int = 60  # pixels; smaller components are noise
    max_hole_fraction: float = 0.1  # holes below this fraction of a component's area are filled
    grabcut: bool = False
    max_match_distance: float = 0.6  # Bhattacharyya distance for matching across scenes

    def __post_init__(self) -> None:
        if not self.color_threshold > 0 or not self.depth_threshold_m > 0 or self.min_area < 1:
            raise ValueError("proposal thresholds must be positive")


@dataclass(frozen=True)
class SynthConfig:
    """Synthetic data (``synth.py``)."""

    max_shift: float = 0.35  # fraction of the image size an object moves from where it was seen
    scale: tuple[float, float] = (0.75, 1.35)
    max_rotation_deg: float = 30.0
    flip: float = 0.5  # probability of a horizontal flip per crop
    intensity: float = 0.25  # +- brightness/contrast gain
    p_drop: float = 0.1  # probability that an object is left out of an image
    p_overlap: float = 0.3  # probability that an object is pasted overlapping another
    distractors: tuple[int, int] = (0, 3)  # distractor crops per image (min, max)
    p_occluder: float = 0.6  # probability of a hand/gripper crop partly in front


@dataclass(frozen=True)
class UNetSettings:
    """The default detector: a compact U-Net, per-object semantic + amodal heads (``detector.py``)."""

    n_objects: int = 2
    width: int = 16  # channels of the first level; doubled per level
    levels: int = 3
    input_scale: float = 0.5  # the network sees the frame at this scale (320x240 -> 160x120)
    leak: float = 0.0  # LeakyReLU slope (0: ReLU)

    def __post_init__(self) -> None:
        if self.n_objects < 1 or self.width < 4 or not 1 <= self.levels <= 5 or not 0.1 <= self.input_scale <= 1.0 or not 0.0 <= self.leak < 1.0:
            raise ValueError(f"bad UNetSettings {self}")


@dataclass(frozen=True)
class DetectConfig:
    """Turning network outputs into detections (``node.py``)."""

    min_score: float = 0.5  # mean probability inside the mask
    min_area: int = 30  # pixels at full resolution
    depth_stat: str = "median"


@dataclass(frozen=True)
class ObjectsConfig:
    """The service: ``veg objects --model M.pt [--camera front] [--replica 0 --replicas 2]``."""

    model: str = field(default="", metadata={"help": "model file written by `veg train objects`"})
    camera: str = field(default="front", metadata={"help": "reads veg/<rig>/camera/<camera>/rgbd"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda or auto", "choices": ("cpu", "cuda", "auto")})
    replicas: int = field(default=1, metadata={"help": "replicas sharing the stream: this one takes frames with seq % replicas == replica; "
                                                        "0: by membership, index and count from the live copies' liveliness tokens "
                                                        "(docker compose --scale objects=N)"})
    replica: int = field(default=-1, metadata={"help": "this replica's index (-1: from VEG_REPLICA, set by `veg up objects objects`, else 0)"})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: one per core; 1 is faster on a shared, loaded CPU)"})
    min_score: float = field(default=0.5, metadata={"help": "drop detections scoring less"})
    snapshot: str = field(default="", metadata={"help": "write a PNG of the first processed frame with its detections drawn"})

    def __post_init__(self) -> None:
        if not self.model:
            raise ValueError("--model is required (a file written by `veg train objects`)")
        keys.stream("robot", "camera", self.camera, "rgbd")
        if self.replicas < 0:
            raise ValueError(f"replicas {self.replicas}: must be at least 1, or 0 (by membership)")
        if self.replicas == 0 and self.replica >= 0:
            raise ValueError(f"replica {self.replica} with replicas 0: by membership the index is not given")
        if self.replicas and self.replica >= self.replicas:
            raise ValueError(f"replica {self.replica}: must be below replicas {self.replicas}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score {self.min_score}: must be in [0, 1]")


@dataclass(frozen=True)
class TrainConfig:
    """``veg train objects``: steps, batch, network size and where the model goes (images are made afresh each step)."""

    out: str = field(default="out/objects.pt", metadata={"help": "model file to write"})
    names: tuple[str, ...] = field(default=(), metadata={"help": "object names, left to right in the first scene (default obj0, obj1, ...)"})
    steps: int = field(default=200, metadata={"help": "training steps"})
    batch: int = field(default=16, metadata={"help": "synthetic images (windows of them with --crop) per step"})
    lr: float = field(default=5e-3, metadata={"help": "learning rate"})
    crop: int = field(default=128, metadata={"help": "train on CROP x CROP windows of the synthetic frames (around an object 70 % of the time; 0: whole frames)"})
    dice: float = field(default=1.0, metadata={"help": "weight of the object classes' soft Dice loss added to the cross-entropy"})
    object_weight: float = field(default=1.0, metadata={"help": "cross-entropy weight of the object classes against the background's 1"})
    width: int = field(default=8, metadata={"help": "U-Net channels of the first level"})
    leak: float = field(default=0.1, metadata={"help": "LeakyReLU slope of the U-Net (0: ReLU)"})
    input_scale: float = field(default=0.4, metadata={"help": "the network sees frames at this scale (0.4: 320x240 -> 128x96)"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda or auto", "choices": ("cpu", "cuda", "auto")})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: one per core; 1 is faster on a shared, loaded CPU)"})
    detector: str = field(default="unet", metadata={"help": "unet (CPU default) or maskrcnn (needs torchvision, GPU hosts)", "choices": DETECTORS})
    seed: int = field(default=0, metadata={"help": "seed of the synthetic data and the initial weights"})
    max_seconds: float = field(default=0.0, metadata={"help": "stop training after this long (0: run all steps)"})
    grabcut: bool = field(default=False, metadata={"help": "refine proposals with GrabCut"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch < 1:
            raise ValueError("steps and batch must be at least 1")
        if self.crop < 0 or 0 < self.crop < 32:
            raise ValueError(f"crop {self.crop}: 0 (whole frames) or at least 32 pixels")
        if not self.object_weight > 0:
            raise ValueError(f"object_weight {self.object_weight}: must be positive")
        if self.detector not in DETECTORS:
            raise ValueError(f"detector {self.detector!r}: expected one of {', '.join(DETECTORS)}")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"names {self.names}: duplicates")
        for n in self.names:
            if not n or not n.replace("_", "").replace("-", "").isalnum():
                raise ValueError(f"object name {n!r}: use letters, digits, '_' or '-'")
