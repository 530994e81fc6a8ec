"""Eq. 1 on the state, smoothed for PILQR: a ``services.controller.cost.Cost``.

The graph part of the state (``node.GraphLayout``) holds the imitator's anchor-relative
offsets ``x_I,j - x_I,a`` and the point feature phi; the demonstration gives per step the
targets ``x_D,j - x_D,a`` and which blocks attention switches on. Per step::

    l_t = sum over attended, present blocks b of  w_type(b) * sqrt(alpha + |x_t[b] - target_t[b]|^2)
          + 0.5 * sum_k action_weight_k * u_t,k^2

(point blocks: target 0, as phi is already the mean anchor-relative pair distance). The
residual ``x[b] - target`` is linear in the state, so the Gauss-Newton Hessian
``J^T (d^2 rho) J`` of rho = sqrt(alpha + |r|^2) is exact here:
``w (I / s - r r^T / s^3)`` with ``s = sqrt(alpha + |r|^2)``, positive definite for alpha > 0.

A block whose edge type weighs 0 (the push tasks' point edges) is not an edge at all.
Missing nodes: a demonstration node missing at t has a NaN target, a robot node missing has
NaN state entries; either drops that block at t. A step with no attended block left is
invalid: ``valid[t]`` False and ``l[t]`` NaN (derivatives 0), so ``evaluate_samples`` refuses
it loudly instead of learning from a zero; the rollout loop must drop or repeat such steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.tasks import EdgeWeights
from common.costs import CostDerivs
from common.graph.attention import DemoPlan, active_blocks
from common.graph.config import GraphConfig
from common.graph.nodes import DEMO_HAND, PINCH, GraphLayout, edge_weights


@dataclass
class GraphCostDerivs(CostDerivs):
    valid: np.ndarray  # (T,) bool: the step had at least one usable attended edge


def demo_targets(plan: DemoPlan, layout: GraphLayout, pairing: str, centre: str = "wrist") -> np.ndarray:
    """(T, n_vector_blocks, 3) demonstration offsets per step under a fixed tip ``pairing``; the
    gripper centre's counterpart is ``centre`` ('wrist' or 'pinch': the thumb-index midpoint)."""
    robot_to_demo = {"centre": centre, "left_tip": "thumb_tip" if pairing == "thumb-left" else "index_tip",
                     "right_tip": "index_tip" if pairing == "thumb-left" else "thumb_tip"}
    pos = {n: plan.objects[:, j] for j, n in enumerate(plan.names)}
    for k, n in enumerate(DEMO_HAND):
        pos[n] = plan.hand[:, k]
    pos[PINCH] = 0.5 * (pos["thumb_tip"] + pos["index_tip"])
    out = []
    for b in layout.vector_blocks():
        node = robot_to_demo[b.node] if b.kind == "hand" else b.node
        out.append(pos[node] - pos[b.anchor])
    return np.stack(out, axis=1)


class GraphCost:
    """The graph cost of a rollout against one demonstration plan (satisfies ``Cost``)."""

    def __init__(self, layout: GraphLayout, plan: DemoPlan, weights: EdgeWeights,
                 config: GraphConfig = GraphConfig(), action_weight: float | np.ndarray = 1e-3) -> None:
        if tuple(plan.names) != tuple(layout.objects):
            raise ValueError(f"graph cost: plan objects {plan.names} != layout objects {layout.objects}")
        self.layout, self.plan, self.config = layout, plan, config
        self.T = plan.objects.shape[0]
        self.active = np.stack([active_blocks(layout, row) for row in plan.anchors])  # (T, n_blocks)
        self.w = edge_weights(layout, weights)
        self.action_weight = action_weight
        pairings = ["thumb-left", "thumb-right"] if config.tip_pairing == "nearest" else [config.tip_pairing]
        self._targets = [demo_targets(plan, layout, p, config.centre_match) for p in pairings]
        vec = [b for b in layout.blocks if b.kind != "point"]
        self._vec = np.array([np.arange(layout.slices[b].start, layout.slices[b].stop) for b in vec]).reshape(-1, 3)
        self._vec_blocks = np.array([i for i, b in enumerate(layout.blocks) if b.kind != "point"], int)
        self._pt = np.array([layout.slices[b].start for b in layout.blocks if b.kind == "point"], int)
        self._pt_blocks = np.array([i for i, b in enumerate(layout.blocks) if b.kind == "point"], int)

    def _branch(self, X: np.ndarray, targets: np.ndarray):
        T, dX = X.shape
        a = self.config.alpha
        l, usable = np.zeros(T), np.zeros(T, bool)
        lx, lxx = np.zeros((T, dX)), np.zeros((T, dX, dX))
        # vector blocks
        d = X[:, self._vec] - targets  # (T, nb, 3)
        ok = self.active[:, self._vec_blocks] & np.all(np.isfinite(d), axis=2) & (self.w[self._vec_blocks] > 0)
        d = np.where(ok[..., None], d, 0.0)
        s = np.sqrt(a + np.sum(d * d, axis=2))
        w = np.where(ok, self.w[self._vec_blocks], 0.0)  # (T, nb)
        l += np.sum(w * s, axis=1)
        usable |= ok.any(axis=1)
        g = (w / s)[..., None] * d  # (T, nb, 3)
        H = (w / s)[..., None, None] * np.eye(3) - (w / s**3)[..., None, None] * (d[..., :, None] * d[..., None, :])
        for k, idx in enumerate(self._vec):
            lx[:, idx] += g[:, k]
            lxx[:, idx[:, None], idx[None, :]] += H[:, k]
        # point blocks: phi against 0
        if self._pt.size:
            phi = X[:, self._pt]  # (T, na)
            okp = self.active[:, self._pt_blocks] & np.isfinite(phi) & (self.w[self._pt_blocks] > 0)
            phi = np.where(okp, phi, 0.0)
            sp = np.sqrt(a + phi * phi)
            wp = np.where(okp, self.w[self._pt_blocks], 0.0)
            l += np.sum(wp * sp, axis=1)
            usable |= okp.any(axis=1)
            lx[:, self._pt] += wp * phi / sp
            lxx[:, self._pt, self._pt] += wp * a / sp**3
        return l, lx, lxx, usable

    def eval(self, X: np.ndarray, U: np.ndarray) -> GraphCostDerivs:
        X, U = np.asarray(X, float), np.asarray(U, float)
        T, dX = X.shape
        if T != self.T:
            raise ValueError(f"graph cost: rollout has {T} steps, the demonstration plan {self.T}")
        need = self.layout.start + self.layout.dim
        if dX < need:
            raise ValueError(f"graph cost: state has {dX} dims, the graph layout needs {need}")
        dU = U.shape[1]
        best = None
        for targets in self._targets:
            br = self._branch(X, targets)
            if best is None:
                best = br
                continue
            pick = br[0] < best[0]
            best = tuple(np.where(pick.reshape((-1,) + (1,) * (x.ndim - 1)), y, x) for x, y in zip(best, br))
        l, lx, lxx, usable = best
        l = np.where(usable, l, np.nan)
        out = GraphCostDerivs(l, lx, np.zeros((T, dU)), lxx, np.zeros((T, dU, dU)), np.zeros((T, dU, dX)),
                              valid=usable)
        wu = np.broadcast_to(np.asarray(self.action_weight, float), (dU,))
        out.l += 0.5 * np.sum(wu * U * U, axis=1)
        out.lu += wu * U
        out.luu += np.diag(wu)
        return out
