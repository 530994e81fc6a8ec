"""Object mask proposals by background subtraction, and matching objects across two scenes.

A frame of the workspace with the objects is compared with a frame of the same view without
them (the empty workspace; a real user takes one picture of the empty table):

* foreground where the colour differs (Lab distance above ``color_threshold``) or where the
  depth comes nearer the camera by more than ``depth_threshold_m`` (both depths valid; 0 is
  invalid);
* morphological opening and closing, connected components above ``min_area`` pixels, holes
  smaller than ``max_hole_fraction`` of a component filled (a ring's hole, which shows the
  table, stays open);
* optionally GrabCut, seeded with the component as probable foreground.

**Touching objects** form one connected component, so they come out as one proposal (one
object with both in its mask); :func:`propose` logs a warning when the count differs from the
number of names given. Separate the objects when taking the training pictures.

Names: given names go to the proposals of the first scene in order of their image column
(left to right); without names they are ``obj0``, ``obj1``... Proposals of a second scene (the
robot's) are matched to the first's by appearance, a hue-saturation histogram of the masked
pixels (Bhattacharyya distance, Hungarian assignment); a proposal farther than
``max_match_distance`` from every named one (clutter) keeps no name and is dropped.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from common.messages import RGBDFrame
from services.objects.config import ProposalConfig

log = logging.getLogger("veg.objects")


@dataclass
class Proposal:
    """One object's mask in one frame, with what the synthetic data needs of it."""

    name: str
    mask: np.ndarray  # (H, W) bool
    box: np.ndarray  # (4,) x0, y0, x1, y1 (inclusive pixel bounds)
    histogram: np.ndarray  # normalised hue-saturation histogram of the masked pixels
    scene: int = 0  # which training scene it came from

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    def crop(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, depth metres, mask) inside the box."""
        x0, y0, x1, y1 = self.box
        sl = np.s_[y0:y1 + 1, x0:x1 + 1]
        return frame.color.data[sl].copy(), frame.depth_m()[sl].copy(), self.mask[sl].copy()


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """Inclusive (x0, y0, x1, y1) of a boolean mask; None when empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.int32)


def histogram(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1], mask.astype(np.uint8), [18, 8], [0, 180, 0, 256])
    return cv2.normalize(h, None, 1.0, 0.0, cv2.NORM_L1).astype(np.float32)


def foreground(frame: RGBDFrame, empty: RGBDFrame, cfg: ProposalConfig) -> np.ndarray:
    """Boolean foreground of ``frame`` against ``empty`` (colour or depth change)."""
    if frame.color.data.shape != empty.color.data.shape:
        raise ValueError(f"frame is {frame.color.width}x{frame.color.height} but the empty frame is {empty.color.width}x{empty.color.height}")
    a = cv2.cvtColor(frame.color.data, cv2.COLOR_RGB2LAB).astype(np.float32)
    b = cv2.cvtColor(empty.color.data, cv2.COLOR_RGB2LAB).astype(np.float32)
    fg = np.linalg.norm(a - b, axis=2) > cfg.color_threshold
    d, e = frame.depth_m(), empty.depth_m()
    valid = (d > 0) & (e > 0)
    fg |= valid & (e - d > cfg.depth_threshold_m)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    m = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, k)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    return m.astype(bool)


def fill_small_holes(mask: np.ndarray, max_fraction: float) -> np.ndarray:
    """Fill holes (background regions not reaching the border) smaller than ``max_fraction`` of the mask."""
    inv = (~mask).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    out = mask.copy()
    h, w = mask.shape
    limit = max_fraction * mask.sum()
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if x > 0 and y > 0 and x + bw < w and y + bh < h and area <= limit:
            out[lab == i] = True
    return out


def grabcut(rgb: np.ndarray, mask: np.ndarray, iterations: int = 3) -> np.ndarray:
    """Refine ``mask`` with GrabCut: the mask is probable foreground, a band around it probable background."""
    gc = np.full(mask.shape, cv2.GC_BGD, np.uint8)
    band = cv2.dilate(mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    gc[band] = cv2.GC_PR_BGD
    gc[mask] = cv2.GC_PR_FGD
    core = cv2.erode(mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)  # 4 px in: surely the object
    gc[core] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    out = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return out if out.sum() > 0.3 * mask.sum() else mask


def propose(frame: RGBDFrame, empty: RGBDFrame, cfg: ProposalConfig = ProposalConfig(), scene: int = 0) -> list[Proposal]:
    """Unnamed proposals (``name`` empty) of ``frame``, largest first."""
    return components(frame, foreground(frame, empty, cfg), cfg, scene)


def components(frame: RGBDFrame, fg: np.ndarray, cfg: ProposalConfig = ProposalConfig(), scene: int = 0) -> list[Proposal]:
    """Proposals from a foreground mask: connected components, small holes filled, optional GrabCut."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    out = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < cfg.min_area:
            continue
        m = fill_small_holes(lab == i, cfg.max_hole_fraction)
        if cfg.grabcut:
            m = grabcut(frame.color.data, m)
        out.append(Proposal("", m, mask_box(m), histogram(frame.color.data, m), scene))
    return sorted(out, key=lambda p: -p.area)


def left_to_right(props: Sequence[Proposal]) -> list[Proposal]:
    """Proposals in the order ``--names`` names them: by the box centre's image column."""
    return sorted(props, key=lambda p: (p.box[0] + p.box[2]) / 2)


def name_proposals(props: Sequence[Proposal], names: Sequence[str] = ()) -> list[Proposal]:
    """Name the first scene's proposals: ``names`` left to right by image column, else obj0, obj1..."""
    if names and len(names) != len(props):
        log.warning("%d objects named (%s) but %d proposals found: touching objects merge into one, "
                    "tiny or background-coloured ones vanish", len(names), ", ".join(names), len(props))
    order = left_to_right(props)
    if names:
        order = order[: len(names)]
    for k, p in enumerate(order):
        p.name = names[k] if names else f"obj{k}"
    return order


def match(named: Sequence[Proposal], other: Sequence[Proposal], max_distance: float) -> list[Proposal]:
    """Give ``other``'s proposals the names of ``named``'s by appearance (Hungarian assignment).

    Returns the matched proposals of ``other`` with names set; unmatched ones are dropped.
    """
    if not named or not other:
        return []
    cost = np.array([[cv2.compareHist(a.histogram, b.histogram, cv2.HISTCMP_BHATTACHARYYA) for b in other] for a in named])
    rows, cols = linear_sum_assignment(cost)
    out = []
    for r, c in zip(rows, cols):
        if cost[r, c] <= max_distance:
            other[c].name = named[r].name
            out.append(other[c])
        else:
            log.warning("no match for %r in the second scene (best appearance distance %.2f > %.2f)", named[r].name, cost[r, c], max_distance)
    return out
