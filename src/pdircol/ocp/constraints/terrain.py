"""Footholds on terrain: a landing foot touches down inside the region of its assigned surface
(:mod:`pdircol.ocp.footholds`); the stance-drift bounds then keep it there."""

from __future__ import annotations

import numpy as np

from ..sparse import Group, Order
from .base import ConstraintSet


class FootholdRegions(ConstraintSet):
    """``x``, ``y`` of a landing foot at its pre-impact knot within the region of the surface assigned to that
    stance (a rectangle away from the surface's edges, or the ground's side of every box and gap), in the region's
    frame (a turned box's own: ``c + R^T (p - c)``; the world's, ``p`` itself, when no region is turned)."""

    name = "foothold"

    def groups(self, layout, task, robot):
        if task.footholds is None:
            return []
        runs = [(j, p0) for (j, p0) in task.footholds if p0 > 0]
        ks = np.array([layout.phase_knots[p0 - 1][-1] for _, p0 in runs], dtype=int)
        js = np.array([j for j, _ in runs], dtype=int)
        regions = [task.footholds[r] for r in runs]
        lo = np.array([[r.x[0], r.y[0]] for r in regions]).reshape(-1, 2)
        hi = np.array([[r.x[1], r.y[1]] for r in regions]).reshape(-1, 2)
        keys = [(Order.FOOTHOLD, int(p0), int(j)) for j, p0 in runs]
        if not any(r.yaw for r in regions):
            return [Group("foothold", keys, 2, lo, hi, lambda ev: ev.pK[ks, js, :2],
                          [(layout.s_cols[ks], lambda ev: ev.JK[ks, js, :2])])]  # fmt: skip
        c, s = np.cos([r.yaw for r in regions]), np.sin([r.yaw for r in regions])
        Rt = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2).reshape(-1, 2, 2)  # world -> region frame
        centre = np.array([r.centre for r in regions], dtype=float).reshape(-1, 2)
        return [Group("foothold", keys, 2, lo, hi,
                      lambda ev: centre + np.einsum("nij,nj->ni", Rt, ev.pK[ks, js, :2] - centre),
                      [(layout.s_cols[ks], lambda ev: np.einsum("nij,njc->nic", Rt, ev.JK[ks, js, :2]))])]
