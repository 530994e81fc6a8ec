"""``veg train tcn``: the TCN baseline's embedding for one task (paper section 4; Sermanet et al. 2018).

Ten videos made in the simulator in the task's scene (``data.make_sequences``: 5 of the hand
demonstrating, 5 of the robot executing, three views per step), the frozen trunk's features of
every frame computed once, then the head trained with the multi-view triplet loss: the anchor and
the positive are the same moment from two views, the negative the anchor's view at least
``negative_gap`` steps away in the same video; ``max(0, |a - p|^2 - |a - n|^2 + margin)``.

Prints the training's progress, then one line: the triplet accuracy (anchor nearer its positive
than a negative) on every triplet of the first and last 2 steps apart, and the model file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from common.config import add_dataclass_arguments, dataclass_from_args, parse

from services.tcn.data import SEED0, SEEDS


@dataclass(frozen=True)
class TcnTrainConfig:
    task: str = field(default="push-straight", metadata={"help": "the task whose videos the embedding is trained on (common.tasks)"})
    variation: dict = field(default_factory=dict, metadata={"help": "the scene variation of the videos, as JSON (the run's: the square block, the tall can)"})
    out: str = field(default="models/tcn.pt", metadata={"help": "the model file to write"})
    demos: int = field(default=5, metadata={"help": "videos of the hand demonstrating (the paper's 5)"})
    robots: int = field(default=5, metadata={"help": "videos of the robot executing (the paper's 5)"})
    seed0: int = field(default=SEED0, metadata={"help": f"scene seed of the first video ({SEEDS.start}-{SEEDS.stop - 1}: the TCN's own)"})
    steps: int = field(default=1500, metadata={"help": "training steps of the head"})
    batch: int = field(default=64, metadata={"help": "triplets per step"})
    margin: float = field(default=0.2, metadata={"help": "the triplet loss's margin (squared distances of unit embeddings)"})
    negative_gap: int = field(default=3, metadata={"help": "a negative is at least this many steps from its anchor"})
    seed: int = field(default=0, metadata={"help": "seed of the triplet draws and the head's initial weights"})

    def __post_init__(self) -> None:
        from common.tasks import get_task

        get_task(self.task)
        if not (1 <= self.demos <= 20 and 0 <= self.robots <= 20):
            raise ValueError(f"demos {self.demos}, robots {self.robots}: 1-20 demonstrations and 0-20 robot executions")
        if self.seed0 not in SEEDS or self.seed0 + self.demos + self.robots - 1 not in SEEDS:
            raise ValueError(f"seed0 {self.seed0}: the videos' seeds must lie in {SEEDS.start}-{SEEDS.stop - 1}")
        if self.steps < 1 or self.batch < 1:
            raise ValueError(f"steps {self.steps}, batch {self.batch}: at least 1")
        if not 0 < self.margin <= 4:
            raise ValueError(f"margin {self.margin}: in (0, 4]")
        if self.negative_gap < 1 or self.negative_gap >= get_task(self.task).episode_length:
            raise ValueError(f"negative_gap {self.negative_gap}: 1 to the episode's length - 1")


def features(trunk, rgb: np.ndarray, progress=lambda s: None):
    """(N, T1, V, H, W, 3) uint8 -> (N, T1, V, C, h, w) float16 torch features of the frozen trunk."""
    import torch

    N, T1, V = rgb.shape[:3]
    flat = rgb.reshape(N * T1 * V, *rgb.shape[3:])
    out = []
    for i in range(0, len(flat), 32):
        out.append(trunk(flat[i:i + 32]).half())
        progress(f"trunk features: {min(i + 32, len(flat))}/{len(flat)} frames")
    f = torch.cat(out)
    return f.reshape(N, T1, V, *f.shape[1:])


def triplets(shape: tuple[int, int, int], n: int, gap: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) indices (sequence, step, view) of anchor, positive (same moment, other view) and
    negative (the anchor's view, >= ``gap`` steps away)."""
    N, T1, V = shape
    s = rng.integers(0, N, n)
    t = rng.integers(0, T1, n)
    va = rng.integers(0, V, n)
    vp = (va + rng.integers(1, V, n)) % V
    far = rng.integers(gap, T1, n)  # an offset of gap .. T1-1, wrapped so it lands in range, at least gap away
    tn = np.where(t + far < T1, t + far, t - far)
    bad = tn < 0
    tn[bad] = np.where(t[bad] >= gap, t[bad] - gap, np.minimum(t[bad] + gap, T1 - 1))
    return np.stack([np.stack([s, t, va], 1), np.stack([s, t, vp], 1), np.stack([s, tn, va], 1)], 1)


