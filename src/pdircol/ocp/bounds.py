"""Variable bounds: the state box, the time-step bounds of the mesh, the start (at rest, standing) and the
final-phase goal (section IV.D.5: base pose from the task, joints standing, at rest)."""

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


def stance_fixes_base(robot: Robot, mask) -> bool:
    """True if the stance feet of ``mask`` (at the standing configuration) see every base velocity: the base
    columns of ``Jc`` have rank 6 (three or more feet not on one line).

    Then "at rest" at the final knot is imposed as joint velocities = 0 only: with the stance feet still (their
    speed bounds) the base velocity follows, ``|v_base| <= |J_base^+| |Jc v|``. Fixing all 18 velocities as well
    would repeat 12 conditions that the stance constraints already impose up to the collocation error: nearly
    dependent equality constraints, whose multipliers grew to 6e5 and took IPOPT hundreds of iterations
    (measured on the jump: median 441 -> 43 iterations over 5 start perturbations).
    """
    if sum(mask) < 3:
        return False
    Jb = constraint_jacobian(robot, robot.q_stand, mask)[:, :6]
    return int(np.linalg.matrix_rank(Jb, tol=1e-6)) == 6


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
        lo[vf[6:]] = hi[vf[6:]] = 0.0
        if not stance_fixes_base(robot, task.contacts[-1]):
            lo[vf[:6]] = hi[vf[:6]] = 0.0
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
