"""What every service that trains a network shares: the device, the training loop, model files.

Four services train networks (``objects``, ``hands``, ``descriptors``, ``tcn``); this module is the one
place for:

* :func:`choose_device` - ``"cpu"`` by default, ``"cuda"`` only when asked (``"auto"`` takes
  CUDA when torch sees a GPU). Asking for CUDA on a host without one is a clear error.
* :func:`train` - a plain loop over batches from a ``batches(step)`` callable, an optimiser,
  a tqdm progress bar, a loss history and the wall time: :class:`TrainStats`.
* model files: :func:`save_model` writes one ``torch.save`` file holding the format name and
  version, the model class (``module:Class``), its settings (a dataclass, as a dict), the
  training stats, extra metadata, the state dict and its sha256; :func:`load_model` reads it back and
  raises :class:`ModelFileError` naming the file and the problem for a missing, damaged or
  foreign file, another format version, a different model class or settings that no longer fit.

``veg train <service> ...`` (:func:`cli_main`) dispatches to ``services.<service>.train:main``.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import math
import sys
import time
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT = "veg-model"
FORMAT_VERSION = 1
DEVICES = ("cpu", "cuda", "auto")
TRAINABLE = ("objects", "hands", "descriptors", "tcn")  # services with a ``train`` module (``veg train <service>``)


class ModelFileError(ValueError):
    """A model file that cannot be used: the message names the file and the problem."""


def set_threads(n: int) -> None:
    """torch's CPU threads; 0 keeps torch's default (one per core).

    On a shared, loaded CPU fewer threads run faster: with the load average at 7.6 on this
    2-core machine one U-Net training step took 2.16 s with 1 thread and 6.69 s with 2
    (OpenMP threads waiting on each other when the cores are taken).
    """
    import torch

    if n < 0:
        raise ValueError(f"threads {n}: must not be negative")
    if n:
        torch.set_num_threads(n)


def choose_device(want: str = "cpu") -> str:
    """``cpu`` (default), ``cuda`` (error without a GPU) or ``auto`` (CUDA when torch sees one)."""
    import torch

    if want not in DEVICES:
        raise ValueError(f"device {want!r}: expected one of {', '.join(DEVICES)}")
    if want == "cpu":
        return "cpu"
    has = torch.cuda.is_available()
    if want == "cuda" and not has:
        raise ValueError(f"device 'cuda' asked for, but this torch ({torch.__version__}) sees no CUDA GPU; use --device cpu")
    return "cuda" if has else "cpu"


@dataclass
class TrainStats:
    """What a training run did: steps, loss per step, seconds, device."""

    steps: int = 0
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0
    device: str = "cpu"

    def first_last(self, k: int = 10) -> tuple[float, float]:
        """Mean loss of the first and of the last ``k`` steps."""
        k = max(1, min(k, len(self.losses) // 2 or 1))
        return float(sum(self.losses[:k]) / k), float(sum(self.losses[-k:]) / k)


def train(model, loss_fn: Callable[[Any, Any], Any], batches: Callable[[int], Any], steps: int, *,
          lr: float = 1e-3, weight_decay: float = 0.0, device: str = "cpu", progress: bool = True,
          desc: str = "train", max_seconds: float = 0.0, schedule_by_time: bool = False, params=None) -> TrainStats:
    """Train ``model`` for ``steps`` steps of Adam (cosine learning rate) and return its stats.

    ``batches(step)`` gives one batch (anything ``loss_fn`` takes, already on ``device`` or
    moved there by ``loss_fn``); ``loss_fn(model, batch)`` returns a scalar tensor. A
    non-finite loss stops the run with an error naming the step. ``max_seconds`` > 0 stops
    early, before a step (at the mean or the last step's pace, the slower) would pass that much wall time (the stats say
    how many steps ran).
    ``schedule_by_time`` (with ``max_seconds``): the cosine runs over whichever of ``steps`` and
    ``max_seconds`` comes first (a loaded machine buys fewer steps; the rate still decays to its end).
    ``params``: the optimiser's parameter groups (e.g. a pretrained trunk at a smaller rate); default all of the model's.
    """
    import torch
    from tqdm import tqdm

    if steps < 1:
        raise ValueError(f"steps {steps}: must be at least 1")
    model.to(device).train()
    opt = torch.optim.AdamW(model.parameters() if params is None else params, lr=lr, weight_decay=weight_decay)
    t0 = time.perf_counter()

    def progress_at(s: int) -> float:
        done = min(s, steps) / steps
        if schedule_by_time and max_seconds:
            done = max(done, min((time.perf_counter() - t0) / max_seconds, 1.0))
        return done

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress_at(s))))
    stats = TrainStats(device=device)
    t0 = time.perf_counter()
    bar = tqdm(range(steps), desc=desc, disable=not progress, file=sys.stderr, dynamic_ncols=True, mininterval=0.5)
    last = t0
    for step in bar:
        loss = loss_fn(model, batches(step))
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"{desc}: loss is {value} at step {step}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        stats.losses.append(value)
        stats.steps = step + 1
        if step % 10 == 0:
            bar.set_postfix(loss=f"{value:.4f}")
        now = time.perf_counter()
        pace, last = max((now - t0) / stats.steps, now - last), now  # the slower of the mean and the last step
        if max_seconds and now - t0 + pace > max_seconds:  # the next step would pass the budget
            break
    bar.close()
    stats.seconds = time.perf_counter() - t0
    model.eval()
    return stats


# --------------------------------------------------------------------------- model files


def _class_path(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _digest(state: Mapping[str, Any]) -> str:
    """sha256 over the weights' names, dtypes, shapes and bytes: catches flipped bytes in the data."""
    import hashlib

    import torch

    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(f"{k}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_model(path: str | Path, model, settings: Any, stats: TrainStats | None = None,
               meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``model`` (a ``torch.nn.Module`` built as ``type(model)(settings)``) to ``path``.

    ``settings`` is the dataclass the model was built from; ``meta`` is any extra plain data
    (strings, numbers, lists, dicts: no numpy arrays, the file is read with ``weights_only``)
    the service needs at inference.
    """
    import torch

    if not dataclasses.is_dataclass(settings):
        raise TypeError(f"settings must be a dataclass, got {type(settings).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "format": FORMAT, "version": FORMAT_VERSION,
        "model_class": _class_path(type(model)),
        "settings_class": _class_path(type(settings)), "settings": dataclasses.asdict(settings),
        "stats": dataclasses.asdict(stats) if stats is not None else None,
        "meta": dict(meta or {}),
        "state_dict": (state := {k: v.detach().cpu() for k, v in model.state_dict().items()}),
        "digest": _digest(state),
        "saved_unix": time.time(),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    tmp.replace(path)
    return path


@dataclass
class LoadedModel:
    model: Any
    settings: Any
    stats: TrainStats | None
    meta: dict[str, Any]
    path: Path


def _import(path: str, what: str, file: Path) -> type:
    module, _, name = path.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in name.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        raise ModelFileError(f"{file}: its {what} {path!r} does not exist in this code") from None
    return obj


def load_model(path: str | Path, expect: type | None = None, device: str = "cpu") -> LoadedModel:
    """Read a model file written by :func:`save_model`; ``expect`` is the model class it must hold.

    Every problem raises :class:`ModelFileError` naming the file: missing, not a torch file
    (damaged or cut off), not a veg model file, another format version, another model class,
    settings or weights that do not fit the model.
    """
    import pickle

    import torch

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        blob = torch.load(io.BytesIO(path.read_bytes()), map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, zipfile.BadZipFile, ValueError, OSError, KeyError, IndexError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ModelFileError(f"{path}: not a readable model file (damaged or cut off?): {first[:200]}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ModelFileError(f"{path}: not a veg model file (no '{FORMAT}' format marker)")
    if blob.get("version") != FORMAT_VERSION:
        raise ModelFileError(f"{path}: model file format version {blob.get('version')!r}, this code reads version {FORMAT_VERSION}")
    state = blob.get("state_dict")
    if not isinstance(state, dict) or blob.get("digest") != _digest(state):
        raise ModelFileError(f"{path}: its weights do not match their checksum (the file is damaged)")
    cls = _import(str(blob.get("model_class")), "model class", path)
    if expect is not None and cls is not expect:
        raise ModelFileError(f"{path}: holds a {blob.get('model_class')}, expected {_class_path(expect)}")
    scls = _import(str(blob.get("settings_class")), "settings class", path)
    try:
        settings = scls(**blob["settings"])
    except (TypeError, ValueError) as e:
        raise ModelFileError(f"{path}: its settings do not fit {blob.get('settings_class')}: {e}") from None
    model = cls.for_loading(settings) if hasattr(cls, "for_loading") else cls(settings)
    try:
        model.load_state_dict(state)
    except (RuntimeError, KeyError) as e:
        raise ModelFileError(f"{path}: its weights do not fit {blob.get('model_class')}: {str(e).splitlines()[0][:200]}") from None
    model.to(device).eval()
    st = blob.get("stats")
    stats = TrainStats(**st) if isinstance(st, dict) else None
    return LoadedModel(model, settings, stats, dict(blob.get("meta") or {}), path)


# --------------------------------------------------------------------------- veg train


def cli_main(argv: list[str]) -> int:
    """``veg train <service> [flags]``: the service's own trainer (``services.<service>.train``)."""
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: veg train <service> [flags]   (veg train <service> --help)\n\nservices: {', '.join(TRAINABLE)}")
        return 0 if argv else 2
    if argv[0] not in TRAINABLE:
        print(f"veg train: unknown service {argv[0]!r}; services with a trainer: {', '.join(TRAINABLE)}", file=sys.stderr)
        return 2
    mod = importlib.import_module(f"services.{argv[0]}.train")
    return int(mod.main(argv[1:]) or 0)
