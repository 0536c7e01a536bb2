"""Final-phase constraints beyond the goal pose's variable bounds (section IV.D.5)."""

from __future__ import annotations

from ..sparse import Group, Order
from .base import ConstraintSet


class FinalEquilibrium(ConstraintSet):
    """``goal.equilibrium``: the final state is a static equilibrium, at rest and not accelerating (the base's
    acceleration is 0; with the stance feet fixed the joints' follows)."""

    name = "final_equilibrium"

    def groups(self, layout, task, robot):
        if not task.equilibrium:
            return []
        kf, nv = layout.n_knots - 1, layout.nv
        return [Group("final_equilibrium", [(Order.GOAL,)], 6, 0.0, 0.0, lambda ev: ev.fK[kf:, nv : nv + 6],
                      [(layout.w_cols[kf:], lambda ev: ev.FK[kf:, nv : nv + 6, :])])]  # fmt: skip
