"""Collocation defects (paper eq. 4): the Hermite-Simpson spline follows the projected dynamics (eq. 13)."""

from __future__ import annotations

from ..sparse import Group, Order
from .base import ConstraintSet


class CollocationDefects(ConstraintSet):
    """``x_r - x_l - dt/6 (f_l + 4 f_c + f_r) = 0`` on every interval (values and chain rule:
    :mod:`pdircol.ocp.evaluation`)."""

    name = "defect"

    def groups(self, layout, task, robot):
        kl = layout.interval_left
        return [Group("defect", [(Order.DEFECT, m) for m in range(layout.n_intervals)], layout.nx, 0.0, 0.0,
                      lambda ev: ev.defects,
                      [(layout.w_cols[kl], lambda ev: ev.D_l), (layout.w_cols[kl + 1], lambda ev: ev.D_r),
                       (layout.dt_cols, lambda ev: ev.D_dt[:, :, None])])]  # fmt: skip
