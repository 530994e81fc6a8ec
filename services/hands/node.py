"""The logic of the hands service: one RGB-D frame in, one :class:`HandKeypoints` out (no Zenoh).

A *backend* finds the keypoints in the frame's pixels - :class:`SimBackend` (the trained
network of the simulated hand) or :class:`MediaPipeBackend` (real hands, a separate process).
:class:`HandsNode` lifts them to the table frame with the frame's depth, intrinsics and camera
pose, smooths them causally, keeps the last known location (flagged stale) through a miss, and
turns the thumb-index distance into the grasp state with hysteresis.

:func:`parse_demonstration` is the offline counterpart for a recorded demonstration:
Savitzky-Golay over the whole track instead of the causal filter, then the grasp events and
the demonstration's gripper schedule for the controller.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from common.messages import Header, HandKeypoints, RGBDFrame
from services.hands.config import HandsConfig
from common.gripper import Hysteresis, demo_states, measured_apertures
from services.hands.lift import LiveHand, lift, smooth_track

NAMES = ("wrist", "thumb_tip", "index_tip")


class Backend(Protocol):
    name: str
    names: tuple[str, ...]

    def detect(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """RGB (H, W, 3) uint8, depth (H, W) m -> (K, 2) pixels, (K,) confidences, (K,) depth offsets
        (metres along the optical axis from the surface seen at the pixel to the keypoint) and the
        thumb-index aperture the detector reads off the image (m; NaN if it has none)."""


class SimBackend:
    """The keypoint network of the simulated hand (model file of ``veg train hands``)."""

    name = "sim"

    def __init__(self, model: str | Path, threads: int = 1) -> None:
        from common.training import load_model
        from services.hands.net import Detector, HandKeypointNet

        loaded = load_model(model, HandKeypointNet)
        self.names = tuple(loaded.settings.keypoints)
        self.meta = loaded.meta
        self.detector = Detector(loaded.model, threads)

    def detect(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        d = self.detector(rgb, depth)
        return d.uv, d.conf, d.dz, d.aperture


class MediaPipeBackend:
    """MediaPipe Hands in its own process (``make mediapipe-env``); video mode tracks across frames."""

    name = "mediapipe"

    def __init__(self, static: bool = False) -> None:
        from services.hands.mediapipe_backend import MediaPipeHands

        self.names = NAMES
        self.static = static
        self.worker = MediaPipeHands()

    def detect(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        k = len(self.names)
        hands = self.worker.detect(rgb, static=self.static)
        if not hands:
            return np.full((k, 2), np.nan), np.zeros(k), np.zeros(k), float("nan")
        best = hands[0]
        # a real fingertip is thin: the surface seen is the keypoint (offset 0); the aperture is the 3D distance
        return np.stack([best.keypoint(n) for n in self.names]), np.full(k, best.score), np.zeros(k), float("nan")

    def close(self) -> None:
        self.worker.close()


def make_backend(config: HandsConfig) -> Backend:
    if config.backend == "mediapipe":
        return MediaPipeBackend()
    return SimBackend(config.model, config.threads)


@dataclass
class Measurement:
    """One frame's keypoints before temporal filtering."""

    uv: np.ndarray  # (K, 2)
    conf: np.ndarray  # (K,)
    xyz: np.ndarray  # (K, 3), NaN without depth
    ok: np.ndarray  # (K,) confident and with depth
    infer_ms: float
    aperture: float  # the detector's own aperture reading (NaN: none, or the tips not found)


def frame_arrays(frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """RGB (H, W, 3), depth (H, W) metres, K, camera pose; ValueError naming what is wrong."""
    frame.validate()
    color = frame.color
    if color.encoding == "rgb8":
        rgb = color.data
    elif color.encoding == "bgr8":
        rgb = cv2.cvtColor(color.data, cv2.COLOR_BGR2RGB)
    else:
        raise ValueError(f"colour encoding {color.encoding!r}: the hands service reads rgb8 or bgr8")
    cal = frame.calibration
    if (cal.width, cal.height) != (color.width, color.height):
        raise ValueError(f"calibration is for {cal.width}x{cal.height}, the image is {color.width}x{color.height}")
    return rgb, frame.depth_m(), cal.K, cal.pose


def measure(backend: Backend, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T: np.ndarray,
            config: HandsConfig) -> Measurement:
    t0 = time.perf_counter()
    uv, conf, dz, ap = backend.detect(rgb, depth)
    ms = (time.perf_counter() - t0) * 1000.0
    xyz = np.full((len(uv), 3), np.nan)
    found = (conf >= config.min_confidence) & np.all(np.isfinite(uv), axis=1)
    if found.any():
        xyz[found] = lift(uv[found], depth, K, T, dz[found], config.depth_window, config.depth_band)
    ok = found & np.all(np.isfinite(xyz), axis=1)
    names = tuple(backend.names)
    tips = found[names.index("thumb_tip")] and found[names.index("index_tip")]
    return Measurement(uv, conf, xyz, ok, ms, float(ap) if tips else float("nan"))


def aperture_of(names: tuple[str, ...], xyz: np.ndarray) -> float:
    a, b = xyz[names.index("thumb_tip")], xyz[names.index("index_tip")]
    return float(np.linalg.norm(a - b)) if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) else float("nan")


