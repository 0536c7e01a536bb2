"""Goals that no motion reaches, refused before the NLP is built (:class:`~pdircol.errors.TaskError`, exit 2).
Each check is sound: it refuses only what the physics (and the task's own bounds) rule out, never a goal a plan
could reach; without them IPOPT spends its iteration limit proving infeasibility (15-20 s)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..errors import TaskError
from ..model.coordinates import to_pinocchio
from ..model.friction import IMPULSE_EPS
from ..model.projected import constraint_jacobian
from ..model.robot import Robot
from .footholds import start_pose
from .layout import Layout
from .mesh import PIECE_STEP_SLACK, Mesh
from .task import Task

FRICTION_REACH_MARGIN = 2.0  # x what friction carries (its cones hold at the collocation points only)


def goal_distance(task: Task, x: float, y: float) -> float:
    """How far ``(x, y)`` is from the goal's box of base positions (0 inside it, or where the goal leaves x, y free)."""
    gap = [0.0, 0.0]
    for i, (key, v) in enumerate((("x", x), ("y", y))):
        if key in task.goal:
            lo, hi = task.goal[key]
            gap[i] = max(lo - v, v - hi, 0.0)
    return math.hypot(*gap)


def check_contact_rank(task: Task, robot: Robot) -> None:
    """Reject a phase whose stance feet give dependent contact constraints at the standing pose (``Jc`` of rank
    below ``3 n``): their contact forces are not unique, Pinocchio's constrained dynamics (a KKT solve) returns NaN
    and the friction cones would hold for an arbitrary one of them. Solo8's legs have no abduction joint: its four
    feet cannot move sideways independently (rank 11 of 12), three can."""
    for p, mask in enumerate(task.contacts):
        n = int(sum(mask))
        if n == 0:
            continue
        Jc = constraint_jacobian(robot, robot.q_stand, mask)
        rank = int(np.linalg.matrix_rank(Jc, tol=1e-8 * max(1.0, float(np.abs(Jc).max()))))
        if rank < 3 * n:
            feet = ", ".join(f for f, m in zip(robot.feet, mask, strict=True) if m)
            raise TaskError(f"phases.contacts[{p}]", f"the {n} stance feet of this phase ({feet}) give dependent "
                            f"contact constraints (rank {rank} of {3 * n} at the standing pose: {robot.name}'s legs "
                            "cannot move them independently); pdircol needs independent point contacts: put fewer "
                            "feet on the ground in this phase or use a model with more leg joints")  # fmt: skip


def check_reach(task: Task, robot: Robot) -> None:
    """Reject a goal height the legs cannot reach (sound: with a foot on a surface at the end, the base is at most
    :attr:`Robot.reach` above the highest surface). Without it such a goal costs IPOPT its iteration limit."""
    z = task.goal.get("z")
    if z is None or not any(task.contacts[-1]):
        return
    top = task.terrain.top_max
    if z[0] > top + robot.reach:
        raise TaskError("goal.z", f"z >= {z[0]:g} m is out of reach: with a foot down the base is at most "
                        f"{top + robot.reach:.2f} m high (the legs reach {robot.reach:.2f} m from the base, the "
                        f"highest surface is at {top:.2f} m)")  # fmt: skip


PLANTED_SLACK = 0.01  # m, beyond the stance drift: the guard and penetration tolerances, round-off
FINAL_POSE_SLACK = (0.01, 0.5)  # m, deg: the final base's height and tilt, beyond the stance tolerances


def _final_level(task: Task) -> float | None:
    """The height of the one level surface the final stance feet stand on, if the final phase has three or more of
    them and every surface is level at one height (flat ground, or boxes all of one height without ground); else
    None. The final joints are the standing ones, so the final base pose is then the standing pose on it."""
    t = task.terrain
    levels = ({0.0} if t.ground else set()) | {b.height for b in t.boxes}
    if sum(task.contacts[-1]) < 3 or len(levels) != 1 or t.tilted:
        return None
    return levels.pop()


def check_final_pose(task: Task, robot: Robot) -> None:
    """Reject a goal height, roll or pitch that the final standing pose cannot take: with three or more final stance
    feet on one level surface and the standing joints, the base ends at the standing height over it, level (sound,
    within :data:`FINAL_POSE_SLACK`). Without it IPOPT spends its iteration limit (HyQ's trot with z = 0.65: 29 s)."""
    h = _final_level(task)
    if h is None or task.final_joints != "standing" or not ({"z", "roll_deg", "pitch_deg"} & set(task.goal)):
        return
    feet = robot.foot_positions(robot.q_stand)
    rpy = np.degrees(pin.rpy.matrixToRpy(pin.Quaternion(robot.q_stand[3:7]).toRotationMatrix()))
    want = {"z": h + robot.q_stand[2] - float(feet[:, 2].mean()), "roll_deg": rpy[0], "pitch_deg": rpy[1]}
    for key, value in want.items():
        if key not in task.goal:
            continue
        lo, hi = task.goal[key]
        slack = FINAL_POSE_SLACK[0] if key == "z" else FINAL_POSE_SLACK[1]
        if value < lo - slack or value > hi + slack:
            unit = "m" if key == "z" else "deg"
            raise TaskError(f"goal.{key}", f"the final joints are the standing ones, so with the final feet on the "
                            f"{'ground' if h == 0 else 'surface'} the base ends at {key} = {value:.3f} {unit}, not "
                            f"{lo:g}" + (f"..{hi:g}" if hi != lo else "") + f"; give {key} = {value:.3f} or leave "
                            "it out")  # fmt: skip


