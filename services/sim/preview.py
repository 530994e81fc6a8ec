"""Preview helpers: contact sheets of rendered episodes, for eyeballing scenes."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import cv2
import numpy as np


log = logging.getLogger("veg.preview")


def read_frames(recording: str | Path, key: str, episode_key: str | None = None, episodes: int = 0) -> tuple[list[np.ndarray], int]:
    """The RGB images (H,W,3 uint8) of the RGBDFrames on ``key`` in a recording, and how many
    records there could not be decoded (counted, logged once, skipped). With ``episode_key`` and
    ``episodes``: only the frames after the first record on ``episode_key`` and before its
    ``episodes``-th next one (reset ... end: the first episode)."""
    from common import record
    from common.messages import DecodeError, RGBDFrame, decode

    frames: list[np.ndarray] = []
    skipped, seen, first_error = 0, 0, ""
    topics = [key] + ([episode_key] if episode_key else [])
    for rec in record.read(recording, topics=topics):
        if episode_key and rec.key == episode_key:
            seen += 1
            if episodes and seen > episodes:
                break
            continue
        if episode_key and not seen:
            continue
        try:
            frame = decode(rec.payload, RGBDFrame, key=rec.key).color.data
            if frame.ndim != 3 or frame.shape[2] != 3:
                raise DecodeError(f"colour image of shape {frame.shape}, expected (H, W, 3)", key=rec.key, schema=RGBDFrame.SCHEMA)
        except DecodeError as e:
            skipped += 1
            first_error = first_error or str(e)
            continue
        frames.append(frame)
    if skipped:
        log.warning("%s: skipped %d undecodable record(s) on %s (first: %s)", recording, skipped, key, first_error)
    return frames, skipped


def first_episode_frames(recording: str | Path, key: str, episode_key: str) -> list[np.ndarray]:
    """The decodable frames on ``key`` of the first episode (reset to end) in a recording."""
    return read_frames(recording, key, episode_key, episodes=2)[0]


def contact_sheet(frames: list[np.ndarray], path: str | Path, labels: bool = True) -> Path:
    """Write the first, middle and last of ``frames`` (H,W,3 uint8 RGB) side by side as a PNG."""
    if not frames:
        raise ValueError("contact_sheet needs at least one frame")
    idx = sorted({0, len(frames) // 2, len(frames) - 1})
    tiles = []
    for i in idx:
        f = np.asarray(frames[i])
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            raise ValueError(f"frame {i} must be (H, W, 3) uint8, got {f.shape} {f.dtype}")
        tile = np.ascontiguousarray(f[..., ::-1])  # RGB -> BGR for OpenCV
        if labels:
            cv2.putText(tile, f"t={i}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    sheet = np.concatenate(tiles, axis=1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), sheet):
        raise OSError(f"could not write {path}")
    return path


def _main() -> None:
    from common.tasks import TASKS
    from services.sim.config import SimConfig, SceneConfig, parse_overrides
    from services.sim.node import SimNode, run_demonstration

    ap = argparse.ArgumentParser(description="Render demonstrations (or robot resets) as contact sheets.")
    ap.add_argument("--task", action="append", choices=list(TASKS), help="task(s); default all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rig", choices=("demo", "robot"), default="demo")
    ap.add_argument("--camera", default="front")
    ap.add_argument("--out", default="/tmp/veg_sim_preview")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("variation", nargs="*", help="SceneConfig overrides, key=value")
    args = ap.parse_args()
    variation = SceneConfig.from_dict(parse_overrides(args.variation))
    node = SimNode(SimConfig(width=args.width, height=args.height))
    for task in args.task or list(TASKS):
        frames = []
        if args.rig == "demo":
            for _ in run_demonstration(node, task, args.seed, variation):
                frames.append(node.render(args.camera).rgb)
        else:
            node.reset(task, args.seed, variation)
            frames.append(node.render(args.camera).rgb)
        out = contact_sheet(frames, Path(args.out) / f"{task}_{args.rig}_{args.camera}.png")
        print(f"{task}: {out} (success={node.success()})")
    node.close()


if __name__ == "__main__":
    _main()
