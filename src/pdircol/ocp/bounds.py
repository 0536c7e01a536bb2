"""Variable bounds: the state box, the time-step bounds of the mesh, the start (at rest, standing) and the
final-phase goal (section IV.D.5: base pose from the task, joints standing, at rest: the velocities the stance feet
do not fix set to zero)."""

from __future__ import annotations

import math

import numpy as np

from ..model.coordinates import from_pinocchio
from ..model.projected import constraint_jacobian
from ..model.robot import Robot
from ..model.terrain import EDGE_MARGIN
from .footholds import goal_attitude, goal_on_surfaces
from .layout import Layout
from .task import GOAL_KEYS, Task

TILT_LIMIT = 1.3  # rad, |roll| and |pitch| of the base (away from the Euler singularity at pi/2)


def velocities_left_to_stance(robot: Robot, mask) -> np.ndarray:
    """The velocity coordinates (``(nv,)`` mask) that "at rest" at the final knot leaves free, because the stance
    feet of ``mask`` fix them: joint columns of ``Jc`` (standing configuration) chosen greedily by their part not
    yet spanned (column-pivoted Gram-Schmidt) until they span ``Jc``'s rows, the stance legs' joints for
    three-joint legs. The others (the base, the joints of legs in the air) are fixed at zero.

    The stance constraints keep ``Jc v`` at zero (the impact sets it, the projected dynamics hold it up to the
    collocation error), ``rank Jc`` conditions; fixing all ``nv`` velocities, or all the joints' with four feet
    down (12 against the 6 that ``Jc v = 0`` leaves), repeats some of them up to the collocation error: nearly
    dependent equality constraints. On the jump the active Jacobian's smallest singular value was 4e-5 (of 113),
    its singular vector the landing's impact, q-continuity and defects; with this choice it is 6e-3 (of 118).
    """
    free = np.zeros(robot.nv, dtype=bool)
    Jc = constraint_jacobian(robot, robot.q_stand, mask)
    if not len(Jc):
        return free
    rank = int(np.linalg.matrix_rank(Jc, tol=1e-6))
    cols = Jc[:, 6:].copy()
    scale = max(float(np.linalg.norm(Jc, axis=0).max()), 1e-12)
    for _ in range(rank):
        norms = np.linalg.norm(cols, axis=0)
        j = int(np.argmax(norms))
        if norms[j] < 1e-6 * scale:
            break
        free[6 + j] = True
        e = cols[:, j] / norms[j]
        cols -= np.outer(e, e @ cols)
    return free


class Bounds:
    """``lo <= y <= hi`` for a layout; ``goal_target``: the point of the goal set nearest to standing (the
    initial guess moves the base there)."""

    def __init__(self, layout: Layout, task: Task, robot: Robot, dt_lo: np.ndarray, dt_hi: np.ndarray,
                 s_start: np.ndarray | None = None):  # fmt: skip
        """``s_start``: the start (:func:`pdircol.ocp.footholds.start_pose`; default standing at the origin on the
        ground)."""
        self.s_start = s_stand = from_pinocchio(robot.q_stand) if s_start is None else np.array(s_start, dtype=float)
        box = np.array([np.inf, np.inf, np.nan, TILT_LIMIT, TILT_LIMIT, 2 * np.pi])
        vb = task.base_velocity * np.ones(6)
        lo_w = np.concatenate([-box, robot.q_lower, -vb, -robot.v_limit, -robot.tau_limit])
        hi_w = np.concatenate([box, robot.q_upper, vb, robot.v_limit, robot.tau_limit])
        lo_w[2], hi_w[2] = 0.2 * s_stand[2], 3.0 * s_stand[2]  # base height within [0.2, 3] x standing
        lo = np.concatenate([np.tile(lo_w, layout.n_knots), dt_lo])
        hi = np.concatenate([np.tile(hi_w, layout.n_knots), dt_hi])
        s0, v0 = layout.s_idx(0), layout.v_idx(0)
        lo[s0] = hi[s0] = s_stand
        lo[v0] = hi[v0] = 0.0
        kf = layout.n_knots - 1
        sf, vf = layout.s_idx(kf), layout.v_idx(kf)
        at_rest = ~velocities_left_to_stance(robot, task.contacts[-1])
        lo[vf[at_rest]] = hi[vf[at_rest]] = 0.0
        if task.final_joints == "standing":  # section IV.D.5 (else: any posture within the joint limits)
            # a leg whose foot ends in the air is free: standing, its foot would hang at the ground's height
            held = np.ones(layout.nv, dtype=bool)
            for j in np.flatnonzero(~np.asarray(task.contacts[-1], dtype=bool)):
                held[robot.leg_dofs(int(j))] = False
            held[:6] = False
            lo[sf[held]] = hi[sf[held]] = s_stand[held]
        for i, key in enumerate(GOAL_KEYS):
            if key in task.goal:
                a, b = task.goal[key]
                if i >= 3:
                    a, b = math.radians(a), math.radians(b)
                lo[sf[i]] = max(lo[sf[i]], a)
                hi[sf[i]] = min(hi[sf[i]], b)
        self.lo, self.hi = lo, hi
        target = np.clip(s_stand, lo[sf], hi[sf])
        self.notes: list[str] = []  # what the goal's guess assumed, one line each
        if not task.terrain.flat:
            moved = goal_on_surfaces(task.terrain, robot, target, lo[sf], hi[sf], task.contacts[-1],
                                     rigid=task.final_joints == "standing")  # fmt: skip
            if moved[0] != target[0] or moved[1] != target[1]:
                self.notes.append(f"the guess's goal is at x={moved[0]:.3f}, y={moved[1]:.3f} (at x={target[0]:.3f}, "
                                  f"y={target[1]:.3f} a final foot would stand on no surface, within "
                                  f"{EDGE_MARGIN * 100:.0f} cm of an edge, or where the standing pose cannot put "
                                  "all final feet on their surfaces at once)")  # fmt: skip
            target = moved
            target = np.clip(goal_attitude(task.terrain, robot, target), lo[sf], hi[sf])
        self.goal_target = target