class HandsNode:
    """Frames in, :class:`HandKeypoints` out, with the live filter and the grasp hysteresis."""

    def __init__(self, config: HandsConfig, backend: Backend | None = None) -> None:
        self.config = config
        self.backend = backend or make_backend(config)
        self.names = tuple(self.backend.names)
        self.live = LiveHand(self.names, config.smooth_alpha)
        self.grasp = Hysteresis(config.close_below, config.open_above, config.grasp_dwell)

    def process(self, frame: RGBDFrame) -> HandKeypoints:
        """One frame -> its message (the frame's header); ValueError for a frame it cannot read."""
        rgb, depth, K, T = frame_arrays(frame)
        m = measure(self.backend, rgb, depth, K, T, self.config)
        xyz, stale = self.live.update(m.xyz, m.ok)
        thumb_index_fresh = not stale[self.names.index("thumb_tip")] and not stale[self.names.index("index_tip")]
        aperture = float("nan")
        if thumb_index_fresh:
            aperture = m.aperture if np.isfinite(m.aperture) else aperture_of(self.names, xyz)
        event = self.grasp.update(aperture)
        h = frame.header
        return HandKeypoints(header=Header(h.stamp_ns, h.frame_id, h.seq), camera=self.config.camera,
                             backend=self.backend.name, detected=bool(m.ok.any()), keypoint_names=list(self.names),
                             uv=m.uv.astype(np.float64), confidence=m.conf.astype(np.float64), xyz=xyz,
                             stale=stale.astype(np.uint8), aperture=aperture, grasp=self.grasp.state or "",
                             event=event or "", infer_ms=m.infer_ms)

    def close(self) -> None:
        close = getattr(self.backend, "close", None)
        if close:
            close()


@dataclass
class DemoHands:
    """A recorded demonstration's hand, smoothed over the whole track."""

    names: tuple[str, ...]
    xyz: np.ndarray  # (T, K, 3) Savitzky-Golay smoothed
    raw: np.ndarray  # (T, K, 3) per-frame lifts (NaN where not measured)
    ok: np.ndarray  # (T, K)
    apertures: np.ndarray  # (T,) what the grasp states come from, NaN before the first / after the last measured (see parse_demonstration)
    states: list[str]
    events: list[tuple[int, str]]
    infer_ms: list[float]

    def point(self, name: str) -> np.ndarray:
        return self.xyz[:, self.names.index(name)]


def parse_demonstration(backend: Backend, frames, config: HandsConfig | None = None,
                        window: int = 5, order: int = 2) -> DemoHands:
    """``frames``: iterable of (rgb, depth, K, T) per step -> :class:`DemoHands`.

    Apertures: the detector's own reading where it has one (the sim network's aperture head),
    else the distance of the smoothed tips - only in frames where both tips were measured: a
    frame where a tip is hidden has no aperture (the smoothed or last-known tips there are a
    guess, and the cup or the block hiding them read as a wide-open hand). A 3-step median over
    the measured apertures, a gap between two of them interpolated, none filled before the
    first or after the last (:func:`services.hands.grasp.measured_apertures`: NaN there, which
    the hysteresis neither counts nor lets break a run, as live). The grasp states and events:
    :func:`services.hands.grasp.grasp_events` with ``config.grasp_dwell``.
    """
    config = config or HandsConfig()
    ms = [measure(backend, *f, config) for f in frames]
    raw = np.stack([m.xyz for m in ms])
    ok = np.stack([m.ok for m in ms])
    xyz = smooth_track(raw, ok, window, order)
    names = tuple(backend.names)
    ap = np.array([m.aperture for m in ms])
    tips = ok[:, names.index("thumb_tip")] & ok[:, names.index("index_tip")]
    ap = np.where(np.isfinite(ap), ap, [aperture_of(names, x) if t else np.nan for x, t in zip(xyz, tips)])
    apertures = measured_apertures(ap)
    states, events = demo_states(ap, config.close_below, config.open_above, config.grasp_dwell)
    return DemoHands(names, xyz, raw, ok, apertures, states, events, [m.infer_ms for m in ms])