def _loss(head, batch, margin: float):
    import torch

    a, p, n = (head(batch[:, k].float()) for k in range(3))
    return torch.relu(((a - p) ** 2).sum(1) - ((a - n) ** 2).sum(1) + margin).mean()


def triplet_accuracy(head, feats, gap: int) -> float:
    """Share of every (anchor, positive, negative) of each video, view pair and step pair >= ``gap`` apart
    whose anchor is nearer its positive."""
    import torch

    N, T1, V = feats.shape[:3]
    with torch.no_grad():
        z = head(feats.reshape(-1, *feats.shape[3:]).float()).reshape(N, T1, V, -1)
    d = torch.cdist(z.reshape(N * T1 * V, -1), z.reshape(N * T1 * V, -1)).reshape(N, T1, V, N, T1, V)
    hits = total = 0
    for i in range(N):
        for a in range(V):
            for b in range(V):
                if a == b:
                    continue
                pos = torch.stack([d[i, t, a, i, t, b] for t in range(T1)])  # (T1,)
                neg = d[i, :, a, i, :, a]  # (T1, T1)
                far = (torch.arange(T1)[:, None] - torch.arange(T1)[None]).abs() >= gap
                hits += int(((pos[:, None] < neg) & far).sum())
                total += int(far.sum())
    return hits / max(total, 1)


def run(cfg: TcnTrainConfig, progress: bool = True, say=print):
    """Make the videos, train the head, save the model: (path, stats, accuracy)."""
    import torch

    from common.training import train
    from services.tcn.data import make_sequences
    from services.tcn.net import TcnHead, TcnModel, TcnNetConfig, Trunk

    t0 = time.perf_counter()
    seqs = make_sequences(cfg.task, cfg.variation, cfg.demos, cfg.robots, cfg.seed0, progress=say)
    t_videos = time.perf_counter() - t0
    ncfg = TcnNetConfig()
    trunk = Trunk(ncfg)
    feats = features(trunk, seqs.rgb)
    t_feats = time.perf_counter() - t0 - t_videos
    torch.manual_seed(cfg.seed)
    head = TcnHead(ncfg)
    rng = np.random.default_rng(cfg.seed)
    shape = feats.shape[:3]

    def batches(_step):
        idx = triplets(shape, cfg.batch, cfg.negative_gap, rng)
        return torch.stack([feats[idx[:, k, 0], idx[:, k, 1], idx[:, k, 2]] for k in range(3)], 1)

    before = triplet_accuracy(head, feats, cfg.negative_gap)
    stats = train(head, lambda m, b: _loss(m, b, cfg.margin), batches, cfg.steps, lr=1e-3, progress=progress, desc="tcn")
    acc = triplet_accuracy(head, feats, cfg.negative_gap)
    meta = {"task": cfg.task, "variation": json.dumps(cfg.variation), "sequences": {"demo": cfg.demos, "robot": cfg.robots},
            "seeds": seqs.seeds, "views": int(shape[2]), "steps": stats.steps, "margin": cfg.margin, "negative_gap": cfg.negative_gap,
            "triplet_accuracy": round(acc, 4), "triplet_accuracy_untrained": round(before, 4),
            "seconds": {"videos": round(t_videos, 1), "features": round(t_feats, 1), "train": round(stats.seconds, 1)}}
    model = TcnModel(head, ncfg, meta, trunk)
    path = model.save(cfg.out, stats)
    return path, stats, acc, meta


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg train tcn", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    add_dataclass_arguments(parser, TcnTrainConfig)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args, cfg = parse(parser, argv, lambda a: dataclass_from_args(TcnTrainConfig, a))  # a bad flag: exit 2 before any work
    try:
        path, stats, acc, meta = run(cfg, progress=not args.no_progress and sys.stderr.isatty(), say=lambda s: print(s, file=sys.stderr, flush=True))
    except (ValueError, RuntimeError) as e:
        print(f"veg train tcn: {e}", file=sys.stderr)
        return 1
    first, last = stats.first_last()
    print(f"veg train tcn: {cfg.task}, {cfg.demos} + {cfg.robots} videos x {meta['views']} views, {stats.steps} steps in {stats.seconds:.0f} s "
          f"(loss {first:.3f} -> {last:.3f}); triplet accuracy {acc:.3f} (untrained {meta['triplet_accuracy_untrained']:.3f}); wrote {path}",
          file=sys.stderr)
    print(json.dumps({"model": str(path), "steps": stats.steps, "seconds": meta["seconds"], "triplet_accuracy": round(acc, 4),
                      "loss": [round(first, 4), round(last, 4)]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
