"""A picture of what the detector found: masks tinted, amodal boxes, names, scores and centroids."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from common.messages import ObjectDetections, RGBDFrame
from common.preview import write_image

COLOURS = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40)]


def overlay(frame: RGBDFrame, msg: ObjectDetections) -> np.ndarray:
    img = frame.color.data.copy()
    for k, o in enumerate(msg.objects):
        c = COLOURS[k % len(COLOURS)]
        if o.mask is not None:
            m = o.mask.astype(bool)
            img[m] = (0.45 * img[m] + 0.55 * np.array(c)).astype(np.uint8)
        x0, y0, x1, y1 = (int(round(v)) for v in o.box)
        cv2.rectangle(img, (x0, y0), (x1, y1), c, 1)
        label = f"{o.name} {o.score:.2f}" + (" stale" if o.stale else "")
        cv2.putText(img, label, (x0, max(y0 - 3, 9)), cv2.FONT_HERSHEY_SIMPLEX, 0.35, c, 1, cv2.LINE_AA)
    return img


def save_overlay(path: str | Path, frame: RGBDFrame, msg: ObjectDetections, width: int = 320) -> Path:
    """Write the overlay as a PNG, ``width`` pixels wide (small enough for a README)."""
    img = overlay(frame, msg)
    if img.shape[1] > width:
        img = cv2.resize(img, (width, round(img.shape[0] * width / img.shape[1])), interpolation=cv2.INTER_AREA)
    return write_image(path, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
