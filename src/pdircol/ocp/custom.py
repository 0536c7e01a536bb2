"""Constraints and costs a user adds to a task from Python (``pdircol.plan(task, constraints=[...],
costs=[...])``), on top of the paper's formulation. Knots are chosen per phase and position in it, so a set
applies unchanged on every refined mesh.

* :class:`FootPosition`: bounds on a foot's world position (footholds, stepping stones, keep-out boxes);
* :class:`KnotFunction` / :class:`KnotFunctionCost`: any function ``fun(q, v, tau)`` of the state and torque
  at the chosen knots (Pinocchio's conventions), as bounded rows or as a least-squares cost; its derivative from
  ``jacobian(q, v, tau)`` (w.r.t. Pinocchio's tangent of ``q``, then ``v``, ``tau``) or by central differences.

For a new family with its own batched derivatives, subclass :class:`~pdircol.ocp.constraints.base.ConstraintSet`
or :class:`~pdircol.ocp.costs.CostTerm` directly.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..model.coordinates import to_pinocchio
from .constraints.base import ConstraintSet
from .costs import CostTerm
from .layout import Layout
from .sparse import Group

FD_STEP = 1e-6  # central differences: error ~ step^2 |f'''| + 1e-16 |f| / step, ~1e-10 for O(1) functions


def select_knots(layout: Layout, phase: int | None = None, where: str | int = "all") -> np.ndarray:
    """Knots of ``phase`` (all phases if ``None``, negative counts from the end): ``"all"``, ``"first"``,
    ``"last"``, ``"middle"``, ``"interior"`` (all but the first and the last: a phase's first and last knots are its
    switch instants, e.g. a flight's lift-off and touchdown with the feet on the ground) or an index into them."""
    if phase is None:
        ks = np.arange(layout.n_knots)
    else:
        if not -layout.n_phases <= phase < layout.n_phases:
            raise ValueError(f"phase {phase} out of range: the task has {layout.n_phases} phases")
        ks = layout.phase_knots[phase]
    named = {"all": slice(None), "first": [0], "last": [-1], "middle": [len(ks) // 2], "interior": slice(1, -1)}
    if isinstance(where, str):
        if where not in named:
            raise ValueError(f"where={where!r}: use one of {sorted(named)} or a knot index")
        return np.atleast_1d(ks[named[where]])
    return np.atleast_1d(ks[int(where)])


class FootPosition(ConstraintSet):
    """``lo <= p_foot <= hi`` (world frame, the axes given) at the chosen knots, e.g. a foothold region; with
    ``relative`` the bounds are offsets from the foot's position in the standing pose."""

    def __init__(self, foot: str | int, lo, hi, phase: int | None = None, where: str | int = "all",
                 axes: str = "xyz", relative: bool = False):  # fmt: skip
        self.foot, self.phase, self.where, self.relative = foot, phase, where, relative
        self.axes = ["xyz".index(a) for a in axes]
        self.lo, self.hi = np.broadcast_to(lo, len(self.axes)), np.broadcast_to(hi, len(self.axes))
        self.name = f"foot_position_{foot}"

    def groups(self, layout, task, robot):
        if isinstance(self.foot, str) and self.foot not in robot.feet:
            raise ValueError(f"{self.name}: {self.foot!r} is not one of the task's feet {robot.feet}")
        j = robot.feet.index(self.foot) if isinstance(self.foot, str) else int(self.foot)
        ks = select_knots(layout, self.phase, self.where)
        ax = np.array(self.axes)
        offset = robot.foot_positions(robot.q_stand)[j, ax] if self.relative else 0.0
        return [Group(self.name, [(int(k),) for k in ks], len(ax), self.lo + offset, self.hi + offset,
                      lambda ev: ev.pK[ks, j][:, ax], [(layout.s_cols[ks], lambda ev: ev.JK[ks, j][:, ax])])]


class _KnotFunction:
    """Values and derivatives of ``fun(q, v, tau)`` at knots, w.r.t. the knots' ``w = [s, v, tau]``."""

    def __init__(self, fun: Callable, jacobian: Callable | None, phase, where):
        self.fun, self.jac, self.phase, self.where = fun, jacobian, phase, where

    def rows(self, robot) -> int:
        return int(np.size(self.fun(robot.q_stand, np.zeros(robot.nv), np.zeros(robot.nu))))

    def values(self, ev, ks) -> np.ndarray:
        return np.array([np.atleast_1d(self.fun(ev.qK[k], ev.V[k], ev.U[k])) for k in ks], dtype=float)

    def jacobians(self, ev, ks, layout) -> np.ndarray:
        """``(len(ks), r, nw)``."""
        nv = layout.nv
        out = []
        for k in ks:
            if self.jac is not None:
                D = np.array(self.jac(ev.qK[k], ev.V[k], ev.U[k]), dtype=float).reshape(-1, layout.nw)
                D[:, :6] = D[:, :6] @ ev.base_K[3][k]  # Pinocchio's base tangent -> d[p rpy]
                out.append(D)
                continue
            w = np.concatenate([ev.S[k], ev.V[k], ev.U[k]])
            cols = []
            for i in range(layout.nw):
                f = []
                for step in (FD_STEP, -FD_STEP):
                    x = w.copy()
                    x[i] += step
                    f.append(np.atleast_1d(self.fun(to_pinocchio(x[:nv]), x[nv : 2 * nv], x[2 * nv :])))
                cols.append((f[0] - f[1]) / (2 * FD_STEP))
            out.append(np.array(cols, dtype=float).T)
        return np.array(out)


class KnotFunction(ConstraintSet):
    """``lo <= fun(q, v, tau) <= hi`` at the chosen knots (``phase``, ``where``: :func:`select_knots`)."""

    def __init__(self, name: str, fun: Callable, lo, hi, phase: int | None = None, where: str | int = "all",
                 jacobian: Callable | None = None):  # fmt: skip
        self.name, self.lo, self.hi = name, lo, hi
        self._f = _KnotFunction(fun, jacobian, phase, where)

    def groups(self, layout, task, robot):
        ks = select_knots(layout, self._f.phase, self._f.where)
        return [Group(self.name, [(int(k),) for k in ks], self._f.rows(robot), self.lo, self.hi,
                      lambda ev: self._f.values(ev, ks),
                      [(layout.w_cols[ks], lambda ev: self._f.jacobians(ev, ks, layout))])]  # fmt: skip


class KnotFunctionCost(CostTerm):
    """``weight sum_k |fun(q_k, v_k, tau_k)|^2`` over the chosen knots."""

    def __init__(self, name: str, fun: Callable, weight: float, phase: int | None = None, where: str | int = "all",
                 jacobian: Callable | None = None):  # fmt: skip
        self.name, self.weight = name, float(weight)
        self._f = _KnotFunction(fun, jacobian, phase, where)

    def value(self, ev, layout, robot):
        ks = select_knots(layout, self._f.phase, self._f.where)
        return self.weight * float(np.sum(self._f.values(ev, ks) ** 2))

    def add_gradient(self, ev, layout, robot, grad):
        ks = select_knots(layout, self._f.phase, self._f.where)
        r, D = self._f.values(ev, ks), self._f.jacobians(ev, ks, layout)
        g = 2 * self.weight * np.einsum("kr,krw->kw", r, D)
        grad[: layout.n_knots * layout.nw].reshape(layout.n_knots, layout.nw)[ks] += g
