"""The per-scene detector trained from training scenes (objects, empty workspace, bare table): proposals by
background subtraction, named and matched across scenes, synthetic augmentations, the U-Net fitted and saved
(``veg train objects``' core; ``train.py`` is its command line)."""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common import training
from common.messages import RGBDFrame
from services.objects import proposals as pr
from services.objects.config import ProposalConfig, SynthConfig, TrainConfig, UNetSettings
from services.objects.detector import UNet, to_tensor, unet_loss
from services.objects.geometry import surface_offsets
from services.objects.synth import Generator, SceneSource, crop_of

log = logging.getLogger("veg.objects.train")


@dataclass
class TrainingScene:
    frame: RGBDFrame  # with the objects
    empty: RGBDFrame | None  # the empty workspace (hand or robot still there); None: fit the table plane
    bare: RGBDFrame | None = None  # the bare table, for the occluder crop
    plane_roi: tuple[int, int, int, int] | None = None  # empty None: where the table top shows


def _proposals(s: TrainingScene, i: int, cfg: ProposalConfig):
    """(proposals, empty-workspace colour image) of one scene."""
    if s.empty is None:
        from services.objects.plane import plane_foreground

        fg, background = plane_foreground(s.frame, s.plane_roi)
        return pr.components(s.frame, fg, cfg, i), background
    return pr.propose(s.frame, s.empty, cfg, i), s.empty.color.data


def scene_sources(scenes: list[TrainingScene], names: tuple[str, ...] = (), cfg: ProposalConfig = ProposalConfig(),
                  named_first: list | None = None):
    """Proposals of every scene, named and matched; returns (sources, names, proposals per scene).
    ``named_first``: scene 1's proposals, already named (``named_by_layout``)."""
    if not scenes:
        raise ValueError("no training scenes")
    found = [_proposals(s, i, cfg) for i, s in enumerate(scenes)]
    first = list(named_first) if named_first is not None else pr.name_proposals(found[0][0], names)
    if not first:
        raise ValueError("scene 1: background subtraction found no object (are the two frames the same view, one without the objects?)")
    per_scene = [first] + [pr.match(first, props, cfg.max_match_distance) for props, _ in found[1:]]
    object_names = [p.name for p in first]
    sources = []
    for s, props, (_, background) in zip(scenes, per_scene, found):
        rgb = s.frame.color.data
        occ = []
        if s.bare is not None and s.empty is not None:
            occ = [crop_of(s.empty.color.data, o.mask) for o in pr.propose(s.empty, s.bare, cfg)[:1]]
        sources.append(SceneSource(background.copy(), {p.name: crop_of(rgb, p.mask) for p in props}, occ))
    return sources, object_names, per_scene


def fit(sources: list[SceneSource], names: list[str], cfg: TrainConfig, synth: SynthConfig = SynthConfig()):
    """Train a U-Net on synthetic images over ``sources``; returns (model, settings, stats)."""
    torch.manual_seed(cfg.seed)
    training.set_threads(cfg.threads)
    device = training.choose_device(cfg.device)
    gen = Generator(sources, names, synth, cfg.seed)
    settings = UNetSettings(n_objects=len(names), width=cfg.width, input_scale=cfg.input_scale, leak=cfg.leak)
    model = UNet(settings)

    def batch(_step: int):
        ss = [gen.sample() for _ in range(cfg.batch)]
        if cfg.crop:
            ss = [gen.crop(s, cfg.crop) for s in ss]
        x = to_tensor([s.rgb for s in ss], device)
        sem = torch.from_numpy(np.stack([s.semantic for s in ss])).to(device)
        am = torch.from_numpy(np.stack([s.amodal for s in ss])).to(device).float()
        return x, sem, am

    stats = training.train(model, functools.partial(unet_loss, object_weight=cfg.object_weight, dice=cfg.dice), batch, cfg.steps, lr=cfg.lr, device=device, progress=cfg.progress,
                           desc="objects", max_seconds=cfg.max_seconds)
    return model, settings, stats


def train_and_save(scenes: list[TrainingScene], cfg: TrainConfig, proposal: ProposalConfig | None = None,
                   synth: SynthConfig = SynthConfig(), first: list | None = None) -> tuple[Path, training.TrainStats, list[str]]:
    """Train and save the detector of ``scenes``; ``first``: scene 1's proposals already named (else named by ``cfg.names``)."""
    proposal = proposal or ProposalConfig(grabcut=cfg.grabcut)
    if cfg.detector != "unet":
        from services.objects.detector import MaskRCNNDetector

        MaskRCNNDetector([])  # a clear error without torchvision
        raise NotImplementedError("Mask R-CNN fine-tuning is wired for GPU hosts only; this build trains --detector unet")
    t0 = time.perf_counter()
    sources, names, per_scene = scene_sources(scenes, cfg.names, proposal, first)
    log.info("objects: %s; %d scenes (%s proposals)", ", ".join(names), len(scenes), [len(p) for p in per_scene])
    # (a scene without an empty picture has no table frame to measure the offset in: it counts 0)
    offsets = surface_offsets([(s.frame, props) for s, props in zip(scenes, per_scene) if s.empty is not None], names)
    model, settings, stats = fit(sources, names, cfg, synth)
    meta = {"names": names, "depth_offset_m": offsets, "image_size": [scenes[0].frame.color.width, scenes[0].frame.color.height],
            "proposal_seconds": time.perf_counter() - t0 - stats.seconds, "train_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()}}
    path = training.save_model(cfg.out, model, settings, stats, meta)
    return path, stats, names
