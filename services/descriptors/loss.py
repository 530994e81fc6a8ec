"""The pixelwise contrastive loss of Dense Object Nets (Florence, Manuelli, Tedrake 2018).

For descriptor images ``d_a``, ``d_b`` (D, H, W) and pixel pairs:

* matches: the mean of ``||d_a(p) - d_b(q)||^2``;
* non-matches: ``max(0, M - ||d_a(p) - d_b(q)||)^2`` summed and divided by the number of
  **hard** negatives (those with a positive hinge; "scaled by hard negatives", so that the
  many easy ones do not dilute the term as training proceeds), once for non-matches on
  objects and once for those on the background.

``loss = match + nonmatch_object + nonmatch_background``; the parts are returned for logging.
"""

from __future__ import annotations

import torch


def _gather(d: torch.Tensor, px: torch.Tensor) -> torch.Tensor:
    """(D, H, W), (N, 2) long (row, col) -> (N, D)."""
    return d[:, px[:, 0], px[:, 1]].T


def hinge(da: torch.Tensor, db: torch.Tensor, margin: float) -> torch.Tensor:
    """Sum of squared hinges over the hard negatives divided by their number (0 with none)."""
    h = torch.clamp(margin - torch.linalg.vector_norm(da - db, dim=1), min=0.0) ** 2
    hard = (h > 0).sum()
    return h.sum() / hard.clamp(min=1)


def contrastive(d_a: torch.Tensor, d_b: torch.Tensor, match_a, match_b, nonmatch_a, nonmatch_b_object,
                nonmatch_b_background, margin: float = 0.5) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one image pair (descriptor images (D, H, W); pixel arrays (N, 2) long)."""
    ma, mb = _gather(d_a, match_a), _gather(d_b, match_b)
    match = ((ma - mb) ** 2).sum(1).mean()
    n_obj = len(nonmatch_b_object)
    na = _gather(d_a, nonmatch_a)
    obj = hinge(na[:n_obj], _gather(d_b, nonmatch_b_object), margin) if n_obj else d_a.sum() * 0
    bg = hinge(na[n_obj:], _gather(d_b, nonmatch_b_background), margin) if len(nonmatch_b_background) else d_a.sum() * 0
    total = match + obj + bg
    return total, {"match": float(match.detach()), "nonmatch_object": float(obj.detach()),
                   "nonmatch_background": float(bg.detach())}
