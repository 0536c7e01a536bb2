"""What a constraint family is (in the spirit of TOWR's ``ConstraintSet`` and Crocoddyl's residual models)."""

from __future__ import annotations

import numpy as np

from ...model.robot import Robot
from ..layout import Layout
from ..sparse import Group
from ..task import Task


class ConstraintSet:
    """A family of NLP constraints: :meth:`groups` declares its rows, bounds, sparsity and batched values and
    Jacobian (one :class:`~pdircol.ocp.sparse.Group` per same-shaped batch of blocks), for a layout, task and robot.

    Values and derivatives are functions of the :class:`~pdircol.ocp.evaluation.Evaluation` at the current ``y``;
    derivatives are asked for only after the values at the same ``y``. A set that is inactive for a task returns
    no groups.
    """

    name = "constraint"

    def groups(self, layout: Layout, task: Task, robot: Robot) -> list[Group]:
        raise NotImplementedError

    def velocity_points(self, layout: Layout, task: Task, robot: Robot) -> tuple[np.ndarray, np.ndarray]:
        """``(knots, feet)`` at which the set needs the foot velocity's derivative w.r.t. ``s`` (``ev.WsK``)."""
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
