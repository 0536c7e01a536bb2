"""Footholds on terrain: a landing foot touches down inside the region of its assigned surface
(:mod:`pdircol.ocp.footholds`); the stance-drift bounds then keep it there."""

from __future__ import annotations

import numpy as np

from ..sparse import Group, Order
from .base import ConstraintSet


class FootholdRegions(ConstraintSet):
    """``x``, ``y`` of a landing foot at its pre-impact knot within the region of the surface assigned to that
    stance (a rectangle away from the surface's edges, or the ground's side of every box and gap)."""

    name = "foothold"

    def groups(self, layout, task, robot):
        if task.footholds is None:
            return []
        runs = [(j, p0) for (j, p0) in task.footholds if p0 > 0]
        ks = np.array([layout.phase_knots[p0 - 1][-1] for _, p0 in runs], dtype=int)
        js = np.array([j for j, _ in runs], dtype=int)
        lo = np.array([[task.footholds[r].x[0], task.footholds[r].y[0]] for r in runs]).reshape(-1, 2)
        hi = np.array([[task.footholds[r].x[1], task.footholds[r].y[1]] for r in runs]).reshape(-1, 2)
        return [Group("foothold", [(Order.FOOTHOLD, int(p0), int(j)) for j, p0 in runs], 2, lo, hi,
                      lambda ev: ev.pK[ks, js, :2], [(layout.s_cols[ks], lambda ev: ev.JK[ks, js, :2])])]
