"""Settings of the descriptors service and of its trainer."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import keys
from common.training import DEVICES

LOSSES = ("contrastive", "nce", "both")  # the trainer's losses (``loss.py``)


@dataclass(frozen=True)
class DescriptorsConfig:
    """The service: ``veg descriptors --model M.pt [--camera front]``."""

    model: str = field(default="", metadata={"help": "model file written by `veg train descriptors`"})
    camera: str = field(default="front", metadata={"help": "reads veg/<rig>/camera/<camera>/rgbd, writes veg/<rig>/descriptors/<camera>/image"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda or auto", "choices": DEVICES})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: torch's default, one per core); 1 measured fastest on the shared 2-core box"})
    crop_margin: int = field(default=16, metadata={"help": "run the net only on the box around what stands on the table (its mask from depth and the "
                                                            "frame's pose) plus this margin in px, and send only that box (its origin in the "
                                                            "frame); -1: the whole frame (pictures)"})

    def __post_init__(self) -> None:
        if not -1 <= self.crop_margin <= 200:
            raise ValueError(f"crop_margin {self.crop_margin}: -1 (whole frame) or in [0, 200] px")
        if not self.model:
            raise ValueError("--model is required (a file written by `veg train descriptors`)")
        keys.stream("robot", "descriptors", self.camera, "image")  # checks the camera name
        if self.device not in DEVICES:
            raise ValueError(f"device {self.device!r}: expected one of {', '.join(DEVICES)}")
        if not 0 <= self.threads <= 64:
            raise ValueError(f"threads {self.threads}: must be in [0, 64]")


@dataclass(frozen=True)
class TrainConfig:
    """``veg train descriptors``: the views, the network, the loss, the budget."""

    views: str = field(default="", metadata={"help": "views files written by `veg collect views` (comma-separated)"})
    out: str = field(default="out/descriptors.pt", metadata={"help": "model file to write"})
    dim: int = field(default=16, metadata={"help": "descriptor dimension D (DON: 3, the paper: 4; lite0: 16 and 32 scored alike, see the README)"})
    trunk: str = field(default="lite0", metadata={"help": "lite0 (the default: EfficientNet-Lite0 with ImageNet weights from its installed package, "
                                                           "fine-tuned), xfeat (XFeat's matching features from its installed package, fine-tuned), unet (trained from "
                                                           "scratch) or resnet34 (the paper's shape, not pretrained)"})
    frozen: bool = field(default=False, metadata={"help": "lite0, xfeat: train the head only, the pretrained trunk as it is"})
    trunk_lr: float = field(default=0.1, metadata={"help": "lite0, xfeat: the pretrained trunk's learning rate as a share of lr (fine-tuning, not retraining)"})
    canonical: bool = field(default=True, metadata={"help": "train and describe pose-canonical views: each frame turned so the table's +x axis "
                                                             "points right (from its K and pose); 180-degree turns are then not drawn"})
    base: int = field(default=8, metadata={"help": "unet: channels of the first level"})
    levels: int = field(default=5, metadata={"help": "unet: resolutions"})
    stride: int = field(default=2, metadata={"help": "unet: its finest level at 1/stride of the input (1, 2, 4), a full-resolution fine head"})
    norm: bool = field(default=False, metadata={"help": "unet: batch norm after each 3x3 conv"})
    pairs: int = field(default=4, metadata={"help": "image pairs per step (one forward pass)"})
    steps: int = field(default=3000, metadata={"help": "most steps (`pairs` image pairs each; the cosine schedule spans them or `seconds`, whichever ends first)"})
    seconds: float = field(default=300.0, metadata={"help": "stop after this much training time (0: steps only)"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate (cosine schedule over `steps`)"})
    matches: int = field(default=500, metadata={"help": "matches per pair (Dense Object Nets samples thousands; 1000 beat 64 here with per-match non-matches)"})
    nonmatches_per_match: int = field(default=150, metadata={"help": "non-matches per match (half on objects, half background)"})
    nonmatches: int = field(default=1000, metadata={"help": "shared non-matches per pair: B pixels of the crop, half on objects, half background, "
                                                         "each contrasted with every match (> 8 px from its true match); 0: nonmatches_per_match per match"})
    margin: float = field(default=0.5, metadata={"help": "non-match hinge margin M"})
    loss: str = field(default="nce", metadata={"help": "contrastive (Dense Object Nets' pixelwise loss), nce (each match classified among the pair's other matches and shared non-matches: loss.info_nce) or both (their sum)",
                                                       "choices": LOSSES})
    temperature: float = field(default=0.1, metadata={"help": "nce: softmax temperature on squared descriptor distances (0.1 and 1 scored alike)"})
    crop: int = field(default=96, metadata={"help": "train on crops this size around the matched objects (0: whole frames)"})
    background_p: float = field(default=0.5, metadata={"help": "probability of replacing an image's background by random texture"})
    flip_p: float = field(default=0.5, metadata={"help": "probability of turning an image by 180 degrees (both axes flipped)"})
    holdout: int = field(default=0, metadata={"help": "leave each scene's last N frames out of training"})
    seed: int = field(default=0, metadata={"help": "random seed"})
    device: str = field(default="cpu", metadata={"help": "cpu, cuda or auto", "choices": DEVICES})
    threads: int = field(default=1, metadata={"help": "torch CPU threads (0: torch's default, one per core); 1 measured fastest on the shared 2-core box"})

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps {self.steps}: must be at least 1")
        if not 1 <= self.pairs <= 64:
            raise ValueError(f"pairs {self.pairs}: must be in [1, 64]")
        if self.seconds < 0:
            raise ValueError(f"seconds {self.seconds}: must not be negative")
        if not 0 < self.trunk_lr <= 1:
            raise ValueError(f"trunk_lr {self.trunk_lr}: a share of lr in (0, 1]")
        if not self.lr > 0:
            raise ValueError(f"lr {self.lr}: must be positive")
        if self.matches < 1 or self.nonmatches_per_match < 2:
            raise ValueError("matches must be >= 1 and nonmatches_per_match >= 2")
        if not 0 <= self.nonmatches <= 100000:
            raise ValueError(f"nonmatches {self.nonmatches}: must be in [0, 100000]")
        if self.loss not in LOSSES:
            raise ValueError(f"loss {self.loss!r}: expected one of {', '.join(LOSSES)}")
        if not self.temperature > 0:
            raise ValueError(f"temperature {self.temperature}: must be positive")
        if not self.margin > 0:
            raise ValueError(f"margin {self.margin}: must be positive")
        if self.crop and not 32 <= self.crop <= 640:
            raise ValueError(f"crop {self.crop}: 0 or in [32, 640]")
        if self.canonical and not self.crop:
            raise ValueError("canonical: needs crop > 0 (turned frames differ in size, so whole frames cannot share a batch)")
        for name in ("background_p", "flip_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} {getattr(self, name)}: must be in [0, 1]")
        if self.holdout < 0:
            raise ValueError(f"holdout {self.holdout}: must not be negative")
        if self.device not in DEVICES:
            raise ValueError(f"device {self.device!r}: expected one of {', '.join(DEVICES)}")
        if not 0 <= self.threads <= 64:
            raise ValueError(f"threads {self.threads}: must be in [0, 64]")
