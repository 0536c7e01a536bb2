"""Times: total time (eq. 23), equal steps within a phase, phase and flight durations (the time steps are
decision variables: switching times are found, not given)."""

from __future__ import annotations

import numpy as np

from ..sparse import Group, Order, int_columns
from .base import ConstraintSet


class TotalTime(ConstraintSet):
    """eq. 23: ``limits.total_time`` bounds the sum of all steps."""

    name = "total_time"

    def groups(self, layout, task, robot):
        lo, hi = task.total_time
        return [Group("total_time", [(Order.TOTAL_TIME,)], 1, lo, hi, lambda ev: ev.DT.sum(),
                      [(layout.dt_cols.T, 1.0)])]  # fmt: skip


class UniformSteps(ConstraintSet):
    """``phases.uniform_dt``: equal time steps within each phase (the phase duration stays free)."""

    name = "uniform_dt"

    def groups(self, layout, task, robot):
        if not task.uniform_dt:
            return []
        pairs = [(p, a, b) for p, iv in enumerate(layout.phase_intervals) for a, b in zip(iv[:-1], iv[1:], strict=True)]
        _, ua, ub = int_columns(pairs, 3)
        dt = layout.dt_cols
        return [Group("uniform_dt", [(Order.UNIFORM_STEPS, p, a) for p, a, _ in pairs], 1, 0.0, 0.0,
                      lambda ev: (ev.DT[ub] - ev.DT[ua])[:, None],
                      [(np.stack([dt[ua, 0], dt[ub, 0]], axis=1), np.array([-1.0, 1.0]))])]  # fmt: skip


class PhaseDuration(ConstraintSet):
    """Every phase lasts within ``limits.phase_duration``, a flight also within ``limits.flight_duration``."""

    name = "phase_duration"

    def groups(self, layout, task, robot):
        out = []
        for p, iv in enumerate(layout.phase_intervals):
            lo, hi = task.phase_duration
            if not any(layout.contacts[p]):
                lo, hi = max(lo, task.flight_duration[0]), min(hi, task.flight_duration[1])
            if lo > 0 or np.isfinite(hi):
                out.append(Group("phase_duration", [(Order.PHASE_DURATION, p)], 1, lo, hi,
                                 lambda ev, iv=iv: ev.DT[iv].sum(), [(layout.dt_cols[iv].T, 1.0)]))  # fmt: skip
        return out
