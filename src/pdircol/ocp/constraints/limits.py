"""The joint-velocity limits between the knots (the state box of section IV.D, which the variable bounds impose at
the knots only)."""

from __future__ import annotations

from ..sparse import Group, Order
from .base import ConstraintSet


class MidpointJointVelocity(ConstraintSet):
    """``|v_c| <= v_limit`` for the joints at every interval midpoint, ``v_c`` the Hermite-Simpson midpoint
    velocity ``(v_l + v_r)/2 + dt/8 (a_l - a_r)`` (eq. 4).

    Why: a swing leg's acceleration changes sign within an interval, and the spline's midpoint velocity overshoots
    the knots' (measured: 1.1-1.23 x HyQ's 12 rad/s on the shipped jumps, pace and pronk while every knot was
    within it). The refinement then splits there and the next round starts outside the box, far from feasible.
    """

    name = "joint_velocity_mid"

    def groups(self, layout, task, robot):
        kl = layout.interval_left
        j = slice(layout.nv + 6, layout.nx)  # the joint velocities in x = [s, v]
        return [Group("joint_velocity_mid", [(Order.STATE_LIMIT, m) for m in range(layout.n_intervals)],
                      robot.nu, -robot.v_limit, robot.v_limit, lambda ev: ev.Xc[:, j],
                      [(layout.w_cols[kl], lambda ev: ev.dcl[:, j]), (layout.w_cols[kl + 1], lambda ev: ev.dcr[:, j]),
                       (layout.dt_cols, lambda ev: ev.dcdt[:, j, None])])]  # fmt: skip
