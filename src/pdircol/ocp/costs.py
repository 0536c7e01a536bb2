"""The objective: a sum of cost terms, each a function of the :class:`~pdircol.ocp.evaluation.Evaluation`.

The task's ``[cost]`` weights make the built-in terms; all default to zero. The paper notes that "even no cost
works", and with IPOPT's L-BFGS Hessian a regularising cost multiplies the iterations (measured: jump 53 -> >400
with 1e-3 |v|^2 + 1e-5 |tau|^2). A user's term subclasses :class:`CostTerm`.
"""

from __future__ import annotations

import numpy as np

from ..model.robot import Robot
from .layout import Layout
from .task import COST_TERMS, Task

DEFAULT_COST = dict.fromkeys(COST_TERMS, 0.0)


class CostTerm:
    """One term of the objective. :meth:`value` returns it at an evaluation; :meth:`add_gradient` adds its
    gradient w.r.t. ``y`` to ``grad (n,)`` (``G = grad[:K nw].reshape(K, nw)`` is the per-knot view). Set
    ``needs_dynamics_derivatives`` if the gradient reads the dynamics' derivatives (``ev.FK``)."""

    name = "cost"
    needs_dynamics_derivatives = False

    def value(self, ev, layout: Layout, robot: Robot) -> float:
        raise NotImplementedError

    def add_gradient(self, ev, layout: Layout, robot: Robot, grad: np.ndarray) -> None:
        raise NotImplementedError


def _knot_view(grad, layout):
    return grad[: layout.n_knots * layout.nw].reshape(layout.n_knots, layout.nw)


class JointVelocityCost(CostTerm):
    """``w sum_k |v_joints,k|^2``."""

    name = "joint_velocity"

    def __init__(self, weight: float):
        self.weight = float(weight)

    def value(self, ev, layout, robot):
        return self.weight * np.sum(ev.V[:, 6:] ** 2)

    def add_gradient(self, ev, layout, robot, grad):
        _knot_view(grad, layout)[:, layout.nv + 6 : layout.nx] += 2 * self.weight * ev.V[:, 6:]


class TorqueCost(CostTerm):
    """``w sum_k |tau_k|^2``."""

    name = "torque"

    def __init__(self, weight: float):
        self.weight = float(weight)

    def value(self, ev, layout, robot):
        return self.weight * np.sum(ev.U**2)

    def add_gradient(self, ev, layout, robot, grad):
        _knot_view(grad, layout)[:, layout.nx :] += 2 * self.weight * ev.U


class BaseAccelerationCost(CostTerm):
    """``w sum_k |qdd_base,k|^2`` (the projected dynamics' base acceleration at the knots)."""

    name = "base_acceleration"
    needs_dynamics_derivatives = True

    def __init__(self, weight: float):
        self.weight = float(weight)

    def value(self, ev, layout, robot):
        return self.weight * np.sum(ev.fK[:, layout.nv : layout.nv + 6] ** 2)

    def add_gradient(self, ev, layout, robot, grad):
        ab, F = ev.fK[:, layout.nv : layout.nv + 6], ev.FK[:, layout.nv : layout.nv + 6]
        _knot_view(grad, layout)[...] += 2 * self.weight * np.einsum("ki,kij->kj", ab, F)


class TorqueRateCost(CostTerm):
    """``w sum_k |(tau_k+1 - tau_k) / tau_limit|^2``: torque change between knots, relative to the limit."""

    name = "torque_rate"

    def __init__(self, weight: float):
        self.weight = float(weight)

    def value(self, ev, layout, robot):
        return self.weight * np.sum((np.diff(ev.U, axis=0) / robot.tau_limit) ** 2)

    def add_gradient(self, ev, layout, robot, grad):
        gd = 2 * self.weight * (np.diff(ev.U, axis=0) / robot.tau_limit) / robot.tau_limit
        G = _knot_view(grad, layout)
        G[1:, layout.nx :] += gd
        G[:-1, layout.nx :] -= gd


TERMS = {"joint_velocity": JointVelocityCost, "torque": TorqueCost, "base_acceleration": BaseAccelerationCost,
         "torque_rate": TorqueRateCost}  # fmt: skip


def task_costs(task: Task) -> list[CostTerm]:
    """The built-in terms of the task's ``[cost]`` weights (those above zero)."""
    weights = DEFAULT_COST | task.cost
    return [TERMS[name](w) for name, w in weights.items() if w > 0]