def check_planted_feet(task: Task, robot: Robot) -> None:
    """Reject a goal out of reach of the feet that never lift (in stance in every phase): they stay where they stood
    (within ``limits.stance_drift``).

    Sound: no posture puts the base origin farther than :attr:`Robot.reach` from such a foot. And the final joints
    are the standing ones, so with three or more final stance feet on one level surface (flat ground, or level
    surfaces all of one height) the final base is level and rigidly placed by them: ``base_xy = p_j - R(yaw) o_j``
    (``o_j`` the foot's standing offset) for a yaw in the goal's range. Without it such a goal costs IPOPT its
    iteration limit (a HyQ stepping only its front feet to x >= 0.05: 1000 iterations, 26 s)."""
    planted = [j for j in range(robot.nfeet) if all(m[j] for m in task.contacts)]
    if not planted or not ({"x", "y"} & set(task.goal)):
        return
    feet = robot.foot_positions(to_pinocchio(start_pose(task, robot)))
    for j in planted:
        if goal_distance(task, feet[j, 0], feet[j, 1]) > robot.reach + task.stance_drift:
            raise TaskError("goal", f"out of reach of {robot.feet[j]}: it is in stance in every phase, so it stays "
                            f"at x={feet[j, 0]:.2f}, y={feet[j, 1]:.2f} m, and the base can end at most "
                            f"{robot.reach:.2f} m from it; let it swing in a phase or move the goal")  # fmt: skip
    if task.final_joints != "standing" or _final_level(task) is None:
        return
    lo, hi = task.goal.get("yaw_deg", (-math.inf, math.inf))
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo >= 360.0:
        lo, hi = 0.0, 360.0
    yaw = np.radians(np.linspace(lo, hi, 3601))
    offsets = robot.foot_positions(robot.q_stand)[planted, :2] - robot.q_stand[:2]  # standing: level, yaw 0
    c, s_ = np.cos(yaw), np.sin(yaw)
    worst = np.zeros(yaw.size)
    for p, (ox, oy) in zip(feet[planted, :2], offsets, strict=True):
        bx, by = p[0] - (c * ox - s_ * oy), p[1] - (s_ * ox + c * oy)
        worst = np.maximum(worst, [goal_distance(task, x, y) for x, y in zip(bx, by, strict=True)])
    i = int(np.argmin(worst))
    if worst[i] > task.stance_drift + PLANTED_SLACK:
        names = ", ".join(robot.feet[j] for j in planted)
        bx = feet[planted[0], 0] - (c[i] * offsets[0, 0] - s_[i] * offsets[0, 1])
        by = feet[planted[0], 1] - (s_[i] * offsets[0, 0] + c[i] * offsets[0, 1])
        raise TaskError("goal", f"{names} never lift (in stance in every phase) and the final joints are the standing "
                        f"ones, so those feet place the final base: at best x={bx:.2f}, y={by:.2f} (yaw "
                        f"{math.degrees(yaw[i]):.1f} deg), {worst[i]:.2f} m from the goal's x, y; let them swing in a "
                        "phase or move the goal")  # fmt: skip


def check_friction_reach(task: Task, robot: Robot) -> None:
    """Reject a goal farther than friction can carry the robot in the longest motion the mesh allows (level surfaces
    only: a ramp's normal pushes sideways without friction).

    Sound: from rest, the contact forces and impulses (both in their cones, ``|f_xy| <= mu f_z``; an impulse up to
    :data:`~pdircol.model.friction.IMPULSE_EPS` more) give ``M |dc_xy/dt| <= mu M (g t + dc_z/dt) + n eps``, so the
    centre of mass moves ``|dc_xy| <= mu (g T^2 / 2 + dc_z) + n eps T / M``; the base is within the start's and the
    standing pose's CoM offsets of it (the final joints are the standing ones). ``T``: the task's total-time bound, or
    the first mesh's longest duration times what refinement may add (``1.25`` per round)."""
    if not ({"x", "y"} & set(task.goal)) or task.terrain.tilted or task.final_joints != "standing":
        return  # (the final base's offset from the CoM is the standing pose's only with its joints)
    mesh = Mesh.from_task(task)
    T = min(task.total_time[1], float(mesh.dt_hi.sum()) * PIECE_STEP_SLACK ** task.accuracy.max_rounds)
    mu = max([task.terrain.friction_of(-1, task.friction)]
             + [task.terrain.friction_of(i, task.friction) for i in range(len(task.terrain.boxes))])  # fmt: skip
    m, d = robot.model, robot.model.createData()
    q0 = to_pinocchio(start_pose(task, robot))
    c0 = pin.centerOfMass(m, d, q0)
    c_stand = float(np.linalg.norm(pin.centerOfMass(m, d, robot.q_stand) - robot.q_stand[:3]))
    top = task.terrain.top_max
    rise = max(top + robot.reach + c_stand - c0[2], 0.0)  # the CoM ends at most this much higher
    layout = Layout(task.contacts, mesh.knots, robot.nv, robot.nu, mesh.swing_knots)
    impacts = sum(sum(b.new) for b in layout.boundaries if b.landing)
    carried = mu * (robot.gravity * T**2 / 2 + rise) + impacts * IMPULSE_EPS * T / robot.mass
    offsets = float(np.hypot(*(c0[:2] - q0[:2]))) + c_stand
    bound, gap = FRICTION_REACH_MARGIN * carried + offsets, goal_distance(task, q0[0], q0[1])
    if gap > bound:
        raise TaskError("limits.friction", f"the ground's friction (mu = {mu:g}) can move the robot at most "
                        f"{bound:.3g} m in the {T:.3g} s its mesh allows (from rest |dc| <= mu (g T^2/2 + dz)); the "
                        f"goal is {gap:.2f} m away: raise the friction or limits.total_time, or move it")
