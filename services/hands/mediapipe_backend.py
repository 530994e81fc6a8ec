"""The real-hand backend: MediaPipe Hands in its own process and environment.

:class:`MediaPipeHands` starts ``services/hands/mediapipe_worker.py`` with the Python of
``.venv-mediapipe`` (``make mediapipe-env``; another interpreter with ``VEG_MEDIAPIPE_PYTHON``)
and talks msgpack to it over stdin/stdout. :func:`environment` says whether that environment
is there and, if not, why - the tests skip with that reason, never silently.
"""

from __future__ import annotations

import os
import select
import subprocess
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
WORKER = Path(__file__).with_name("mediapipe_worker.py")
DEFAULT_PYTHON = ROOT / ".venv-mediapipe" / "bin" / "python"
# MediaPipe's 21 landmarks -> the names the graph uses
LANDMARKS = {"wrist": 0, "thumb_tip": 4, "index_tip": 8, "middle_tip": 12, "ring_tip": 16, "little_tip": 20}


class BackendError(RuntimeError):
    """The MediaPipe worker is missing, failed to start, died or answered an error."""


def python_path() -> Path:
    env = os.environ.get("VEG_MEDIAPIPE_PYTHON")
    return Path(env) if env else DEFAULT_PYTHON


def environment() -> tuple[bool, str]:
    """(True, "") when the MediaPipe environment is set up, else (False, what is missing)."""
    py = python_path()
    if not py.exists():
        return False, f"no MediaPipe environment: {py} does not exist (run `make mediapipe-env`)"
    stamp = py.parent.parent / ".installed"
    if not os.environ.get("VEG_MEDIAPIPE_PYTHON") and not stamp.exists():
        return False, f"MediaPipe environment {py.parent.parent} is incomplete (no .installed; rerun `make mediapipe-env`)"
    return True, ""


@dataclass
class RealHand:
    """One hand MediaPipe found: 21 landmarks in pixels, a handedness score."""

    uv: np.ndarray  # (21, 2)
    score: float
    handedness: str
    view: str = "as is"  # the worker's view that found it ("as is", or a retry view: mediapipe_worker.RETRY_VIEWS)

    def keypoint(self, name: str) -> np.ndarray:
        return self.uv[LANDMARKS[name]]


class MediaPipeHands:
    """A running MediaPipe worker (context manager)."""

    def __init__(self, python: Path | None = None, start_timeout: float = 60.0, timeout: float = 10.0) -> None:
        ok, why = environment() if python is None else (Path(python).exists(), f"{python} does not exist")
        if not ok:
            raise BackendError(why)
        self.timeout = timeout
        self._unpacker = msgpack.Unpacker(raw=False, max_buffer_size=64 << 20)
        self._proc = subprocess.Popen([str(python or python_path()), "-u", str(WORKER)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=str(ROOT),
                                      env={**os.environ, "GLOG_minloglevel": "2", "TF_CPP_MIN_LOG_LEVEL": "2"})
        hello = self._read(start_timeout)
        if not hello.get("ok"):
            self.close()
            raise BackendError(f"MediaPipe worker failed to start: {hello.get('error')}")
        self.version = hello.get("version", "")

    def _read(self, timeout: float) -> dict:
        fd = self._proc.stdout.fileno()
        while True:
            for msg in self._unpacker:
                if not isinstance(msg, dict):
                    raise BackendError(f"MediaPipe worker sent {type(msg).__name__}, expected a map")
                return msg
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                raise BackendError(f"MediaPipe worker did not answer within {timeout:g} s")
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                raise BackendError(f"MediaPipe worker exited (status {self._proc.poll()})")
            self._unpacker.feed(chunk)

    def detect(self, rgb: np.ndarray, static: bool = True, retry: bool = False) -> list[RealHand]:
        """Hands in one RGB image (H, W, 3) uint8, best score first. ``retry`` (static only): when
        the image as it is shows none, the worker tries its zoomed-out, mirrored and turned views."""
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got shape {rgb.shape}")
        h, w = rgb.shape[:2]
        self._proc.stdin.write(msgpack.packb({"op": "detect", "width": w, "height": h, "rgb": rgb.tobytes(),
                                              "static": static, "retry": retry}, use_bin_type=True))
        self._proc.stdin.flush()
        rep = self._read(self.timeout)
        if not rep.get("ok"):
            raise BackendError(f"MediaPipe worker: {rep.get('error')}")
        hands = [RealHand(np.asarray(hd["uv"], float), float(hd["score"]), str(hd["handedness"]), str(hd.get("view", "as is")))
                 for hd in rep["hands"]]
        return sorted(hands, key=lambda x: -x.score)

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self._proc.stdin.write(msgpack.packb({"op": "quit"}))
                self._proc.stdin.close()
                self._proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()

    def __enter__(self) -> "MediaPipeHands":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
