"""Hybrid Hermite-Simpson transcription of a multi-phase contact sequence (paper sections III-IV): the NLP IPOPT
solves, composed of a :class:`~pdircol.ocp.layout.Layout` (variables), :class:`~pdircol.ocp.bounds.Bounds`, an
:class:`~pdircol.ocp.evaluation.Evaluator` (the models at ``y``), constraint sets
(:mod:`pdircol.ocp.constraints`, assembled by :class:`~pdircol.ocp.sparse.Assembly`) and cost terms
(:mod:`pdircol.ocp.costs`).

The paper's formulation (:func:`~pdircol.ocp.constraints.paper_constraints`): Hermite-Simpson defects (eq. 4) of
the projected dynamics (eq. 13); at phase switches ``q`` continuous, the projected impact (eq. 22) where feet land,
guards (eq. 18), lift-off force, impulse bound and touchdown speed; friction cones (eq. 25) at knots and
midpoints; no penetration (eq. 26); stance feet still; swing feet lifted; total time (eq. 23) and phase
durations; the final-phase goal (section IV.D.5) as variable bounds, optionally a static equilibrium. A user's
constraint sets and cost terms are added after those.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model.collision import BodyKinematics, parts_named
from ..model.robot import Robot
from .bounds import Bounds
from .constraints import ConstraintSet, paper_constraints
from .costs import CostTerm, task_costs
from .defaults import DERIVED, resolve
from .evaluation import Evaluator
from .footholds import assign, start_pose
from .guess import WIND_UP_FRICTION_SLACK, flight_time, sketch
from .layout import Layout
from .mesh import Mesh
from .sparse import Assembly, ConstraintStructure, Order
from .task import Task


class Transcription:
    """The NLP of a task on a mesh: sizes, bounds, sparsity, and values/derivatives of objective and constraints.

    ``constraints`` / ``costs``: a user's :class:`ConstraintSet` / :class:`CostTerm` objects, added to the
    paper's constraints and the task's ``[cost]`` terms.
    """

    def __init__(self, task: Task, robot: Robot, mesh: Mesh | None = None, constraints=(), costs=()):
        """``task`` with its open options set from the robot (:func:`pdircol.ocp.defaults.resolve`); ``mesh``: knots
        per phase and time-step bounds (default :meth:`Mesh.from_task`)."""
        task = resolve(task, robot) if any(getattr(task, k) is None for k in DERIVED) else task
        self.task, self.robot = task, robot
        self.mesh = Mesh.from_task(task) if mesh is None else mesh
        if len(self.mesh.knots) != task.n_phases:
            raise ValueError(f"mesh has {len(self.mesh.knots)} phases, the task {task.n_phases}")
        self.user_constraints, self.user_costs = list(constraints), list(costs)
        self.layout = lay = Layout(task.contacts, self.mesh.knots, robot.nv, robot.nu, self.mesh.swing_knots)
        self.n = lay.n
        self.bounds = Bounds(lay, task, robot, self.mesh.dt_lo, self.mesh.dt_hi, start_pose(task, robot))
        self.lb, self.ub = self.bounds.lo, self.bounds.hi
        self._guess = None
        if not task.terrain.flat and task.footholds is None:  # surfaces from the guess's footholds, once
            self._guess, holds = self._sketch()
            self.task = task = dataclasses.replace(task, footholds=assign(task.terrain, task.contacts, robot.feet,
                                                                          holds))  # fmt: skip
        self.evaluator = Evaluator(lay, robot)
        self.evaluator.midpoint_feet = not task.terrain.flat
        guarded = parts_named(robot, task.guarded_parts)
        self.evaluator.body = BodyKinematics(robot, guarded) if guarded else None
        self.constraint_sets: list[ConstraintSet] = paper_constraints() + self.user_constraints
        groups = []
        for i, cs in enumerate(self.constraint_sets):
            k, j = cs.velocity_points(lay, task, robot)
            self.evaluator.velocity_derivatives[k, j] = True
            new = cs.groups(lay, task, robot)
            if i >= len(self.constraint_sets) - len(self.user_constraints):  # after the paper's blocks
                for grp in new:
                    grp.keys = [(Order.USER, i, *key) for key in grp.keys]
            groups += new
        self.assembly = Assembly(groups)
        self.cost_terms: list[CostTerm] = task_costs(task) + self.user_costs

    def with_mesh(self, mesh: Mesh) -> Transcription:
        """The same problem (task, robot, user constraints and costs) on another mesh."""
        return Transcription(self.task, self.robot, mesh, self.user_constraints, self.user_costs)

    def with_task(self, mesh: Mesh | None = None, **changes) -> Transcription:
        """The same problem with some of the task's fields changed (the refinement loop's ``footholds``,
        ``guarded_parts``), on ``mesh`` (default its own)."""
        task = dataclasses.replace(self.task, **changes)
        return Transcription(task, self.robot, self.mesh if mesh is None else mesh, self.user_constraints,
                             self.user_costs)  # fmt: skip

    def split(self, y):
        """Views ``S, V, U, DT`` of ``y`` (:meth:`Layout.split`)."""
        return self.layout.split(y)

    def state_rates(self, y) -> np.ndarray:
        """``f(x, u)`` at every knot ``(K, nx)`` (the slopes of the collocation spline), at ``y``."""
        return self.evaluator.evaluate(y, False).fK.copy()

    # initial guess ----------------------------------------------------------------------------------
    def initial_guess(self) -> np.ndarray:
        """Default start (:mod:`pdircol.ocp.guess`): feet on footholds, joints by IK, torques by inverse dynamics.

        Around flights the stance phases first wind up in place; if that needs friction the ground does not give
        (a cone row of the guess violated by more than ``WIND_UP_FRICTION_SLACK`` m g), the base moves through
        them instead (:func:`pdircol.ocp.guess.through_stance_progress`). Measured over the 37 shipped, minimal and
        user tasks with flights (``bench/flight_guess.py``): the seven whose wind-up violated the cones by
        0.11-0.33 m g took 164-530 iterations (hop_down_from_box 530), through the stance 45-229; where the
        wind-up is within 0.05 m g the two are a coin toss per task (jump_forward median of 5 starts 48 vs 74,
        a1_jump 193 vs 43)."""
        y = self._sketch()[0] if self._guess is None else self._guess
        y = np.clip(y, self.lb, self.ub)
        flights = any(not any(m) for m in self.layout.contacts)
        if flights and self.cone_violation(y) > WIND_UP_FRICTION_SLACK * self.robot.weight:
            y = np.clip(self._sketch(through_stance=True)[0], self.lb, self.ub)
        return y

    def cone_violation(self, y) -> float:
        """The largest violation (N) of a friction-cone row (contact forces at the knots and midpoints) at ``y``."""
        st = self.constraint_structure()
        rows = np.isin(np.asarray(st.names), ["friction_knot", "friction_mid"])
        if not rows.any():
            return 0.0
        g = self.constraint_values(y)[rows]
        return float(np.max(g - st.hi[rows], initial=0.0))

    def _sketch(self, through_stance: bool = False):
        t, lay = self.task, self.layout
        dt = float(t.guess.get("dt", 0.05))
        lo, hi = self.lb[lay.dt_slice], self.ub[lay.dt_slice]
        dts = np.clip(np.full(lay.n_intervals, dt), lo, hi)
        flights = [p for p, m in enumerate(t.contacts) if not any(m)]
        if flights and "dt" not in t.guess:  # each flight as long as its ballistic arc
            t_flight = flight_time(self.robot, t.terrain, self.bounds.s_start, self.bounds.goal_target, len(flights))
            for p in flights:
                iv = lay.phase_intervals[p]
                dts[iv] = np.clip(t_flight / len(iv), lo[iv], hi[iv])
        for p, iv in enumerate(lay.phase_intervals):
            need = max(t.phase_duration[0], t.flight_duration[0] if not any(t.contacts[p]) else 0.0)
            if len(iv) and dts[iv].sum() < need:
                dts[iv] = np.minimum(need / len(iv) * 1.05, hi[iv])
        return sketch(lay, self.robot, self.bounds.goal_target, t.swing_height, dts, t.terrain, self.bounds.s_start,
                      through_stance)

    # constraints ------------------------------------------------------------------------------------
    def constraint_structure(self) -> ConstraintStructure:
        """Rows, columns, bounds and names of the constraints (static: computed once)."""
        return self.assembly.structure

    def constraint_values(self, y) -> np.ndarray:
        """All constraint values at ``y``, in the order of :meth:`constraint_structure`."""
        return self.assembly.values(self.evaluator.evaluate(y, False))

    def constraint_jacobian(self, y) -> np.ndarray:
        """The Jacobian's nonzeros at ``y``, in the order of :meth:`constraint_structure` (a read-only view of
        an internal buffer, overwritten by the next call)."""
        return self.assembly.jacobian(self.evaluator.evaluate(y, True))

    def constraint_blocks(self, y, derivatives):
        """Reference view, block by block: ``(name, g, lo, hi, [(cols, dense_jac), ...])`` for every constraint
        block (``[]`` without derivatives), in the order of :meth:`constraint_structure`."""
        return self.assembly.blocks(self.evaluator.evaluate(y, derivatives), derivatives)

    # objective -------------------------------------------------------------------------------------
    def objective(self, y, derivatives):
        """The sum of the cost terms; with ``derivatives`` also its gradient."""
        need = derivatives and any(c.needs_dynamics_derivatives for c in self.cost_terms)
        ev = self.evaluator.evaluate(y, need)
        J = 0.0
        for c in self.cost_terms:
            J += c.value(ev, self.layout, self.robot)
        if not derivatives:
            return J
        grad = np.zeros(self.n)
        for c in self.cost_terms:
            c.add_gradient(ev, self.layout, self.robot, grad)
        return J, grad
