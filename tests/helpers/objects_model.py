"""A small push-straight objects model (the trainer's recipe, fewer steps): finds both objects."""

from __future__ import annotations

from pathlib import Path

NAMES = ("purple_ring", "yellow_octagon")


def small_push_model(folder: Path) -> str:
    from services.objects.config import TrainConfig
    from services.objects.fitting import train_and_save
    from services.objects.frames import sim_scenes

    path, _, names = train_and_save(sim_scenes("push-straight"), TrainConfig(out=str(folder / "push.pt"), steps=100, batch=8, names=NAMES,
                                                                             progress=False))
    assert tuple(names) == NAMES, names
    return str(path)
