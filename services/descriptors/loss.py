"""The trainer's losses: InfoNCE (:func:`info_nce`, the default) and the pixelwise contrastive
loss of Dense Object Nets (Florence, Manuelli, Tedrake 2018), below.

For descriptor images ``d_a``, ``d_b`` (D, H, W) and pixel pairs:

* matches: the mean of ``||d_a(p) - d_b(q)||^2``;
* non-matches: ``max(0, M - ||d_a(p) - d_b(q)||)^2`` summed and divided by the number of
  **hard** negatives (those with a positive hinge; "scaled by hard negatives", so that the
  many easy ones do not dilute the term as training proceeds), once for non-matches on
  objects and once for those on the background.

``loss = match + nonmatch_object + nonmatch_background``; the parts are returned for logging.

:func:`contrastive_shared` is the same loss with **shared non-matches**: one set of B pixels
(half on B's objects, half on its background) serves as non-matches of every match, each pair
of (match, B pixel) counting unless the pixel lies within ``min_px`` of that match's true
location. The (matches x non-matches) descriptor distances are one matrix product, so a pair
contributes e.g. 500 x 1,000 non-match terms (over 3x DON's 150 per match) for the price of
gathering 2,000 pixels; gathering 150 scattered pixels per match (and the scatter of their
gradients) is what made :func:`contrastive` slow on a CPU.
"""

from __future__ import annotations

import torch


def _gather(d: torch.Tensor, px: torch.Tensor) -> torch.Tensor:
    """(D, H, W), (N, 2) long (row, col) -> (N, D)."""
    return d[:, px[:, 0], px[:, 1]].T


def sq_distances(q: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """(N, D), (M, D) -> (N, M) squared descriptor distances, as one matrix product."""
    return (q * q).sum(1, keepdim=True) + (c * c).sum(1)[None, :] - 2.0 * q @ c.T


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


def contrastive_shared(d_a: torch.Tensor, d_b: torch.Tensor, match_a, match_b, nonmatch_b_object, nonmatch_b_background,
                       margin: float = 0.5, min_px: float = 8.0) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one image pair with shared non-matches (pixel arrays (N, 2) long of B)."""
    ma, mb = _gather(d_a, match_a), _gather(d_b, match_b)
    match = ((ma - mb) ** 2).sum(1).mean()
    parts = {}
    for name, neg in (("nonmatch_object", nonmatch_b_object), ("nonmatch_background", nonmatch_b_background)):
        if not len(neg):
            parts[name] = d_a.sum() * 0
            continue
        nb = _gather(d_b, neg)
        d2 = sq_distances(ma, nb)
        dist = torch.sqrt(torch.clamp(d2, min=1e-8))
        far = torch.cdist(match_b.to(d2.dtype), neg.to(d2.dtype)) >= min_px  # (matches, non-matches)
        h = torch.clamp(margin - dist, min=0.0) ** 2 * far
        parts[name] = h.sum() / (h > 0).sum().clamp(min=1)
    total = match + parts["nonmatch_object"] + parts["nonmatch_background"]
    return total, {"match": float(match.detach()), **{k: float(v.detach()) for k, v in parts.items()}}


def _nce_logits(q: torch.Tensor, c: torch.Tensor, temperature: float) -> torch.Tensor:
    return -sq_distances(q, c) / temperature


def info_nce(d_a: torch.Tensor, d_b: torch.Tensor, match_a, match_b, nonmatch_b=None, temperature: float = 1.0,
             min_px: float = 2.0) -> tuple[torch.Tensor, dict[str, float]]:
    """A softmax classification of each match's true pixel (InfoNCE on negative squared descriptor
    distances / ``temperature``): A's point against B's matched pixels of all the pair's matches
    and ``nonmatch_b`` (B pixels); and back, B's point against A's matched pixels. Other matches
    within ``min_px`` of the true pixel are left out (they are the same point)."""
    ma, mb = _gather(d_a, match_a), _gather(d_b, match_b)
    n = len(ma)
    near_b = (torch.cdist(match_b.double(), match_b.double()) < min_px) & ~torch.eye(n, dtype=torch.bool, device=ma.device)
    near_a = (torch.cdist(match_a.double(), match_a.double()) < min_px) & ~torch.eye(n, dtype=torch.bool, device=ma.device)
    target = torch.arange(n, device=ma.device)
    lab = _nce_logits(ma, mb, temperature).masked_fill(near_b, float("-inf"))
    if nonmatch_b is not None and len(nonmatch_b):
        far = torch.cdist(match_b.double(), nonmatch_b.double()) >= min_px
        lab = torch.cat([lab, _nce_logits(ma, _gather(d_b, nonmatch_b), temperature).masked_fill(~far, float("-inf"))], 1)
    lba = _nce_logits(mb, ma, temperature).masked_fill(near_a, float("-inf"))
    f = torch.nn.functional.cross_entropy
    total = 0.5 * (f(lab, target) + f(lba, target))
    return total, {"nce": float(total.detach()), "match": float(((ma - mb) ** 2).sum(1).mean().detach())}
