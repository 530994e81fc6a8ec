"""Preview helpers: the frames of a recording and contact sheets of them (first, middle, last), for
eyeballing scenes; used by ``veg demo`` and the controller's final rollouts."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np


log = logging.getLogger("veg.preview")


def read_frames(recording: str | Path, key: str, episode_key: str | None = None, episodes: int = 0) -> tuple[list[np.ndarray], int]:
    """The RGB images (H,W,3 uint8) of the RGBDFrames on ``key`` in a recording, and how many
    records there could not be decoded (counted, logged once, skipped). With ``episode_key`` and
    ``episodes``: only the frames after the first record on ``episode_key`` and before its
    ``episodes``-th next one (reset ... end: the first episode)."""
    from common.recording.reader import read
    from common.messages import DecodeError, RGBDFrame, decode

    frames: list[np.ndarray] = []
    skipped, seen, first_error = 0, 0, ""
    topics = [key] + ([episode_key] if episode_key else [])
    for rec in read(recording, topics=topics):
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
    import cv2  # here: importing OpenCV sets LD_LIBRARY_PATH, and a common module changes no process state at import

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
    return write_image(path, np.concatenate(tiles, axis=1))


def write_image(path: str | Path, bgr: np.ndarray) -> Path:
    """Write an OpenCV (BGR) image, its folder made; OSError naming the path if OpenCV cannot."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), bgr):
        raise OSError(f"could not write {path}")
    return path


def beside_sheet(rows: list[tuple[str, list[np.ndarray]]], path: str | Path, n: int = 4) -> Path:
    """A labelled contact sheet of several sequences, one row each (``rows``: (label, RGB frames)):
    ``n`` steps spread over the first row's frames, the same step indexes in every row (a row that
    is shorter shows its last frame), each tile labelled ``"<label>, step <k>"``; tiles scaled to the
    first row's frame size."""
    import cv2

    rows = [(label, frames) for label, frames in rows if frames]
    if not rows:
        raise ValueError("beside_sheet needs at least one row with frames")
    h, w = np.asarray(rows[0][1][0]).shape[:2]
    last = len(rows[0][1]) - 1
    steps = sorted({round(i * last / max(n - 1, 1)) for i in range(n)})
    out = []
    for label, frames in rows:
        tiles = []
        for k in steps:
            f = np.asarray(frames[min(k, len(frames) - 1)])
            tile = np.ascontiguousarray(cv2.resize(f, (w, h)) if f.shape[:2] != (h, w) else f)[..., ::-1].copy()
            text = f"{label}, step {min(k, len(frames) - 1)}"
            tile[:24] = (tile[:24] * 0.35).astype(np.uint8)  # a dark band under the label: legible on a white wall too
            cv2.putText(tile, text, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        out.append(np.concatenate(tiles, axis=1))
    return write_image(path, np.concatenate(out, axis=0))
